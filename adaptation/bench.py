"""Training speed: our agents vs Stable-Baselines3's A2C on the same CraftWorld set-up.

Speed is only ever a ratio against SB3's flat A2C measured in the same command (machines are
noisy and differ), printed as ``ratios["optlib_hierarchical / sb3_a2c"]`` and
``ratios["optlib_flat_a2c / sb3_a2c"]`` beside their targets."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

from optlib.adaptation.bench_agents import EXTENSIONS, HIERARCHICAL_OPTIONS, TARGETS, make_trainer
from optlib.adaptation.bench_floors import arithmetic_floor, op_floor, sqrt_on_zeros


def _ours(task: str, steps: int, options: list[str], base_reward: str, **kw: Any) -> dict[str, Any]:
    trainer = make_trainer(task, steps, options, base_reward, **kw)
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
    trainer = make_trainer(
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
    trainer = make_trainer(task, steps, [], "true", batched=True)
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

    floor, arithmetic = op_floor(task), arithmetic_floor(task)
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
    flat = _phases(task, steps)
    # the env's steps, acting and the update alone: what the flat agent's time is made of
    # once the trainer's bookkeeping (episodes, buffer, masks) is left out
    flat["components_ms"] = flat["env_ms"] + flat["act_ms"] + flat["update_ms"]
    if sb:
        flat["target_ms_per_rollout"] = at["optlib_flat_a2c / sb3_a2c"]
        flat["components_over_target"] = flat["components_ms"] / flat["target_ms_per_rollout"]
        # what no code around them can remove: the env's own steps and the products replayed
        flat["env_and_products_ms"] = flat["env_ms"] + arithmetic["flat_replay_ms_per_rollout"]
        flat["env_and_products_over_target"] = (
            flat["env_and_products_ms"] / flat["target_ms_per_rollout"]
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
        "optlib_flat_a2c_phases": flat,
        "optlib_hierarchical_phases": phases["optlib_hierarchical"],
        "optlib_hierarchical_thesis_phases": phases["optlib_hierarchical_thesis"],
        "optlib_hierarchical_smdp_batched_phases": phases["optlib_hierarchical_smdp_batched"],
        "smdp_batched_over_single": agents["optlib_hierarchical_smdp_batched"]["steps_per_second"]
        / agents["optlib_hierarchical"]["steps_per_second"],
        "optlib_hierarchical_op_floor": floor,
        "optlib_hierarchical_arithmetic_floor": arithmetic,
        "sqrt_on_zeros": sqrt_on_zeros(),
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
