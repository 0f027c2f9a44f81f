"""Env speed measurements shared by the families' ``api.bench`` (``optlib bench env``).

Steps are timed with observations (an env that does not build its observation is not
measured): random actions drawn beforehand from a seeded generator, episodes reset as they end.
Each figure is given per wall-clock second (``steps_per_s``, what the targets are checked on)
and per CPU second of this process (``steps_per_cpu_s``: closer to one free core's rate when
the machine is shared; the ``load_1min`` of ``machine`` says how shared it was).
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from optlib.core.errors import InvalidInputError
from optlib.core.version import versions


def time_single(env: gym.Env, steps: int, *, seed: int = 0) -> dict[str, Any]:
    """Steps/s of one env under uniformly random actions (resets included)."""
    if steps < 1:
        raise InvalidInputError(f"steps must be positive, got {steps}")
    env.reset(seed=seed)
    n = int(env.action_space.n)
    actions = np.random.default_rng(seed).integers(0, n, size=steps).tolist()
    episodes = 0
    start, cpu = time.perf_counter(), time.process_time()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
            episodes += 1
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    return {
        "steps": steps,
        "seconds": round(elapsed, 4),
        "steps_per_s": round(steps / elapsed),
        "steps_per_cpu_s": round(steps / max(cpu, 1e-9)),
        "episodes": episodes,
    }


def bench_single(
    api: Any, *, steps: int = 20_000, seed: int = 0, task: str | None = None, sizes: Any = None
) -> dict[str, Any]:
    """``optlib bench env`` for a family without its own ``bench`` hook (a plugin): the single
    env of ``task`` (default: its first) timed by :func:`time_single`, no targets; batch
    ``sizes`` are refused (nothing to batch)."""
    if sizes:
        raise InvalidInputError(f"--sizes: the {api.FAMILY} env family has no batched env")
    task = task if task is not None else api.task_names()[0]
    env = api.make_env(task)
    try:
        single = time_single(env, steps, seed=seed)
    finally:
        env.close()
    return {
        "env": api.FAMILY,
        "task": task,
        "single": single,
        "batched": [],
        "targets": {},
        "meets_targets": {},
        "machine": machine(),
    }


def time_vector(env: gym.vector.VectorEnv, steps: int, *, seed: int = 0) -> dict[str, Any]:
    """World-steps/s of a vector env (``steps`` batch steps of ``num_envs`` worlds each)."""
    if steps < 1:
        raise InvalidInputError(f"steps must be positive, got {steps}")
    env.reset(seed=seed)
    n = int(env.single_action_space.n)
    actions = np.random.default_rng(seed).integers(0, n, size=(steps, env.num_envs))
    env.step(actions[0])  # warm-up (first-touch allocations)
    episodes = 0
    start, cpu = time.perf_counter(), time.process_time()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        episodes += int(np.count_nonzero(terminated | truncated))
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    world_steps = steps * env.num_envs
    return {
        "num_envs": env.num_envs,
        "batch_steps": steps,
        "seconds": round(elapsed, 4),
        "steps_per_s": round(world_steps / elapsed),
        "steps_per_cpu_s": round(world_steps / max(cpu, 1e-9)),
        "episodes": episodes,
    }


def time_smdp(env: gym.Env, seconds: float, *, seed: int = 0) -> dict[str, Any]:
    """SMDP steps/s (and the primitive steps they stand for) under uniformly random choices."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    n = int(env.action_space.n)
    steps = primitive = 0
    start, cpu = time.perf_counter(), time.process_time()
    while time.perf_counter() - start < seconds:
        _, _, terminated, truncated, info = env.step(int(rng.integers(n)))
        steps += 1
        primitive += int(info["duration"])
        if terminated or truncated:
            env.reset()
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    return {
        "smdp_steps": steps,
        "smdp_steps_per_s": round(steps / elapsed),
        "smdp_steps_per_cpu_s": round(steps / max(cpu, 1e-9)),
        "primitive_steps_per_s": round(primitive / elapsed),
    }


def time_smdp_batched(
    make_single: Callable[[], gym.Env],
    make_batched: Callable[[int], Any],
    sizes: Sequence[int],
    *,
    decisions: int = 6000,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Decisions/s of B single SMDP envs stepped in turn against the family's batched SMDP
    layer over B worlds (``make_smdp_vector``), the same seeded random choices for both, per
    size B; ``batched_over_single`` is their ratio (the same decisions: tested elsewhere)."""
    out = []
    for size in sizes:
        n_batches = max(30, decisions // size)
        envs = [make_single() for _ in range(size)]
        for i, env in enumerate(envs):
            env.reset(seed=seed + i)
        n = int(envs[0].action_space.n)
        choices = np.random.default_rng(seed).integers(0, n, size=(n_batches, size))
        start = time.perf_counter()
        for row in choices.tolist():
            for env, a in zip(envs, row, strict=True):
                _, _, terminated, truncated, _ = env.step(a)
                if terminated or truncated:
                    env.reset()
        single = time.perf_counter() - start
        smdp = make_batched(size)
        smdp.reset([seed + i for i in range(size)])
        active = np.ones(size, dtype=bool)
        start = time.perf_counter()
        for row in choices:
            res = smdp.step(row, active)
            ended = np.flatnonzero(res["terminated"] | res["truncated"])
            if len(ended):
                smdp.reset_worlds(ended)
        batched = time.perf_counter() - start
        world_decisions = n_batches * size
        out.append(
            {
                "num_envs": size,
                "decisions": world_decisions,
                "single_decisions_per_s": round(world_decisions / single),
                "batched_decisions_per_s": round(world_decisions / batched),
                "batched_over_single": round(single / batched, 3),
            }
        )
    return out


def machine() -> dict[str, Any]:
    """Where the figures were taken (they only compare on the same machine and load)."""
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = None
    return {
        "python": platform.python_version(),
        "cpu": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "load_1min": load,
        "versions": versions(),
    }


def run_bench(
    family: str,
    make_single: Callable[[], gym.Env],
    make_vector: Callable[[int], gym.vector.VectorEnv] | None,
    *,
    steps: int,
    sizes: Sequence[int],
    seed: int,
    targets: dict[str, int],
    extra: dict[str, Any] | None = None,
    make_smdp: Callable[[str], gym.Env] | None = None,
    make_smdp_vector: Callable[[int], Any] | None = None,
    smdp_sizes: Sequence[int] = (),
    smdp_decisions: int = 6000,
) -> dict[str, Any]:
    """The ``optlib bench env`` JSON: single env, then each batch size, against ``targets``."""
    single = time_single(make_single(), steps, seed=seed)
    batched = []
    if make_vector is not None:
        for size in sizes:
            if size < 1:
                raise InvalidInputError(f"batch sizes must be positive, got {size}")
            # about the same number of world-steps per size, but at least 150 batch steps so
            # that the autoresets of 100-step episodes are in the figure
            batched.append(time_vector(make_vector(size), max(150, steps // size), seed=seed))
    result: dict[str, Any] = {"env": family, **(extra or {}), "single": single, "batched": batched}
    if make_smdp is not None:
        # a short run per mode, about as long as the single-env figure took
        seconds = min(5.0, max(0.2, single["seconds"] / 2))
        result["smdp"] = {
            mode: time_smdp(make_smdp(mode), seconds, seed=seed)
            for mode in ("teleport", "primitive")
        }
        if make_smdp_vector is not None:
            result["smdp_batched"] = time_smdp_batched(
                lambda: make_smdp("teleport"),
                make_smdp_vector,
                smdp_sizes,
                decisions=smdp_decisions,
                seed=seed,
            )
    result["targets"] = targets
    meets = {}
    if "single_steps_per_s" in targets:
        meets["single"] = single["steps_per_s"] >= targets["single_steps_per_s"]
    for b in batched:
        key = f"batched_{b['num_envs']}_steps_per_s"
        if key in targets:
            meets[f"batched_{b['num_envs']}"] = b["steps_per_s"] >= targets[key]
    result["meets_targets"] = meets
    result["machine"] = machine()
    return result


def bench_craftworld(
    *,
    task: str = "bridge",
    steps: int = 200_000,
    sizes: Sequence[int] = (1, 64, 1024),
    seed: int = 0,
    smdp_sizes: Sequence[int] = (10, 64, 256),
) -> dict[str, Any]:
    """CraftWorld's figures: targets 30k steps/s single, 1M steps/s at 1024 worlds (one core);
    also the SMDP layer's steps/s over the 15 options and the base slot, in both modes, and
    its batched form (``smdp_vector``) against as many single envs at 10, 64 and 256 worlds."""
    from optlib.envs.craftworld import api
    from optlib.envs.craftworld.env import CraftWorldEnv
    from optlib.envs.craftworld.vector import CraftWorldVectorEnv
    from optlib.envs.smdp import SMDPEnv

    def make_smdp(mode: str) -> gym.Env:
        options = [api.make_option(n) for n in api.option_names()]
        return SMDPEnv(CraftWorldEnv(task), options, mode=mode, base=True)

    return run_bench(
        "craftworld",
        lambda: CraftWorldEnv(task),
        lambda n: CraftWorldVectorEnv(n, task=task),
        steps=steps,
        sizes=sizes,
        seed=seed,
        targets={"single_steps_per_s": 30_000, "batched_1024_steps_per_s": 1_000_000},
        extra={"task": task, "obs": "uint8 (2091,)", "actions": "uniform random"},
        make_smdp=make_smdp,
        make_smdp_vector=lambda n: api.make_smdp_vector(
            task,
            [api.make_option(name) for name in api.option_names()],
            num_envs=n,
            mode="teleport",
            base=True,
        ),
        smdp_sizes=smdp_sizes,
        smdp_decisions=min(6000, max(300, steps // 30)),  # 6,000 at the default 200k steps
    )
