"""Learnt initiation and termination conditions: conjunctions of literals over binary features.

A neural option's initiation and termination sets are :class:`Condition` objects; annexation
learns them from the base network's segments (``optlib.annexation.segments``), and the option
runtime (``optlib.adaptation.neural_option``) evaluates them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError


@dataclass(frozen=True)
class Literal:
    """``obs[dim] == value`` for one binary feature of the (abstracted) observation."""

    dim: int
    value: int
    name: str = ""

    def to_spec(self) -> dict[str, Any]:
        return {"dim": self.dim, "value": self.value, "name": self.name}


@dataclass
class Condition:
    """A conjunction of literals over the abstracted observation (empty = always true)."""

    literals: list[Literal]
    metrics: dict[str, Any] = field(default_factory=dict)
    """Held-out evaluation of the condition as a classifier (accuracy, precision, recall)."""

    def holds(self, obs: np.ndarray) -> bool:
        obs = np.asarray(obs).reshape(-1)
        return all(bool(obs[lit.dim] > 0.5) == bool(lit.value) for lit in self.literals)

    def holds_batch(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        ok = np.ones(len(obs), dtype=bool)
        for lit in self.literals:
            ok &= (obs[:, lit.dim] > 0.5) == bool(lit.value)
        return ok

    def to_spec(self) -> dict[str, Any]:
        return {
            "type": "conjunction",
            "literals": [lit.to_spec() for lit in self.literals],
            "text": self.text(),
            "metrics": self.metrics,
        }

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any], *, obs_dim: int | None = None) -> Condition:
        if spec.get("type") != "conjunction":
            raise InvalidInputError(
                f"condition spec of type {spec.get('type')!r}: a neural option needs 'conjunction'"
            )
        lits = []
        for raw in spec.get("literals", []):
            dim, value = int(raw["dim"]), int(raw["value"])
            if obs_dim is not None and not 0 <= dim < obs_dim:
                raise InvalidInputError(f"condition literal dim {dim} outside obs_dim {obs_dim}")
            lits.append(Literal(dim, value, str(raw.get("name", ""))))
        return cls(lits, dict(spec.get("metrics", {})))

    def text(self) -> str:
        if not self.literals:
            return "true"
        return " and ".join(f"{lit.name or f'obs[{lit.dim}]'}={lit.value}" for lit in self.literals)
