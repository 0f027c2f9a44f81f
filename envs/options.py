"""The option interface that every part of optlib uses (the SMDP layer's unit of behaviour).

An option (Sutton, Precup & Singh 1999) is a triple: where it may start (initiation), a policy
over primitive actions, and when it stops (termination). optlib's options act on an env's *state*:
the object that ``env.unwrapped.state`` returns. Every state exposes ``obs`` (the observation
vector the agent sees); pre-encoded options also read the full world from it, neural options
only read ``obs`` (through their state abstraction).

Options can run in two modes (see :mod:`optlib.envs.smdp`):

* ``teleport`` - the thesis's mode: one SMDP step, the env jumps the agent to where the option
  acts and reports the primitive duration it stands for (``Option.teleport`` returns it);
* ``primitive`` - the option's ``policy`` plays real primitive actions until ``should_stop`` or
  ``max_steps``; the trace of actions (and observations) comes back for off-policy learning.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class TeleportResult:
    """What a teleporting option did to the world in one SMDP step."""

    duration: int
    """Primitive steps the option stands for (shortest path + the final act)."""
    actions: list[int] = field(default_factory=list)
    """The primitive actions a primitive-mode run would have played (may be empty if unknown)."""


class Option(ABC):
    """A temporally extended action: ``can_start``, ``policy``, ``should_stop``."""

    name: str
    """Unique within an env family, e.g. ``get_wood`` or ``pickup_mug``."""
    max_steps: int = 100
    """Duration cap in primitive steps (primitive mode)."""

    @abstractmethod
    def can_start(self, state: Any) -> bool:
        """True if the option may be started in ``state`` (its initiation set)."""

    @abstractmethod
    def policy(self, state: Any) -> int:
        """The next primitive action in ``state``."""

    @abstractmethod
    def should_stop(self, state: Any) -> bool:
        """True once the option's subtask is done (or it can no longer make progress)."""

    def available(self, state: Any) -> bool:
        """May a high-level policy choose the option in ``state``? (Its initiation set.)

        By default the states where it can start; pre-encoded options also leave out states
        where choosing them is pointless (their subtask's effect already holds, or acting
        would do nothing). Learners that mask unavailable choices use it.
        """
        return self.can_start(state)

    def act(self, state: Any) -> tuple[int, float]:
        """The next primitive action in ``state`` and the probability the option gave it (the
        behaviour probability of off-policy learning): 1 for a deterministic option. A
        sampling option overrides this, so that the action and its probability come from
        one draw."""
        return self.policy(state), 1.0

    def action_probs(self, state: Any, n_actions: int) -> np.ndarray:
        """The option's action distribution in ``state`` (a one-hot for deterministic options).

        Off-policy learners weight updates with it (importance ratios).
        """
        p = np.zeros(n_actions, dtype=np.float32)
        p[self.policy(state)] = 1.0
        return p

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name}>"
