"""State abstractions: named, serialisable transforms of an observation that an option carries.

An annexed (neural) option stores ``to_spec()`` = (name, params) next to its weights and is
rebuilt with ``from_spec(name, params)``. Transforms keep the observation's shape, so a network
trained on abstract observations has the env's input size, and they work on numpy arrays and
torch tensors alike (batched or not).

* ``none``: the identity (any env).
* ``held-object`` (Kitchen only, the thesis's Section 5): which object is held stops mattering.
  All isPickedUp bits are OR-ed into one "holding something" bit, stored at index 0 (the Apple
  row's isPickedUp cell); the held object's row and its containment column are cleared, so a
  put-on-countertop skill learned while holding a Bottle sees the same input holding a Mug.
  CraftWorld has no held object (its inventory is a set of counts), so there it is an error.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

from optlib.core.errors import InvalidInputError, NotFoundError

ABSTRACTIONS: dict[str, type[Abstraction]] = {}


def register_abstraction(cls: type[Abstraction]) -> type[Abstraction]:
    """Class decorator: make ``cls`` available to :func:`from_spec` under ``cls.name``."""
    ABSTRACTIONS[cls.name] = cls
    return cls


class Abstraction(ABC):
    """``__call__(obs) -> obs`` with a name and JSON-able params."""

    name: ClassVar[str]

    def __init__(self, **params: Any) -> None:
        self.params = dict(params)

    @abstractmethod
    def __call__(self, obs: Any) -> Any:
        """The abstract observation (same shape and type as ``obs``)."""

    def to_spec(self) -> tuple[str, dict[str, Any]]:
        return self.name, dict(self.params)

    def __repr__(self) -> str:
        return f"<Abstraction {self.name} {self.params}>"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Abstraction) and self.to_spec() == other.to_spec()

    def __hash__(self) -> int:
        return hash((self.name, tuple(sorted(self.params.items()))))


@register_abstraction
class NoAbstraction(Abstraction):
    name = "none"

    def __init__(self, **params: Any) -> None:
        if params:
            raise InvalidInputError(f"abstraction 'none' takes no params, got {sorted(params)}")
        super().__init__()

    def __call__(self, obs: Any) -> Any:
        return obs


@register_abstraction
class HeldObjectAbstraction(Abstraction):
    """The Kitchen's held-object abstraction (see the module docstring)."""

    name = "held-object"

    def __init__(self, env: str = "kitchen", clear_held_row: bool = True) -> None:
        if env != "kitchen":
            raise InvalidInputError(
                f"abstraction 'held-object' is defined for the kitchen, not {env!r} "
                "(CraftWorld has an inventory, no held object)"
            )
        super().__init__(env=env, clear_held_row=bool(clear_held_row))
        from optlib.envs.kitchen.spec import N_ATTRS, N_OBJECTS, PICKED

        self._n, self._cols, self._picked = N_OBJECTS, N_ATTRS + N_OBJECTS, PICKED
        self._attrs = N_ATTRS

    def __call__(self, obs: Any) -> Any:
        n, cols = self._n, self._cols
        if obs.shape[-1] != n * cols:
            raise InvalidInputError(
                f"held-object abstraction needs Kitchen observations of {n * cols} values, "
                f"got {obs.shape[-1]}"
            )
        m = obs.reshape(*obs.shape[:-1], n, cols)
        held = m[..., :, self._picked] > 0  # (..., 20)
        holding = held.any(-1)
        keep = 1 - held.to(m.dtype) if hasattr(held, "to") else 1 - held.astype(m.dtype)
        out = m * keep[..., :, None] if self.params["clear_held_row"] else m * 1
        if self.params["clear_held_row"]:
            # nothing may say "inside the held object" either
            block = out[..., :, self._attrs :] * keep[..., None, :]
            out[..., :, self._attrs :] = block
        out[..., :, self._picked] = 0
        out[..., 0, self._picked] = holding.to(m.dtype) if hasattr(holding, "to") else holding
        return out.reshape(obs.shape)

    def feature_names(self, names: list[str]) -> list[str]:
        """The raw observation's names with index 0 renamed ``holding`` (the collapsed bit)."""
        _names_check(names, self._n * self._cols)
        return ["holding", *names[1:]]


def _names_check(names: list[str], n: int) -> None:
    if len(names) != n:
        raise InvalidInputError(f"expected {n} feature names, got {len(names)}")


def from_spec(name: str, params: dict[str, Any] | None = None) -> Abstraction:
    """Rebuild an abstraction from its stored (name, params); unknown name -> NotFoundError."""
    cls = ABSTRACTIONS.get(name)
    if cls is None:
        raise NotFoundError(f"unknown abstraction {name!r} (known: {', '.join(ABSTRACTIONS)})")
    try:
        return cls(**(params or {}))
    except TypeError as exc:
        raise InvalidInputError(f"bad params for abstraction {name!r}: {exc}") from None


def abstraction_names() -> list[str]:
    return list(ABSTRACTIONS)
