"""The MiniGrid/BabyAI family's door (see :mod:`optlib.envs.catalog`): BabyAI levels of
Farama's ``minigrid`` package with BabyAI's subgoals as options (docs/envs/minigrid.md).

Needs the optional extra: ``pip install 'optlib[minigrid]'``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError
from optlib.envs.minigrid import planner as _planner
from optlib.envs.minigrid.env import (
    ACTION_NAMES,
    CELL_DIM,
    COLORS,
    DESC_TYPES,
    LEFT,
    LEVELS,
    LOCS,
    N_ACTIONS,
    N_COLORS,
    N_DIRS,
    N_STATES,
    N_TYPES,
    OBJ_TYPES,
    OBS_DIM,
    RIGHT,
    VERBS,
    VIEW,
    VIEW_DIM,
    BabyAIEnv,
    get_level,
)
from optlib.envs.minigrid.options import all_options
from optlib.envs.minigrid.options import make_option as _make_option
from optlib.envs.minigrid.options import option_names as _option_names
from optlib.envs.options import Option

FAMILY = "minigrid"
SUBGOALS = ("go_to", "pick_up", "open", "drop", "put_next_to")
_LEVEL_SUBGOALS = {
    "GoToObj": ("go_to",),
    "PickupLoc": ("pick_up",),
    "Open": ("open",),
    "UnlockLocal": ("pick_up", "open"),
    "UnlockPickup": ("pick_up", "open", "drop"),
    "BlockedUnlockPickup": ("pick_up", "open", "drop"),
    "KeyCorridorS3R1": ("pick_up", "open", "drop"),
    "PutNextLocal": ("pick_up", "put_next_to"),
}
GOAL_DIM = len(LEVELS) + len(SUBGOALS)
_AGENT_CELL = VIEW // 2 * VIEW + VIEW - 1
"""The agent's own cell in the flat view (it shows the carried object); the view's x runs
left to right, y from the far row to the agent's row."""
_FRONT_CELL = _AGENT_CELL - 1
__all__ = [
    "FAMILY",
    "OBS_DIM",
    "N_ACTIONS",
    "GOAL_DIM",
    "task_names",
    "make_env",
    "option_names",
    "option_specs",
    "make_option",
    "plan",
    "goal_descriptor",
    "state_descriptor",
    "obs_feature_names",
    "persistent_features",
    "agent_presets",
    "reverse_moves",
    "bench",
]


def task_names() -> list[str]:
    """The BabyAI levels of the family (:data:`optlib.envs.minigrid.env.LEVELS`)."""
    return list(LEVELS)


def make_env(task: str = "UnlockPickup", **kwargs: Any) -> BabyAIEnv:
    """The raw env (no TimeLimit: it counts the level's BabyAI time limit itself)."""
    return BabyAIEnv(task, **kwargs)


def option_names() -> list[str]:
    """The 67 pre-encoded options (BabyAI's subgoals per object type and colour)."""
    return _option_names()


def option_specs() -> list[dict[str, Any]]:
    return [o.spec() for o in all_options()]


def make_option(name: str) -> Option:
    """A pre-encoded option by name; unknown -> NotFoundError."""
    return _make_option(name)


def plan(task: str, state: Any) -> list[list[str]]:
    """Option sequences that solve this instance of ``task`` (verified in teleport mode on a
    snapshot), shortest first."""
    get_level(task)
    return _planner.plan(task, state)


def goal_descriptor(task: str) -> np.ndarray:
    """(GOAL_DIM,) = (13,) float32: the level (one-hot of 8), then the subgoals it composes
    (go to, pick up, open, drop, put next to)."""
    lv = get_level(task)
    out = np.zeros(GOAL_DIM, dtype=np.float32)
    out[list(LEVELS).index(lv.name)] = 1.0
    for s in _LEVEL_SUBGOALS[lv.name]:
        out[len(LEVELS) + SUBGOALS.index(s)] = 1.0
    return out


_WORLD_TYPES = (*OBJ_TYPES, "door")
_MISSION_SLOTS = (len(DESC_TYPES) + 1) * (N_COLORS + 1)
STATE_DIM = (len(_WORLD_TYPES) + 1 + len(OBJ_TYPES)) * N_COLORS + 2 * _MISSION_SLOTS
"""Size of :func:`state_descriptor`: per colour, each object type on the grid, a locked door,
and the carried object's type; then the mission's two objects as (type, colour) pairs."""


def _mission_object(desc: Any, out: np.ndarray) -> None:
    if desc is None:
        return
    t = DESC_TYPES.index(desc.type) if desc.type in DESC_TYPES else len(DESC_TYPES)
    c = COLORS.index(desc.color) if desc.color in COLORS else N_COLORS
    out[t * (N_COLORS + 1) + c] = 1.0


def state_descriptor(state: Any) -> np.ndarray:
    """(STATE_DIM,) = (118,) float32: what the level holds and what its mission names, for
    retrieval's query (0/1 each): which (type, colour) of key, ball, box and door lie anywhere
    on the grid (24), which colours of door are locked (6), what the agent carries (type x
    colour, 18), and the mission's object and second object each as one (type, colour) pair
    (5 x 7 with the "any" slots, twice). The egocentric view shows only the 7x7 cells in front
    of the agent and the mission of UnlockLocal or KeyCorridor does not name the key's colour:
    which ``pick_up_<colour>_key`` an instance needs depends on the whole level, as Kitchen's
    options depend on the whole kitchen. The observation's mission gives the object's type and
    colour apart; an option names the pair (``pick_up_purple_key``)."""
    lv = state.level
    out = np.zeros(STATE_DIM, dtype=np.float32)
    n_present = len(_WORLD_TYPES) * N_COLORS
    for (kind, colour), cells in state.env.objects().items():  # the env's cached grid scan
        c = COLORS.index(colour)
        out[_WORLD_TYPES.index(kind) * N_COLORS + c] = 1.0
        if kind == "door" and any(lv.grid.get(*xy).is_locked for xy in cells):
            out[n_present + c] = 1.0
    held = lv.carrying
    if held is not None and held.type in OBJ_TYPES:
        k = OBJ_TYPES.index(held.type)
        out[n_present + N_COLORS + k * N_COLORS + COLORS.index(held.color)] = 1.0
    o = (len(_WORLD_TYPES) + 1 + len(OBJ_TYPES)) * N_COLORS
    instrs = lv.instrs
    _mission_object(getattr(instrs, "desc", None) or getattr(instrs, "desc_move", None),
                    out[o : o + _MISSION_SLOTS])  # fmt: skip
    _mission_object(getattr(instrs, "desc_fixed", None), out[o + _MISSION_SLOTS :])
    return out


def obs_feature_names() -> list[str]:
    """A name per observation value: ``view[i,j].type=key`` ... ``dir=0`` ... ``mission.*``."""
    from minigrid.core.constants import IDX_TO_OBJECT

    cell = [
        *(f"type={IDX_TO_OBJECT[t]}" for t in range(N_TYPES)),
        *(f"color={c}" for c in COLORS),
        *(f"state={s}" for s in ("open", "closed", "locked")),
    ]
    names = [f"view[{i},{j}].{c}" for i in range(VIEW) for j in range(VIEW) for c in cell]
    for where, k in (("carrying", _AGENT_CELL), ("front", _FRONT_CELL)):
        names[k * CELL_DIM : (k + 1) * CELL_DIM] = [f"{where}.{c}" for c in cell]
    names += [f"dir={d}" for d in range(N_DIRS)]
    desc = [*(f"type={t}" for t in (*DESC_TYPES, "any")), *(f"color={c}" for c in (*COLORS, "any"))]
    names += [f"mission.verb={v}" for v in VERBS]
    names += [f"mission.object.{d}" for d in desc]
    names += [f"mission.loc={v}" for v in ("none", *LOCS)]
    names += [f"mission.fixed.{d}" for d in desc]
    assert len(names) == OBS_DIM
    return names


def persistent_features() -> np.ndarray:
    """What an option's effect is read from: the carried object (the agent's own cell of the
    view), the cell in front of it (where BabyAI's subgoals act: the door it opened, the object
    it dropped or took) and the mission; not the rest of the view, which every move changes."""
    mask = np.zeros(OBS_DIM, dtype=bool)
    for k in (_AGENT_CELL, _FRONT_CELL):
        mask[k * CELL_DIM : (k + 1) * CELL_DIM] = True
    mask[VIEW_DIM + N_DIRS :] = True
    return mask


def agent_presets() -> dict[str, dict[str, Any]]:
    """The best agent measured here is ``tuned`` plus both move masks and self-imitation
    (UnlockPickup without its door option: 1.00 success in 3 of 3 seeds against 0.00-0.03
    with ``tuned`` alone; docs/envs/minigrid.md), so that is ``default`` on MiniGrid."""
    return {"default": {"mask_repeated_noop": True, "mask_backtrack": True, "base_sil": True}}


def reverse_moves() -> np.ndarray:
    """Turning left undoes turning right and back; nothing else is undone by one action."""
    out = np.full(N_ACTIONS, -1, dtype=np.int64)
    out[LEFT], out[RIGHT] = RIGHT, LEFT
    return out


def bench(
    *, steps: int = 20_000, sizes: Sequence[int] = (), seed: int = 0, task: str = "UnlockPickup"
) -> dict[str, Any]:
    """``optlib bench env --env minigrid``: single-env steps/s with observations (uniform random
    actions; ``envs.bench.time_single``, the shape every family reports) and teleported
    options/s. There is no batched env, so batch ``sizes`` are refused."""
    from optlib.envs.bench import machine, time_single

    if sizes:
        raise InvalidInputError(f"--sizes: the {FAMILY} env family has no batched env")

    single = time_single(BabyAIEnv(task), steps, seed=seed)
    env = BabyAIEnv(task)
    rng = np.random.default_rng(seed)
    opts = all_options()
    n = max(20, steps // 100)
    picks = rng.integers(0, len(opts), size=n).tolist()
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for k in picks:
        out = env.teleport(opts[k])
        if out.terminated or out.truncated:
            env.reset()
    return {
        "env": FAMILY,
        "task": task,
        "obs": f"float32 ({OBS_DIM},)",
        "actions": f"uniform random over {N_ACTIONS} ({', '.join(ACTION_NAMES)})",
        "single": single,
        "teleport_options_per_s": round(n / (time.perf_counter() - t0)),
        "batched": [],
        "n_states": N_STATES,
        "n_colors": N_COLORS,
        "targets": {},
        "meets_targets": {},
        "machine": machine(),
    }
