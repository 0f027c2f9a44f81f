"""Base networks by imitation: a quick, reliable stand-in for a long RL run, for checks.

A learning run that masters a subtask takes minutes; checking annexation (tests, the figures in
docs/annexation.md) needs one in seconds. :func:`imitation_actor` trains adaptation's own base
actor MLP by DAgger imitation of the env's pre-encoded options on real states of a task;
:func:`record_segments` records its segments the way adaptation's evaluation does (the run's
options play their part of the recipe, the base network plays the missing part, one segment
per handover); :func:`add_imitation_run` stores the lot as a run in adaptation's format
(config with architecture, ``base_actor``, ``base_segments``), ready for ``annex``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from optlib.adaptation.config import for_env
from optlib.adaptation.networks import actor, numpy_state_dict
from optlib.envs.catalog import family
from optlib.envs.smdp import SMDPEnv
from optlib.library.store import OptionLibrary


def _walk(api: Any, task: str, had: list[str], seed: int, rng: np.random.Generator, relocate: bool):
    """Yield (smdp env, raw env, missing option) at each missing step of the task's recipe.

    The consumer plays that step (with the smdp env's primitive actions) before resuming.
    """
    inner = api.make_env(task)
    env = SMDPEnv(inner, [], mode="teleport", base=True)
    env.reset(seed=seed)
    u = inner.unwrapped
    done = [False]
    step = env.step

    def tracked(a):
        out = step(a)
        done[0] = done[0] or bool(out[2] or out[3])
        return out

    env.step = tracked  # the walk ends with the episode, whoever ended it
    for name in api.plan(task, u.state)[0]:
        opt = api.make_option(name)
        if name not in had:
            if relocate:
                u.relocate_agent(rng)
            yield env, u, opt
            if done[0]:
                return
            continue
        if not opt.can_start(u.state):
            return
        out = u.teleport(opt)
        if out.terminated or out.truncated:
            return


def imitation_actor(
    task: str,
    had: list[str],
    *,
    env: str = "craftworld",
    worlds: int = 200,
    rounds: int = 3,
    seed: int = 0,
    relocate: bool = True,
) -> torch.nn.Module:
    """An ``actor`` MLP that imitates the pre-encoded options of ``task``'s missing steps.

    ``relocate``: also learn from random cells (the analogue of adaptation's random restart
    after each option); otherwise only from where the recipe's previous option left the agent.

    DAgger (Ross et al. 2011): the expert's paths from random cells first, then the net plays
    and the expert labels the states it visits; minibatch Adam on everything seen so far.
    """
    api = family(env)
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    torch.set_num_threads(1)  # small matrices: threads only contend on shared CI cores
    net = actor(api.OBS_DIM, api.N_ACTIONS, 64)
    optim = torch.optim.Adam(net.parameters(), lr=2e-3)
    xs: list[np.ndarray] = []
    ys: list[int] = []
    for r in range(rounds):
        n_worlds = worlds if r == 0 else worlds // 2
        for w in range(n_worlds):
            wseed = 50_000 + r * 10_000 + w
            moved = relocate and w % 4 != 0
            for smdp, u, opt in _walk(api, task, had, wseed, rng, relocate=moved):
                snap = u.snapshot()
                for rep in range(3 if r == 0 and relocate else 1):
                    if rep:
                        u.restore(snap)
                        u.relocate_agent(rng)
                    for _ in range(30):
                        obs = np.array(u.state.obs, np.float32)
                        a_star = int(opt.policy(u.state))
                        xs.append(obs)
                        ys.append(a_star)
                        a = a_star
                        if r > 0:
                            with torch.no_grad():
                                p = torch.softmax(net(torch.from_numpy(obs)), -1).numpy()
                            a = int(rng.choice(len(p), p=p / p.sum()))
                        _, _, te, tr, _ = smdp.step(a)
                        if te or tr or opt.should_stop(u.state):
                            break
                u.restore(snap)
                u.teleport(opt)  # the expert does the step for real; the walk goes on
        x, y = torch.from_numpy(np.stack(xs)), torch.tensor(ys)
        for _ in range(4):
            perm = torch.randperm(len(y))
            for b in range(0, len(y), 256):
                idx = perm[b : b + 256]
                loss = torch.nn.functional.cross_entropy(net(x[idx]), y[idx])
                optim.zero_grad()
                loss.backward()
                optim.step()
    return net


def record_segments(
    net: torch.nn.Module,
    task: str,
    had: list[str],
    *,
    env: str = "craftworld",
    episodes: int = 40,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Base segments as adaptation records them: the base plays each missing step."""
    api = family(env)
    rng = np.random.default_rng(seed + 1)
    starts, ends, lens = [], [], []
    for e in range(episodes):
        for smdp, u, opt in _walk(api, task, had, 60_000 + e, rng, relocate=False):
            s0 = np.array(u.state.obs, np.float32)
            n = 0
            for _ in range(40):
                with torch.no_grad():
                    p = torch.softmax(net(torch.from_numpy(u.state.obs.astype(np.float32))), -1)
                a = int(rng.choice(len(p), p=p.numpy()))
                _, _, te, tr, _ = smdp.step(a)
                n += 1
                # the high level takes control back once the subtask is done
                if te or tr or opt.should_stop(u.state):
                    break
            starts.append(s0)
            ends.append(np.array(u.state.obs, np.float32))
            lens.append(n)
            if te or tr:
                break
    return {
        "start_obs": np.stack(starts),
        "end_obs": np.stack(ends),
        "lengths": np.array(lens, np.int64),
    }


def add_imitation_run(
    lib: OptionLibrary,
    task: str,
    had: list[str],
    *,
    env: str = "craftworld",
    seed: int = 0,
    episodes: int = 40,
    worlds: int = 200,
) -> int:
    """Store a run in adaptation's format whose base network does ``task``'s missing steps."""
    net = imitation_actor(task, had, env=env, seed=seed, worlds=worlds)
    segs = record_segments(net, task, had, env=env, seed=seed, episodes=episodes)
    api = family(env)
    cfg = for_env(env, task=task, options=had, seed=seed, total_steps=1000).to_dict()
    cfg["architecture"] = {
        "base_actor": net.architecture(),
        "obs_dim": api.OBS_DIM,
        "n_actions": api.N_ACTIONS,
    }
    return lib.add_run(
        kind="train",
        env=env,
        task=task,
        config=cfg,
        metrics={"steps": 1000, "fixture": "imitation"},
        seed=seed,
        artifacts={"base_actor": numpy_state_dict(net), "base_segments": segs},
    )
