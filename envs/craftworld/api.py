"""The CraftWorld family's door for the rest of optlib (see :mod:`optlib.envs.catalog`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from optlib.core.errors import NotFoundError
from optlib.envs.craftworld.cookbook import load_cookbook
from optlib.envs.craftworld.env import CraftWorldEnv, resolve_task
from optlib.envs.craftworld.options import CraftOption, build_options
from optlib.envs.craftworld.planner import option_names as _option_names
from optlib.envs.craftworld.planner import plan as _plan
from optlib.envs.craftworld.smdp_vector import CraftWorldSMDPVector, supports
from optlib.envs.craftworld.world import N_ACTIONS as _N_ACTIONS
from optlib.envs.craftworld.world import World, obs_dim

FAMILY = "craftworld"
GYM_ID = "optlib/CraftWorld-v0"
N_ACTIONS = _N_ACTIONS
OBS_DIM = obs_dim(load_cookbook().n_kinds)
"""2091 = 5*5*41 local one-hots + 5*5*41 pooled one-hots + 41 inventory bits."""
N_KINDS = load_cookbook().n_kinds


def task_names() -> list[str]:
    """Every goal of the cookbook: the 23 crafted items, then gold and gem."""
    book = load_cookbook()
    return [book.kinds[g] for g in book.goals]


def make_env(task: str, **kwargs: Any) -> CraftWorldEnv:
    """The raw env for ``task`` (no TimeLimit wrapper: it counts its 100 steps itself)."""
    return CraftWorldEnv(task, **kwargs)


def make_smdp_vector(
    task: str, options: list[Any], *, num_envs: int, mode: str, base: bool, traces: bool = False
) -> CraftWorldSMDPVector | None:
    """``num_envs`` worlds of ``task`` under the SMDP layer in one numpy pass
    (``smdp_vector``): world ``i`` as ``SMDPEnv(make_env(task), options, mode=mode, ...)``;
    None where the options do not resolve in batch (a learnt option; primitive mode with
    ``traces``, the per-step observations and actions that the batched walk does not make)."""
    if not supports(options, mode, traces):
        return None
    return CraftWorldSMDPVector(num_envs, task, options, base=base)


def reset_instance(env: Any, seed: int, *, vary: bool = True) -> np.ndarray:
    """Reset ``env`` (a CraftWorld env) with ``seed`` to a task instance; returns its obs.

    ``vary``: the world varies as retrieval's instances do (``variants.RETRIEVAL_VARIANTS``:
    the agent may hold ingredients, a resource may be missing, a pocket open), so that the
    needed options depend on the initial state; without it, the training envs' default world.
    """
    obs, _ = env.reset(seed=int(seed), options={"vary": True} if vary else None)
    return obs


def symmetries() -> tuple[np.ndarray, np.ndarray]:
    """The grid's 8 symmetries as permutations of the observation and of the actions
    (:mod:`optlib.envs.craftworld.symmetry`)."""
    from optlib.envs.craftworld.symmetry import symmetries as _symmetries

    return _symmetries(N_KINDS)


def obs_slots() -> tuple[int, tuple[int, ...], int]:
    """The 2,091 values as slots (``base_factored``): 25 local cells and 25 pooled blocks, each
    a one-hot over the 41 kinds, then the 41 inventory bits."""
    from optlib.envs.craftworld.obs import BLOCK, LOCAL

    return N_KINDS, (LOCAL * LOCAL, BLOCK * BLOCK), N_KINDS


def option_names() -> list[str]:
    """``get_<primitive>`` x10, then ``use_<workshop>`` x5."""
    return _option_names(load_cookbook())


_OPTIONS: dict[str, CraftOption] | None = None


def make_option(name: str) -> CraftOption:
    """The pre-encoded option ``name`` (one shared instance per name: its path cache is shared)."""
    global _OPTIONS
    if _OPTIONS is None:
        _OPTIONS = build_options(load_cookbook())
    try:
        return _OPTIONS[name]
    except KeyError:
        raise NotFoundError(
            f"unknown CraftWorld option {name!r} (known: {', '.join(_OPTIONS)})"
        ) from None


def option_specs() -> list[dict[str, Any]]:
    """Library rows of the 15 pre-encoded options (kind ``scripted``; the dict fields are
    JSON-serialisable specs, as the Kitchen's)."""
    book = load_cookbook()
    rows = []
    for name in option_names():
        opt = make_option(name)
        target = book.kinds[opt.kind]
        verb = "get" if opt.kind in book.primitives else "use"
        initiation: dict[str, Any] = {"type": "reachable", "kind": target}
        if opt.tool is not None:
            initiation["or_holding"] = book.kinds[opt.tool]
            initiation["through"] = book.kinds[opt.wall - 1]
        rows.append(
            {
                "name": name,
                "kind": "scripted",
                "description": opt.description,
                "initiation": initiation,
                "termination": {"type": "used", "kind": target},
                "action_space": {"type": "Discrete", "n": N_ACTIONS},
                "tags": ["pre-encoded", FAMILY, verb],
                "abstraction": "none",
                "abstraction_params": {},
            }
        )
    return rows


def _world(state: Any) -> World:
    # an env (wrapped or not) or its state
    world = state.unwrapped.state if hasattr(state, "unwrapped") else state
    if not isinstance(world, World):
        raise NotFoundError(f"not a CraftWorld state: {type(state).__name__}")
    return world


def plan(task: str, state: Any) -> list[list[str]]:
    """Option sequences that solve ``task`` from ``state`` (a CraftWorld state or env).

    Shortest first (every minimal sequence, up to 16; ties in option order), e.g. bridge ->
    ``[["get_wood", "get_iron", "use_workshop2"], ["get_iron", "get_wood", "use_workshop2"]]``.
    """
    book = load_cookbook()
    resolve_task(book, task)
    world = _world(state)
    return _plan(book, book.index[task], world)


def shortest_steps(state: Any, max_steps: int = 100) -> int | None:
    """The clock at which the fastest primitive path reaches the goal of ``state`` (a CraftWorld
    state or env), or None within ``max_steps`` (see :mod:`optlib.envs.craftworld.shortest`)."""
    from optlib.envs.craftworld.shortest import shortest_steps as search

    return search(_world(state), max_steps)


def finishing_legs(
    state: Any, options: list[str], max_steps: int = 100
) -> tuple[int, list[int]] | None:
    """The fastest primitive path's clock from ``state`` (as :func:`shortest_steps`) and the
    lengths of the runs of ``options`` (names) that can end such a path, or None within
    ``max_steps`` (:func:`optlib.envs.craftworld.shortest.finishing_legs`)."""
    from optlib.envs.craftworld.shortest import finishing_legs as search

    best, legs = search(_world(state), [make_option(n) for n in options], max_steps)
    return None if best < 0 else (best, legs)


def agent_presets() -> dict[str, dict[str, Any]]:
    """CraftWorld's additions to the named agent presets (``adaptation.presets``). ``tuned``:
    the base network never repeats an action that left the observation unchanged (sound here,
    ``adaptation.noop``), its entropy bonus falls to 0 over the run, it makes two passes over
    each rollout (the second with PPO's clipped surrogate) and its learning rate falls from 1e-3
    to 3e-4. ``default`` adds the symmetric base network, self-imitation, the move-back mask,
    the revisit mask over the last 8 cells, from halfway through the run the tried-actions
    mask, and the rollout-end bootstrap by the masked policy (docs/experiments.md, Table 2 and
    its tuning on seeds 100-104)."""
    tuned = {
        "mask_repeated_noop": True,
        "base_ent_coef_final": 0.0,
        "base_epochs": 2,
        "base_lr_final": 3e-4,
    }
    default = {
        **tuned,
        "base_symmetric": True,
        "base_sil": True,
        "mask_backtrack": True,
        "mask_revisit": 8,
        "mask_tried": True,
        "mask_tried_after": 0.5,
        "mask_bootstrap": True,
    }
    return {"tuned": tuned, "default": default}


def reverse_moves() -> np.ndarray:
    """``[5]`` int64: the action that undoes each action (UP for DOWN, ...; -1 for USE), for
    ``mask_backtrack`` (``adaptation.noop``)."""
    from optlib.envs.craftworld.symmetry import MOVES

    back = [MOVES.index((-dy, -dx)) for dy, dx in MOVES]
    return np.array([*back, -1], dtype=np.int64)


def move_offsets() -> np.ndarray:
    """``[5, 2]`` int64: the cell each action moves to, ``(dy, dx)`` ((0, 0) for USE), for
    ``mask_revisit`` (``adaptation.noop``)."""
    from optlib.envs.craftworld.symmetry import MOVES

    return np.array([*MOVES, (0, 0)], dtype=np.int64)


def goal_descriptor(task: str) -> np.ndarray:
    """float32 one-hot over the 41 kinds naming the goal item."""
    book = load_cookbook()
    resolve_task(book, task)
    out = np.zeros(book.n_kinds, dtype=np.float32)
    out[book.index[task]] = 1.0
    return out


def state_descriptor(state: Any) -> np.ndarray:
    """float32 (82,): what an initial state offers, for retrieval's query: the inventory
    (count per kind, 1/3 per item up to 1), then which kinds lie anywhere in the grid (0/1).
    Both are in the observation too (inventory bits, pooled blocks covering the whole grid);
    here they are summed up and kept apart from the observation's dropout."""
    world = _world(state)
    out = np.zeros(2 * N_KINDS, dtype=np.float32)
    out[:N_KINDS] = np.minimum(world.inv, 3) / 3.0
    codes = np.unique(world.grid)
    codes = codes[codes > 0] - 1
    out[N_KINDS + codes] = 1.0
    return out


def obs_feature_names() -> list[str]:
    """A name for each of the 2091 observation values, in order: ``local[r,c].<kind>``
    (r, c = 0..4, the agent at [2,2]), ``pooled[r,c].<kind>``, ``inventory.<kind>``."""
    kinds = load_cookbook().kinds
    cells = [(r, c) for r in range(5) for c in range(5)]
    names = [f"local[{r},{c}].{k}" for r, c in cells for k in kinds]
    names += [f"pooled[{r},{c}].{k}" for r, c in cells for k in kinds]
    return names + [f"inventory.{k}" for k in kinds]


def persistent_features() -> np.ndarray:
    """bool (2091,): what an annexed option's effect is read from, the inventory (the last 41
    values); not the views, which every move changes."""
    from optlib.envs.craftworld.cookbook import load_cookbook

    k = len(load_cookbook().kinds)
    mask = np.zeros(51 * k, dtype=bool)
    mask[-k:] = True
    return mask


def bench(**kwargs: Any) -> dict[str, Any]:
    """Steps/s of the single and the batched env (see :func:`optlib.envs.bench.bench_craftworld`)."""
    from optlib.envs.bench import bench_craftworld

    return bench_craftworld(**kwargs)
