"""Training speed: our agents vs Stable-Baselines3's A2C on the same CraftWorld set-up.

Speed is only ever a ratio against SB3's flat A2C measured in the same command (machines are
noisy and differ), printed as ``ratios["optlib_hierarchical / sb3_a2c"]`` and
``ratios["optlib_flat_a2c / sb3_a2c"]`` beside their targets."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

from optlib.adaptation.config import DEFAULT_PRESET, for_env, preset
from optlib.adaptation.trainer import Trainer

HIERARCHICAL_OPTIONS = ["get_wood"]
EXTENSIONS: dict[str, Any] = preset(DEFAULT_PRESET, "craftworld")
"""The hierarchical agent users train: the default preset (a Table 2 base row with the best
settings: ``tuned`` + symmetric base network + self-imitation + move-back and revisit masks)."""

TARGETS = {"optlib_hierarchical / sb3_a2c": 5.0, "optlib_flat_a2c / sb3_a2c": 8.0}


def _trainer(
    task: str,
    steps: int,
    options: list[str],
    base_reward: str,
    batched: bool = False,
    fused: bool = True,
    extra: dict[str, Any] | None = None,
    smdp_batched: bool | None = None,
) -> Trainer:
    """A benchmark run: no evaluation, no checkpoints, one log row."""
    cfg = for_env(
        "craftworld",
        task=task,
        options=options,
        base=True,
        base_reward=base_reward,
        total_steps=steps,
        eval_episodes=0,
        log_every=max(steps, 1),
        checkpoint_every=0,
        **(extra or {}),
    )
    return Trainer(cfg, batched=batched, fused=fused, smdp_batched=smdp_batched)


def _ours(task: str, steps: int, options: list[str], base_reward: str, **kw: Any) -> dict[str, Any]:
    trainer = _trainer(task, steps, options, base_reward, **kw)
    t0 = time.perf_counter()
    trainer.run()
    dt = time.perf_counter() - t0
    return {"steps": trainer.step, "seconds": dt, "steps_per_second": trainer.step / dt}


class _Clock:
    """Seconds spent in named calls, summed (wraps one trainer's own instances' methods)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        self.seconds.setdefault(name, 0.0)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] += time.perf_counter() - t

        return timed


def _hierarchical(
    task: str, steps: int, extra: dict[str, Any] | None, smdp_batched: bool | None = None
) -> dict[str, Any]:
    """One run of the hierarchical agent with where its time goes, per rollout (ms): collect
    (of it: option resolution, the primitive env steps, acting = the forward passes and
    sampling), update (of it: forward passes and losses, backward, optimizer = clipping and
    RMSprop; the self-imitation steps included)."""
    trainer = _trainer(
        task, steps, HIERARCHICAL_OPTIONS, "shaping", extra=extra, smdp_batched=smdp_batched
    )
    clock, agent = _Clock(), trainer.agent
    smdp = trainer.smdp
    if smdp is not None:  # this benchmark's own instance only
        smdp._run_options = clock.wrap("option", smdp._run_options)
        smdp._primitive = clock.wrap("env", smdp._primitive)
    for env in trainer.envs if smdp is None else []:
        env._run_option = clock.wrap("option", env._run_option)
        env._primitive = clock.wrap("env", env._primitive)
    agent.act = clock.wrap("act", agent.act)
    agent._backward = clock.wrap("backward", agent._backward)
    agent._optimize = clock.wrap("optimizer", agent._optimize)
    if agent.fused_base is not None:  # the base network's steps (adaptation.fused_agent)
        agent.fused_base._backward = clock.wrap("backward", agent.fused_base._backward)
        agent.fused_base._optimize = clock.wrap("optimizer", agent.fused_base._optimize)
    trainer.collect = clock.wrap("collect", trainer.collect)
    agent.update = clock.wrap("update", agent.update)
    agent.sil_update = clock.wrap("sil", agent.sil_update)
    t0 = time.perf_counter()
    trainer.run()
    dt = time.perf_counter() - t0
    sec = clock.seconds
    n = max(trainer.step // (trainer.config.num_envs * trainer.config.rollout), 1)
    update = sec["update"] + sec["sil"]

    def ms(x: float) -> float:
        return 1e3 * x / n

    phases = {
        "rollouts": n,
        "collect_ms": ms(sec["collect"]),
        "option_resolution_ms": ms(sec["option"]),
        "env_ms": ms(sec["env"]),
        "act_ms": ms(sec["act"]),
        "update_ms": ms(update),
        "forward_ms": ms(update - sec["backward"] - sec["optimizer"]),
        "backward_ms": ms(sec["backward"]),
        "optimizer_ms": ms(sec["optimizer"]),
        "sil_ms": ms(sec["sil"]),
        "other_ms": ms(dt - sec["collect"] - update),
    }
    return {
        "steps": trainer.step,
        "seconds": dt,
        "steps_per_second": trainer.step / dt,
        "phases": phases,
    }


def _phases(task: str, steps: int) -> dict[str, float]:
    """Where the flat A2C's time goes, per rollout (50 env-steps): ms collecting (of it, ms in the
    env's steps and in acting: the forward pass and sampling; the rest is bookkeeping) and
    updating, and how many of the observation's input columns the rollout's
    rows and one action's rows touch (what the fused update works on)."""
    trainer = _trainer(task, steps, [], "true", batched=True)
    vec_step, env = trainer.vec.step, [0.0]

    def timed_step(actions):  # this benchmark's own instance only
        t = time.perf_counter()
        out = vec_step(actions)
        env[0] += time.perf_counter() - t
        return out

    trainer.vec.step = timed_step
    clock = _Clock()
    trainer.agent.act = clock.wrap("act", trainer.agent.act)  # this instance only
    collect = update = 0.0
    cols_rollout = cols_action = 0
    n = 0
    while trainer.step < steps:
        t0 = time.perf_counter()
        trainer.collect()
        t1 = time.perf_counter()
        trainer.agent.update(trainer.buf)
        collect, update, n = collect + t1 - t0, update + time.perf_counter() - t1, n + 1
        obs = trainer.buf.obs
        cols_rollout += int(obs.reshape(-1, obs.shape[-1]).any(axis=0).sum())
        cols_action += int(obs.any(axis=1).sum()) / len(obs)
    return {
        "collect_ms": 1e3 * collect / n,
        "env_ms": 1e3 * env[0] / n,
        "act_ms": 1e3 * clock.seconds["act"] / n,
        "update_ms": 1e3 * update / n,
        "rollouts": n,
        "input_columns": trainer.obs_dim,
        "columns_per_rollout": cols_rollout / n,
        "columns_per_action": cols_action / n,
    }


def _op_floor(task: str, rollouts: int = 20) -> dict[str, float]:
    """Why the hierarchical agent cannot reach its target through torch's eager ops: torch calls
    that Python makes per rollout (counted by a ``TorchFunctionMode`` over ``rollouts`` rollouts
    of the default agent, after as many warm-up ones) and the cost of the cheapest such call
    (``a.add(b)`` on one-element tensors, best of 5 x 2,000, in CPU seconds: load on a shared
    machine does not inflate it), whose product is a floor on a rollout's time that no faster
    kernel lowers."""
    from torch.overrides import TorchFunctionMode

    class Count(TorchFunctionMode):
        calls = 0

        def __torch_function__(self, func, types, args=(), kwargs=None):  # type: ignore[override]
            Count.calls += 1
            return func(*args, **(kwargs or {}))

    per_rollout = 10 * 5
    trainer = _trainer(
        task, 4 * rollouts * per_rollout, HIERARCHICAL_OPTIONS, "shaping", extra=EXTENSIONS
    )
    trainer.run(until=rollouts * per_rollout)
    with Count():
        trainer.run(until=2 * rollouts * per_rollout)
    a, b = torch.zeros(1), torch.zeros(1)
    best = float("inf")
    for _ in range(5):
        t0 = time.process_time()
        for _ in range(2000):
            a.add(b)
        best = min(best, (time.process_time() - t0) / 2000)
    calls = Count.calls / rollouts
    return {
        "torch_calls_per_rollout": calls,
        "us_per_cheapest_call": 1e6 * best,
        "floor_ms_per_rollout": 1e3 * best * calls,
    }


_PEAK_SIZES = (256, 512, 1024)

_NUMPY_PEAK = """
import sys, time
import numpy as np
best = 0.0
for s in map(int, sys.argv[1:]):
    a, b = np.ones((s, s), np.float32), np.ones((s, s), np.float32)
    for _ in range(10):
        t = time.process_time()
        a @ b
        best = max(best, s**3 / (time.process_time() - t))
print(best)
"""


def peak_macs_per_second(sizes: tuple[int, ...] = _PEAK_SIZES) -> dict[str, float]:
    """The fastest that one core of this machine multiplies float32 matrices, in multiply-adds
    per CPU second (other processes' time is not counted, but a shared host's slow spells still
    lower it: measure it in the same run as what it is compared with): square products of ``sizes``
    (large enough for the kernels' best rate), best of 10 each, through torch on one thread and
    through numpy's BLAS in a child process pinned to one thread (``OPENBLAS_NUM_THREADS=1``:
    this process's numpy may use every core)."""
    import os
    import subprocess
    import sys

    best_torch = 0.0
    for s in sizes:
        a, b = torch.ones(s, s), torch.ones(s, s)
        for _ in range(10):
            t = time.process_time()
            torch.mm(a, b)
            best_torch = max(best_torch, s**3 / (time.process_time() - t))
    one = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    env = {**os.environ, **one}
    out = subprocess.run(
        [sys.executable, "-c", _NUMPY_PEAK, *map(str, sizes)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    best_numpy = float(out.stdout.strip())
    return {
        "torch_one_thread": best_torch,
        "numpy_one_thread": best_numpy,
        "best": max(best_torch, best_numpy),
    }


def _replay(products: list[tuple[Any, tuple[Any, ...]]], rollouts: int = 2) -> float:
    """Seconds a rollout of recorded products takes run again back to back (best of 5)."""
    best = float("inf")
    for _ in range(5):  # the same products through the same kernels, nothing between them
        start = time.perf_counter()
        for fn, args in products:
            fn(*args)
        best = min(best, (time.perf_counter() - start) / rollouts)
    return best


def _copy(x: Any) -> Any:
    """A tensor's copy (None, an absent weight, as it is)."""
    return None if x is None else x.clone()


def _arithmetic_floor(task: str, rollouts: int = 20) -> dict[str, float]:
    """Arithmetic's floor under the default hierarchical agent's time on one core: the
    multiply-adds of its matrix products per rollout (every dense product of the fused networks
    goes through ``adaptation.fused.mm``, every sparse first-layer sum through
    ``adaptation.sparse.FirstLayerBatch``, one add counted as one multiply-add; counted over
    ``rollouts`` rollouts after as many warm-up ones; the high level's two small torch passes a
    rollout, its actor on the last next observations and its critic on the self-imitation
    batch, are not counted, so the count is a lower bound) at the fastest rate this core
    multiplies (:func:`peak_macs_per_second`). Their quotient is a floor on a rollout's time
    that no faster code of the same products lowers; the flat agent's beside it.

    ``replay_ms_per_rollout``: two rollouts' products themselves, recorded with their operands
    and run again back to back through the same kernels (best of 5): the time those products
    take at their own shapes, with nothing between them but the loop (at these small shapes a
    kernel runs far below its peak rate)."""
    import optlib.adaptation.fused as fused
    import optlib.adaptation.fused_agent as fused_agent
    from optlib.adaptation.sparse import FirstLayerBatch

    per_rollout = 10 * 5
    counted = {"macs": 0, "adds": 0}
    plain, plain_sum = fused.mm, FirstLayerBatch._sum
    recorded: list[tuple[Any, tuple[Any, ...]]] | None = None  # the products, to replay

    def counting_mm(a, b):
        counted["macs"] += a.shape[0] * a.shape[1] * b.shape[1]
        if recorded is not None:
            recorded.append((plain, (a.copy(), b.copy())))
        return plain(a, b)

    def counting_sum(bags, table):
        counted["adds"] += bags[0].numel() * table.shape[1]
        if recorded is not None:
            recorded.append((plain_sum, (tuple(_copy(x) for x in bags), table.copy())))
        return plain_sum(bags, table)

    def macs(options: list[str], reward: str, extra: dict[str, Any] | None, **kw: Any) -> dict:
        nonlocal recorded
        trainer = _trainer(task, 5 * rollouts * per_rollout, options, reward, extra=extra, **kw)
        trainer.run(until=rollouts * per_rollout)
        counted.update(macs=0, adds=0)
        fused.mm = fused_agent.mm = counting_mm
        FirstLayerBatch._sum = staticmethod(counting_sum)
        try:
            trainer.run(until=2 * rollouts * per_rollout)
            recorded = []  # two more rollouts, their products kept (not counted)
            trainer.run(until=2 * rollouts * per_rollout + 2 * per_rollout)
        finally:
            fused.mm = fused_agent.mm = plain
            FirstLayerBatch._sum = staticmethod(plain_sum)
        return {k: v / rollouts for k, v in counted.items()}

    hierarchical = macs(HIERARCHICAL_OPTIONS, "shaping", EXTENSIONS)
    products, recorded = recorded or [], None
    flat = macs([], "true", None, batched=True)
    flat_products, recorded = recorded or [], None
    peak = peak_macs_per_second()
    total, flat_total = sum(hierarchical.values()), sum(flat.values())
    replay, flat_replay = _replay(products), _replay(flat_products)
    return {
        "replay_products_per_rollout": len(products) / 2,
        "flat_replay_ms_per_rollout": 1e3 * flat_replay,
        "replay_ms_per_rollout": 1e3 * replay,
        "macs_per_rollout": total,
        "sparse_adds_per_rollout": hierarchical["adds"],
        "flat_macs_per_rollout": flat_total,
        "peak_macs_per_second": peak["best"],
        "peak_torch_one_thread": peak["torch_one_thread"],
        "peak_numpy_one_thread": peak["numpy_one_thread"],
        "floor_ms_per_rollout": 1e3 * total / peak["best"],
        "flat_floor_ms_per_rollout": 1e3 * flat_total / peak["best"],
    }


def _sqrt_on_zeros(n: int = 2091 * 64, repeats: int = 200) -> dict[str, float]:
    """Why ``adaptation.optim.RMSprop`` takes its square root through numpy: microseconds per
    square root of a first layer's worth of RMSprop averages, best of ``repeats``."""
    import numpy as np

    def best(f) -> float:
        out = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            f()
            out = min(out, time.perf_counter() - t0)
        return 1e6 * out

    zeros = torch.zeros(n)
    values = torch.rand(n, generator=torch.Generator().manual_seed(0))
    return {
        "values": n,
        "torch_sqrt_zeros_us": best(lambda: torch.sqrt(zeros)),
        "torch_sqrt_random_us": best(lambda: torch.sqrt(values)),
        "numpy_sqrt_zeros_us": best(lambda: np.sqrt(zeros.numpy())),
    }


def _sb3(task: str, steps: int) -> dict[str, Any] | None:
    """SB3's A2C with the same env, 10 envs, rollout 5, 64x64 tanh MLPs, RMSprop (None if absent)."""
    try:
        from stable_baselines3 import A2C
        from stable_baselines3.common.logger import Logger
        from stable_baselines3.common.vec_env import DummyVecEnv
    except ImportError:
        return None
    from optlib.envs.catalog import family

    api = family("craftworld")
    venv = DummyVecEnv([lambda: api.make_env(task) for _ in range(10)])
    venv.seed(0)
    model = A2C(
        "MlpPolicy",
        venv,
        n_steps=5,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.99,
        vf_coef=0.5,
        ent_coef=0.01,
        max_grad_norm=0.5,
        rms_prop_eps=1e-5,
        policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=torch.nn.Tanh),
        device="cpu",
        seed=0,
        verbose=0,
    )
    # a logger with no outputs: SB3's default one makes an empty SB3-<date> folder in /tmp
    model.set_logger(Logger(folder=None, output_formats=[]))
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    dt = time.perf_counter() - t0
    return {
        "steps": int(model.num_timesteps),
        "seconds": dt,
        "steps_per_second": model.num_timesteps / dt,
    }


def _median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The run with the median speed, with every run's speed beside it (machines are shared)."""
    ordered = sorted(runs, key=lambda r: r["steps_per_second"])
    return {
        **ordered[len(ordered) // 2],
        "runs_steps_per_second": [r["steps_per_second"] for r in runs],
    }


def bench_training(
    task: str = "plank",
    steps: int = 20_000,
    sb3: bool = True,
    repeats: int = 3,
    hierarchical_steps: int | None = None,
) -> dict[str, Any]:
    """Env-steps/s of our agents and SB3's, trained in this process one thread each.

    All agents take turns ``repeats`` times (so that a burst of load on a shared machine hits
    them alike) and each reports its median run. The hierarchical agents run
    ``hierarchical_steps`` (default ``steps // 4``, at least 500: the one with the extensions is
    the slowest by far) and report where their time goes, per rollout, summed over their runs."""
    import importlib.util

    torch.set_num_threads(1)
    have_sb3 = importlib.util.find_spec("stable_baselines3") is not None
    h_steps = max(500, steps // 4) if hierarchical_steps is None else int(hierarchical_steps)
    runs: dict[str, list[dict[str, Any]]] = {}
    for _ in range(max(1, int(repeats))):
        runs.setdefault("optlib_flat_a2c", []).append(_ours(task, steps, [], "true", batched=True))
        if sb3 and have_sb3:
            runs.setdefault("sb3_a2c", []).append(_sb3(task, steps))
        runs.setdefault("optlib_flat_a2c_autograd", []).append(
            _ours(task, steps, [], "true", batched=True, fused=False)
        )
        runs.setdefault("optlib_hierarchical", []).append(_hierarchical(task, h_steps, EXTENSIONS))
        runs.setdefault("optlib_hierarchical_thesis", []).append(_hierarchical(task, h_steps, None))
        runs.setdefault("optlib_hierarchical_smdp_batched", []).append(
            _hierarchical(task, h_steps, EXTENSIONS, smdp_batched=True)
        )
    hierarchical = (
        "optlib_hierarchical",
        "optlib_hierarchical_thesis",
        "optlib_hierarchical_smdp_batched",
    )
    phases = {k: _summed_phases([r.pop("phases") for r in runs[k]]) for k in hierarchical}
    agents: dict[str, Any] = {k: _median_run(v) for k, v in runs.items()}
    sb = agents.get("sb3_a2c")

    def ratio(name: str) -> float | None:
        return agents[name]["steps_per_second"] / sb["steps_per_second"] if sb else None

    floor, arithmetic = _op_floor(task), _arithmetic_floor(task)
    if sb:  # a rollout's time at the targets: 50 env-steps at 5x (8x) SB3's speed
        at = {k: 1e3 * 50 / (x * sb["steps_per_second"]) for k, x in TARGETS.items()}
        floor["target_ms_per_rollout"] = at["optlib_hierarchical / sb3_a2c"]
        arithmetic["target_ms_per_rollout"] = at["optlib_hierarchical / sb3_a2c"]
        arithmetic["flat_target_ms_per_rollout"] = at["optlib_flat_a2c / sb3_a2c"]
        arithmetic["floor_over_target"] = (
            arithmetic["floor_ms_per_rollout"] / arithmetic["target_ms_per_rollout"]
        )
        arithmetic["replay_over_target"] = (
            arithmetic["replay_ms_per_rollout"] / arithmetic["target_ms_per_rollout"]
        )
        arithmetic["flat_replay_over_target"] = (
            arithmetic["flat_replay_ms_per_rollout"] / arithmetic["flat_target_ms_per_rollout"]
        )
    ratios = {
        "optlib_hierarchical / sb3_a2c": ratio("optlib_hierarchical"),
        "optlib_flat_a2c / sb3_a2c": ratio("optlib_flat_a2c"),
        "optlib_hierarchical_thesis / sb3_a2c": ratio("optlib_hierarchical_thesis"),
        "optlib_flat_a2c_autograd / sb3_a2c": ratio("optlib_flat_a2c_autograd"),
        "optlib_hierarchical_smdp_batched / sb3_a2c": ratio("optlib_hierarchical_smdp_batched"),
    }
    out: dict[str, Any] = {
        "env": "craftworld",
        "task": task,
        "num_envs": 10,
        "rollout": 5,
        "threads": 1,
        "repeats": max(1, int(repeats)),
        "hierarchical_steps": h_steps,
        "hierarchical_options": HIERARCHICAL_OPTIONS,
        "hierarchical_extensions": EXTENSIONS,
        "agents": agents,
        "sb3_installed": have_sb3,
        "ratios": ratios,
        "targets": TARGETS,
        "optlib_flat_a2c_phases": _phases(task, steps),
        "optlib_hierarchical_phases": phases["optlib_hierarchical"],
        "optlib_hierarchical_thesis_phases": phases["optlib_hierarchical_thesis"],
        "optlib_hierarchical_smdp_batched_phases": phases["optlib_hierarchical_smdp_batched"],
        "smdp_batched_over_single": agents["optlib_hierarchical_smdp_batched"]["steps_per_second"]
        / agents["optlib_hierarchical"]["steps_per_second"],
        "optlib_hierarchical_op_floor": floor,
        "optlib_hierarchical_arithmetic_floor": arithmetic,
        "sqrt_on_zeros": _sqrt_on_zeros(),
        "speedup_vs_sb3": ratios["optlib_flat_a2c / sb3_a2c"],
        "fused_vs_autograd": agents["optlib_flat_a2c"]["steps_per_second"]
        / agents["optlib_flat_a2c_autograd"]["steps_per_second"],
        "target_speedup": TARGETS["optlib_flat_a2c / sb3_a2c"],
    }
    return out


def _summed_phases(runs: list[dict[str, float]]) -> dict[str, float]:
    """Per-rollout figures of several runs, weighted by their rollouts."""
    n = sum(r["rollouts"] for r in runs)
    out: dict[str, float] = {"rollouts": n}
    for key in runs[0]:
        if key != "rollouts":
            out[key] = sum(r[key] * r["rollouts"] for r in runs) / n
    return out
