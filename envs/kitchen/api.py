"""The Kitchen family's door (see :mod:`optlib.envs.catalog`)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from optlib.envs.kitchen import tasks as _tasks
from optlib.envs.kitchen.env import DEFAULT_TASK, MAX_STEPS, KitchenEnv
from optlib.envs.kitchen.options import KitchenOption, all_options
from optlib.envs.kitchen.options import make_option as _make_option
from optlib.envs.kitchen.options import option_names as _option_names
from optlib.envs.kitchen.spec import N_ACTIONS, OBS_DIM
from optlib.envs.kitchen.tasks import GOAL_DIM
from optlib.envs.options import Option

FAMILY = "kitchen"
GYM_ID = "optlib/Kitchen-v0"
__all__ = [
    "FAMILY",
    "GYM_ID",
    "OBS_DIM",
    "N_ACTIONS",
    "GOAL_DIM",
    "MAX_STEPS",
    "task_names",
    "make_env",
    "option_names",
    "option_specs",
    "make_option",
    "plan",
    "goal_descriptor",
    "sample_tasks",
    "bench",
]


def task_names() -> list[str]:
    """The six Table 5 tasks first, then the generated single-recipe tasks."""
    return _tasks.task_names()


def make_env(task: str = DEFAULT_TASK, **kwargs: Any) -> KitchenEnv:
    """The raw env (no TimeLimit: it counts its own ``max_steps``, default 500)."""
    return KitchenEnv(task, **kwargs)


def option_names() -> list[str]:
    """The 42 pre-encoded options."""
    return _option_names()


def option_specs() -> list[dict[str, Any]]:
    """Library rows of the 42 options (kind "scripted", JSON initiation/termination)."""
    return [o.spec() for o in all_options()]


def make_option(name: str) -> Option:
    """A pre-encoded option by name; unknown -> NotFoundError."""
    return _make_option(name)


def plan(task: str, state: Any) -> list[list[str]]:
    """Option sequences solving ``task`` from ``state`` (env.unwrapped.state), shortest first."""
    return _tasks.plan(task, state)


def goal_descriptor(task: str) -> np.ndarray:
    """(GOAL_DIM,) = (560,) float32: required containment (20x20) and attributes (20x8)."""
    return _tasks.goal_descriptor(task)


def sample_tasks(n: int, rng: np.random.Generator) -> list[str]:
    """``n`` further recipe tasks (single and two-part composites) for retrieval training."""
    return _tasks.sample_tasks(n, rng)


def bench(
    steps: int = 20_000,
    num_envs: tuple[int, ...] = (16, 64),
    seed: int = 0,
    task: str = DEFAULT_TASK,
) -> dict[str, Any]:
    """Steps/s with observations: the single env (uniform random actions, a new kitchen every
    reset and a fixed one), teleporting options, resets, and the batched env at ``num_envs``."""
    from optlib.envs.kitchen.vector import KitchenVectorEnv

    rng = np.random.default_rng(seed)
    actions = rng.integers(0, N_ACTIONS, size=steps)
    out: dict[str, Any] = {"env": FAMILY, "task": task, "steps": steps, "obs_dim": OBS_DIM}

    def single(env: KitchenEnv) -> float:
        env.reset(seed=seed)
        t0 = time.perf_counter()
        for a in actions:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        return steps / (time.perf_counter() - t0)

    out["single_steps_per_s"] = single(KitchenEnv(task))
    out["single_fixed_layout_steps_per_s"] = single(KitchenEnv(task, layout_seed=seed))
    env = KitchenEnv(task)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    n_resets = max(steps // 200, 10)
    for _ in range(n_resets):
        env.reset()
    out["resets_per_s"] = n_resets / (time.perf_counter() - t0)
    opts: list[KitchenOption] = list(all_options())
    picks = rng.integers(0, len(opts), size=max(steps // 10, 100))
    t0 = time.perf_counter()
    for k in picks:
        o = env.teleport(opts[k])
        if o.terminated or o.truncated:
            env.reset()
    out["teleport_options_per_s"] = len(picks) / (time.perf_counter() - t0)
    batched = []
    for n in num_envs:
        venv = KitchenVectorEnv(n, task)
        venv.reset(seed=seed)
        acts = rng.integers(0, N_ACTIONS, size=(max(steps // n, 10), n))
        t0 = time.perf_counter()
        for a in acts:
            venv.step(a)
        dt = time.perf_counter() - t0
        batched.append({"num_envs": n, "steps_per_s": acts.size / dt})
    out["batched"] = batched
    out["target_single_steps_per_s"] = 20_000
    return out
