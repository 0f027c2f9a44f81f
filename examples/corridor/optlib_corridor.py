"""Corridor: a minimal optlib env family (a key-door gridworld in one file).

A corridor of ``LENGTH`` cells: the key lies in cell 0, the door is cell ``LENGTH - 1``. The
agent starts in a random cell between them, without the key. Two pre-encoded options
(``get_key``, ``open_door``) and two tasks (``get_key``, ``open_door``). The package declares the
family in its pyproject.toml::

    [project.entry-points."optlib.envs"]
    corridor = "optlib_corridor"

and every optlib command then takes ``--env corridor`` (docs/envs/plugins.md).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np

from optlib.core.errors import NotFoundError
from optlib.envs.options import Option
from optlib.envs.smdp import StepOutcome

FAMILY = "corridor"
LENGTH = 6
LEFT, RIGHT, USE = 0, 1, 2
N_ACTIONS = 3
OBS_DIM = LENGTH + 2
TASKS = ("get_key", "open_door")
MAX_STEPS = 30


@dataclass
class CorridorState:
    """The whole world: what options read (``obs`` is what the agent sees)."""

    pos: int
    has_key: bool
    door_open: bool
    t: int = 0

    @property
    def obs(self) -> np.ndarray:
        out = np.zeros(OBS_DIM, dtype=np.float32)
        out[self.pos] = 1.0
        out[LENGTH] = float(self.has_key)
        out[LENGTH + 1] = float(self.door_open)
        return out


class CorridorEnv(gym.Env):
    """Fetch the key at the left end, then open the door at the right end.

    ## Action Space
    ``Discrete(3)``: 0 moves left, 1 moves right (a move into the end wall does nothing), 2 uses
    what is here (picks up the key in cell 0; opens the door in the last cell when holding the
    key; otherwise nothing).

    ## Observation Space
    ``Box(0, 1, (LENGTH + 2,), float32)``: a one-hot of the agent's cell, then whether it holds
    the key, then whether the door is open.

    ## Rewards
    1 on the step that reaches the task's goal (``get_key``: the key is held; ``open_door``: the
    door is open), 0 otherwise. The discount ``gamma`` (0.99) rewards short solutions.

    ## Starting State
    The agent stands in a cell drawn uniformly from 1 to ``LENGTH - 2``, without the key, the
    door closed.

    ## Episode End
    Terminated when the goal is reached; truncated after ``max_steps`` (30) steps.
    """

    metadata = {"render_modes": []}
    gamma = 0.99

    def __init__(self, task: str = "open_door", max_steps: int = MAX_STEPS) -> None:
        if task not in TASKS:
            raise NotFoundError(f"unknown corridor task {task!r} (known: {', '.join(TASKS)})")
        self.task, self.max_steps = task, int(max_steps)
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self.observation_space = gym.spaces.Box(0.0, 1.0, (OBS_DIM,), np.float32)
        self._state = CorridorState(1, False, False)

    # -- gymnasium ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        start = int(self.np_random.integers(1, LENGTH - 1))
        self._state = CorridorState(start, False, False)
        return self._state.obs, {}

    def step(self, action: Any):
        s = self._state
        a = int(action)
        if a == LEFT:
            s.pos = max(0, s.pos - 1)
        elif a == RIGHT:
            s.pos = min(LENGTH - 1, s.pos + 1)
        elif a == USE and s.pos == 0 and not s.has_key:
            s.has_key = True
        elif a == USE and s.pos == LENGTH - 1 and s.has_key:
            s.door_open = True
        s.t += 1
        terminated = self._goal()
        truncated = not terminated and s.t >= self.max_steps
        return s.obs, float(terminated), terminated, truncated, {}

    def _goal(self) -> bool:
        return self._state.has_key if self.task == "get_key" else self._state.door_open

    # -- what optlib's SMDP layer and annexation use -----------------------------------------
    @property
    def state(self) -> CorridorState:
        return self._state

    def teleport(self, option: Option) -> StepOutcome:
        """Run ``option`` to its end as one SMDP step (the same steps primitive mode plays)."""
        if not option.can_start(self._state):
            return self.wait()
        actions: list[int] = []
        total = disc = 0.0
        term = trunc = False
        for i in range(option.max_steps):
            a = int(option.policy(self._state))
            _, r, term, trunc, _ = self.step(a)
            actions.append(a)
            total += r
            disc += self.gamma**i * r
            if term or trunc or option.should_stop(self._state):
                break
        return StepOutcome(self._state.obs, total, disc, term, trunc, len(actions), actions)

    def wait(self) -> StepOutcome:
        """One step that changes nothing but the clock (what a choice that cannot start costs)."""
        s = self._state
        s.t += 1
        trunc = s.t >= self.max_steps
        return StepOutcome(s.obs, 0.0, 0.0, False, trunc, 1)

    def snapshot(self) -> CorridorState:
        return replace(self._state)

    def restore(self, snap: CorridorState) -> np.ndarray:
        self._state = replace(snap)
        return self._state.obs

    def relocate_agent(self, rng: np.random.Generator | None = None) -> None:
        rng = rng if rng is not None else self.np_random
        self._state.pos = int(rng.integers(0, LENGTH))

    # -- what `optlib train --out` checkpoints (so that --resume continues exactly) ----------
    def state_dict(self) -> dict[str, Any]:
        """The episode as JSON data: the world and the env's generator."""
        return {
            "task": self.task,
            "world": asdict(self._state),
            "rng": self.np_random.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> np.ndarray:
        """Continue the episode :meth:`state_dict` described; returns its observation."""
        self.np_random.bit_generator.state = state["rng"]
        self._state = CorridorState(**state["world"])
        return self._state.obs


class WalkAndUse(Option):
    """Walk to ``target`` and USE it; starts when ``needs_key`` matches and the effect is due."""

    max_steps = 2 * LENGTH

    def __init__(self, name: str, target: int, needs_key: bool) -> None:
        self.name, self.target, self.needs_key = name, target, needs_key

    def can_start(self, state: CorridorState) -> bool:
        return state.has_key == self.needs_key and not state.door_open

    def policy(self, state: CorridorState) -> int:
        if state.pos == self.target:
            return USE
        return LEFT if state.pos > self.target else RIGHT

    def should_stop(self, state: CorridorState) -> bool:
        return state.door_open if self.needs_key else state.has_key


_OPTIONS = {
    "get_key": WalkAndUse("get_key", 0, needs_key=False),
    "open_door": WalkAndUse("open_door", LENGTH - 1, needs_key=True),
}
_DESCRIPTIONS = {
    "get_key": "Walk to the key in cell 0 and pick it up.",
    "open_door": "Walk to the door at the right end and open it with the key.",
}


# -- the family contract (optlib.envs.contract.EnvFamily) -------------------------------------
def task_names() -> list[str]:
    return list(TASKS)


def make_env(task: str = "open_door", **kwargs: Any) -> CorridorEnv:
    return CorridorEnv(task, **kwargs)


def option_names() -> list[str]:
    return list(_OPTIONS)


def make_option(name: str) -> Option:
    try:
        return _OPTIONS[name]
    except KeyError:
        raise NotFoundError(f"unknown corridor option {name!r}") from None


def option_specs() -> list[dict[str, Any]]:
    return [
        {
            "name": name,
            "kind": "scripted",
            "description": _DESCRIPTIONS[name],
            "initiation": {"type": "holding_key", "value": opt.needs_key},
            "termination": {"type": "door_open" if opt.needs_key else "has_key"},
            "action_space": {"type": "Discrete", "n": N_ACTIONS},
            "tags": ["pre-encoded", FAMILY],
        }
        for name, opt in _OPTIONS.items()
    ]


def plan(task: str, state: Any) -> list[list[str]]:
    """The one shortest option sequence solving ``task`` from ``state`` (a state or an env)."""
    s = state.unwrapped.state if hasattr(state, "unwrapped") else state
    steps = [] if s.has_key else ["get_key"]
    if task == "open_door" and not s.door_open:
        steps.append("open_door")
    return [steps]


def goal_descriptor(task: str) -> np.ndarray:
    out = np.zeros(len(TASKS), dtype=np.float32)
    out[TASKS.index(task)] = 1.0
    return out


# -- optional hooks ---------------------------------------------------------------------------
def obs_feature_names() -> list[str]:
    return [*(f"agent_at[{i}]" for i in range(LENGTH)), "has_key", "door_open"]


def persistent_features() -> np.ndarray:
    """An option's effect is what it does to the key and the door, not where it leaves the
    agent."""
    mask = np.zeros(OBS_DIM, dtype=bool)
    mask[LENGTH:] = True
    return mask


def reverse_moves() -> np.ndarray:
    return np.array([RIGHT, LEFT, -1], dtype=np.int64)
