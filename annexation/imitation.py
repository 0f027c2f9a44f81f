"""Base networks by imitation: a quick, reliable stand-in for a long RL run, for checks.

A learning run that masters a subtask takes minutes; checking annexation (tests, the figures in
docs/annexation.md) needs one in seconds. :func:`imitation_actor` trains adaptation's own base
actor MLP by DAgger imitation of the env's pre-encoded options on real states of a task;
:func:`record_demonstration` records its segments the way adaptation's evaluation does (the run's
options play their part of the recipe, the base network plays the missing part, one segment
per handover); :func:`add_imitation_run` stores the lot as a run in adaptation's format
(config with architecture, ``base_actor``, ``base_segments``), ready for ``annex``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from optlib.adaptation.config import for_env
from optlib.adaptation.experience import Experience, encode_state
from optlib.adaptation.networks import actor, numpy_state_dict
from optlib.core.errors import InvalidInputError
from optlib.core.metrics import is_success
from optlib.envs.catalog import family
from optlib.envs.smdp import SMDPEnv
from optlib.library.store import OptionLibrary


def _walk(
    api: Any,
    task: str,
    had: list[str],
    seed: int,
    rng: np.random.Generator,
    relocate: bool,
    status: dict[str, bool] | None = None,
):
    """Yield (smdp env, raw env, missing option) at each missing step of the task's recipe.

    The consumer plays that step (with the smdp env's primitive actions) before resuming.
    ``status["success"]`` says, once the walk is over, whether the episode reached its goal.
    """
    inner = api.make_env(task)
    env = SMDPEnv(inner, [], mode="teleport", base=True)
    env.reset(seed=seed)
    u = inner.unwrapped
    done = [False]
    status = {} if status is None else status
    status["success"] = False
    step = env.step

    def tracked(a):
        out = step(a)
        done[0] = done[0] or bool(out[2] or out[3])
        if (out[2] or out[3]) and is_success(out[2], float(out[4].get("env_reward", 0.0)), out[4]):
            status["success"] = True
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
        if (out.terminated or out.truncated) and is_success(out.terminated, out.reward, out.info):
            status["success"] = True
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
        net.labelled_states = len(ys)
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


def record_demonstration(
    net: torch.nn.Module,
    task: str,
    had: list[str],
    *,
    env: str = "craftworld",
    episodes: int = 40,
    seed: int = 0,
) -> tuple[dict[str, np.ndarray], Experience]:
    """Base segments as adaptation records them (the base plays each missing step), and the
    same episodes as a recorded experience (:mod:`optlib.adaptation.experience`): the states
    where the base network took over, what it visited, each episode's success."""
    api = family(env)
    rng = np.random.default_rng(seed + 1)
    starts, ends, lens, seg_ep = [], [], [], []
    states: list[bytes | None] = []
    visited: list[np.ndarray] = []
    seeds, success = [], []
    for e in range(episodes):
        status: dict[str, bool] = {}
        for smdp, u, opt in _walk(api, task, had, 60_000 + e, rng, relocate=False, status=status):
            s0 = np.array(u.state.obs, np.float32)
            states.append(encode_state(u.state_dict()) if hasattr(u, "state_dict") else None)
            n = 0
            te = tr = False
            for _ in range(40):
                visited.append(np.array(u.state.obs, np.float32))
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
            seg_ep.append(e)
            if te or tr:
                break
        seeds.append(60_000 + e)
        success.append(bool(status.get("success")))
    segs = {
        "start_obs": np.stack(starts),
        "end_obs": np.stack(ends),
        "lengths": np.array(lens, np.int64),
        "episode": np.array(seg_ep, np.int64),
        "success": np.array([success[e] for e in seg_ep], np.int64),
    }
    n_had = len(had)
    choices = np.zeros((episodes, n_had + 1), np.int64)
    for e in seg_ep:
        choices[e, n_had] += 1
    exp = Experience(
        episode_seed=np.array(seeds, np.int64),
        episode_success=np.array(success, bool),
        episode_choices=choices,
        handover_obs=segs["start_obs"],
        handover_end_obs=segs["end_obs"],
        handover_length=segs["lengths"],
        handover_episode=segs["episode"],
        handover_state=states,
        visited_obs=np.stack(visited),
    )
    return segs, exp


def add_imitation_run(
    lib: OptionLibrary,
    task: str,
    had: list[str],
    *,
    env: str = "craftworld",
    seed: int = 0,
    episodes: int = 40,
    worlds: int = 200,
    rounds: int = 3,
) -> int:
    """Store a run of kind ``imitation`` whose base network does ``task``'s missing steps.

    The run is what it is: no training steps; its config names the tool (``imitation``: the
    options it imitated, the DAgger budget), so the lineage of an option annexed from it says
    ``imitation of use_workshop0 (DAgger: ...)``. Artifacts as an RL run's: ``base_actor``,
    ``base_segments`` and the recorded ``experience`` of its demonstration episodes.
    """
    api = family(env)
    state = api.make_env(task)
    state.reset(seed=60_000)
    plan = api.plan(task, state.unwrapped.state)
    of = [n for n in (plan[0] if plan else []) if n not in had]
    if not of:  # DAgger needs a missing step to label
        raise InvalidInputError(
            f"imitation of {task}: nothing to imitate, the options offered ({', '.join(had)}) "
            "already do every step of its recipe"
        )
    net = imitation_actor(task, had, env=env, seed=seed, worlds=worlds, rounds=rounds)
    segs, exp = record_demonstration(net, task, had, env=env, seed=seed, episodes=episodes)
    cfg = for_env(env, task=task, options=had, seed=seed, total_steps=1).to_dict()
    cfg["imitation"] = {
        "of": list(dict.fromkeys(of)),
        "worlds": int(worlds),
        "rounds": int(rounds),
        "labels": int(getattr(net, "labelled_states", 0)),
        "episodes": int(episodes),
    }
    cfg["architecture"] = {
        "base_actor": net.architecture(),
        "obs_dim": api.OBS_DIM,
        "n_actions": api.N_ACTIONS,
    }
    return lib.add_run(
        kind="imitation",
        env=env,
        task=task,
        config=cfg,
        metrics={"steps": 0, "learner": "imitation", "imitated": cfg["imitation"]["of"]},
        seed=seed,
        artifacts={
            "base_actor": numpy_state_dict(net),
            "base_segments": segs,
            "experience": exp.to_arrays(),
        },
    )
