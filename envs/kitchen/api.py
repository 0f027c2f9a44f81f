"""The Kitchen family's door (see :mod:`optlib.envs.catalog`)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from optlib.envs.kitchen import tasks as _tasks
from optlib.envs.kitchen.effects import lift_held, visible_effects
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
    "check_task",
    "make_env",
    "option_names",
    "option_specs",
    "make_option",
    "plan",
    "goal_descriptor",
    "sample_tasks",
    "reset_instance",
    "state_descriptor",
    "bench",
    "obs_feature_names",
    "persistent_features",
    "index_defaults",
    "agent_base",
    "agent_presets",
    "visible_effects",
    "lift_held",
]


def task_names() -> list[str]:
    """The six Table 5 tasks first, then the generated single-recipe tasks."""
    return _tasks.task_names()


def check_task(task: str) -> None:
    """Accept a task of the grammar (a goal a Table 5 task has too) or an ``a+b`` composite of
    tasks without shared objects; else NotFoundError (or InvalidInputError) saying why."""
    _tasks.get_task(task)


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


def agent_presets() -> dict[str, dict[str, Any]]:
    """The Kitchen's additions to the named agent presets (``adaptation.presets``). ``tuned``:
    the thesis's high-level entropy bonus of 0.5 keeps that policy near uniform, so 0.01.
    ``default`` adds CraftWorld's base-network schedules, the second pass and self-imitation
    (chosen on seed 100, docs/experiments.md "The Kitchen default's base network"); not the move
    masks (no moves here) nor the symmetric network (no symmetries), nor the masked rollout-end
    bootstrap (no better on seeds 100-101: "The masked rollout-end bootstrap on the Kitchen")."""
    tuned = {"ent_coef": 0.01}
    default = {
        **tuned,
        "base_ent_coef_final": 0.0,
        "base_lr_final": 3e-4,
        "base_epochs": 2,
        "base_sil": True,
    }
    return {"tuned": tuned, "default": default}


def sample_tasks(n: int, rng: np.random.Generator) -> list[str]:
    """``n`` further recipe tasks (single and two-part composites) for retrieval training."""
    return _tasks.sample_tasks(n, rng)


def reset_instance(env: Any, seed: int, *, vary: bool = True) -> np.ndarray:
    """Reset ``env`` with ``seed`` to a task instance; returns its obs. ``vary``: part of the
    task may be done already (``tasks.vary_world``: an egg already cracked, a mug already
    filled), as retrieval's instances are, so that the needed options depend on the kitchen."""
    obs, _ = env.reset(seed=int(seed), options={"vary": True} if vary else None)
    return obs


def state_descriptor(state: Any) -> np.ndarray:
    """float32 (601,): the symbolic kitchen a task starts from, for retrieval's query: each
    object's attributes (20 x 8), what is inside/on what (20 x 20, transitive), which object is
    held (20), which are present (20) and whether the Microwave runs (1). The first-person
    observation shows only what is in view; which options a task needs depends on the whole
    kitchen (an egg already cracked)."""
    from optlib.envs.kitchen.spec import N_OBJECTS

    w = getattr(state, "world", state)
    held = np.zeros(N_OBJECTS, dtype=np.float32)
    if w.held >= 0:
        held[w.held] = 1.0
    return np.concatenate(
        [
            w.attr.astype(np.float32).ravel(),
            w.containment().ravel(),
            held,
            w.present.astype(np.float32),
            np.array([float(w.microwave_on)], dtype=np.float32),
        ]
    )


def bench(
    *,
    steps: int = 200_000,
    sizes: Sequence[int] = (1, 64, 1024),
    seed: int = 0,
    task: str = DEFAULT_TASK,
) -> dict[str, Any]:
    """``optlib bench env --env kitchen``: steps/s with observations of the single env (uniform
    random actions, a new kitchen every reset) and the batched env at ``sizes``; target 20,000
    single-env steps/s on one core. Extras: a fixed kitchen, navigation only (every step moves
    the camera), resets/s and teleporting options/s."""
    from optlib.envs.bench import run_bench, time_single
    from optlib.envs.kitchen.vector import KitchenVectorEnv

    result = run_bench(
        FAMILY,
        lambda: KitchenEnv(task),
        lambda n: KitchenVectorEnv(n, task),
        steps=steps,
        sizes=sizes,
        seed=seed,
        targets={"single_steps_per_s": 20_000},
        extra={"task": task, "obs": "float32 (680,)", "actions": "uniform random over 44"},
    )
    result["single_fixed_layout"] = time_single(
        KitchenEnv(task, layout_seed=seed), steps, seed=seed
    )
    result["single_navigation_only"] = _time_navigation(KitchenEnv(task), steps, seed)
    env = KitchenEnv(task)
    env.reset(seed=seed)
    n = max(20, steps // 1000)
    t0 = time.perf_counter()
    for _ in range(n):
        env.reset()
    result["resets_per_s"] = round(n / (time.perf_counter() - t0), 1)
    opts: list[KitchenOption] = list(all_options())
    picks = np.random.default_rng(seed).integers(0, len(opts), size=max(100, steps // 20)).tolist()
    t0 = time.perf_counter()
    for k in picks:
        out = env.teleport(opts[k])
        if out.terminated or out.truncated:
            env.reset()
    result["teleport_options_per_s"] = round(len(picks) / (time.perf_counter() - t0))
    episodes = max(10, steps // 2000)
    result["primitive_recipe_steps_per_s"] = {
        "new_kitchen": _time_recipe("primitive", None, episodes, seed),
        "fixed_kitchen": _time_recipe("primitive", seed, episodes, seed),
    }
    # what a trained teleporting agent meets: a new kitchen every few decisions
    result["teleport_recipe_decisions_per_s"] = {
        "new_kitchen": _time_recipe("teleport", None, 10 * episodes, seed)
    }
    return result


def _time_recipe(mode: str, layout_seed: int | None, episodes: int, seed: int) -> int:
    """Primitive steps/s (in teleport mode: decisions/s, one step each) of the microwaved-egg
    recipe's options, solving it, a new kitchen per episode unless ``layout_seed``."""
    from optlib.envs.smdp import SMDPEnv

    task = "serve_microwaved_egg_on_table_countertop-v000"
    env = KitchenEnv(task, layout_seed=layout_seed)
    smdp = SMDPEnv(env, [_make_option(n) for n in env.task.recipe], mode=mode, base=False)
    steps, t0 = 0, time.perf_counter()
    for ep in range(episodes):
        smdp.reset(seed=seed + ep)
        for i in range(len(env.task.recipe)):
            _, _, term, _, info = smdp.step(i)
            steps += info["duration"]
            if term:
                break
    return round(steps / (time.perf_counter() - t0))


def _time_navigation(env: KitchenEnv, steps: int, seed: int) -> dict[str, Any]:
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, 8, size=steps).tolist()
    t0, c0 = time.perf_counter(), time.process_time()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    return {
        "steps": steps,
        "seconds": round(dt, 4),
        "steps_per_s": round(steps / dt),
        "steps_per_cpu_s": round(steps / max(dc, 1e-9)),
    }


def persistent_features() -> np.ndarray:
    """bool (680,): what an annexed option's effect is read from: the attributes an action
    changes (picked up, cooked, broken, sliced, open, the three fill liquids) and the
    containment block; not visibility, reach or the view's angles."""
    from optlib.envs.kitchen.spec import SPEC

    n_obj, n_attr = len(SPEC.objects), len(SPEC.attributes)
    mask = np.zeros((n_obj, n_attr + n_obj), dtype=bool)
    mask[:, : SPEC.attributes.index("visible")] = True
    mask[:, n_attr:] = True
    return mask.reshape(-1)


def index_defaults() -> dict[str, Any]:
    """``optlib index fit``'s budgets here (chosen on fit seeds 100-102, docs/retrieval.md):
    12,000 instances and the p that reaches validation recall 0.999; at 8,000 and 0.995 an
    unseen composite task's recall fell to 0.957 (seed 101)."""
    return {"tasks": 12000, "epochs": 20, "eval_tasks": 500, "target_recall": 0.999}


def agent_base() -> dict[str, Any]:
    """The thesis's iTHOR settings, under every preset: rollout 10, value coefficient 0.8 and
    entropy coefficient 0.5 for both levels, 1.5M steps a run."""
    return {
        "rollout": 10,
        "vf_coef": 0.8,
        "ent_coef": 0.5,
        "base_vf_coef": 0.8,
        "base_ent_coef": 0.5,
        "run.total_steps": 1_500_000,
    }


def obs_feature_names() -> list[str]:
    """Names of the 680 observation values: ``<Object>.<attribute>`` then ``<Object>.in.<Y>``."""
    from optlib.envs.kitchen.spec import SPEC

    return [
        f"{o}.{a}"
        for o in SPEC.objects
        for a in [*SPEC.attributes, *(f"in.{r}" for r in SPEC.objects)]
    ]
