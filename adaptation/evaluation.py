"""Evaluating a trained agent on fresh envs, recording the base network's segments.

A *segment* is a maximal run of consecutive base-network decisions within an episode:
``start_obs`` where the high level handed control to the base, ``end_obs`` after its last
primitive action, ``lengths``, ``next_option`` (index of the option chosen next; -1 if the
episode ended first; -2 if the base was last picked at the time limit), ``success`` (whether
that episode reached the goal) and ``episode``. The annexation part turns these into an
option's initiation and termination.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from optlib.adaptation.collector import Collector, SingleEnvs
from optlib.core.seeding import world_seeds


def evaluate(trainer: Any, episodes: int | None = None) -> tuple[dict[str, float], dict[str, Any]]:
    """Run ``trainer``'s agent (sampling, as in training; its own generator, so the training
    state is untouched) for ``episodes`` (default ``eval_episodes``) episodes on fresh envs.
    Returns the metrics and the base segments (module docstring)."""
    cfg = trainer.config
    n_ep = cfg.run.eval_episodes if episodes is None else int(episodes)
    n = min(cfg.num_envs, max(n_ep, 1))
    first = world_seeds(cfg.run.seed, "eval", n)  # then unseeded: the envs' own generators
    envs, obs, ep_id, collector = episode_players(
        trainer, n, n_ep, lambda k: first[k] if k < n else None
    )
    base_index = trainer.agent.base_index
    active = np.ones(n, dtype=bool)
    ret, rav = np.zeros(n), np.zeros(n)
    returns: list[float] = []
    ravs: list[float] = []
    successes: list[bool] = []
    seg_open = np.zeros(n, dtype=bool)
    seg_start = np.zeros_like(obs)
    seg_end = np.zeros_like(obs)
    seg_len = np.zeros(n, dtype=np.int64)
    ep_segments: list[list[tuple[np.ndarray, np.ndarray, int, int]]] = [[] for _ in range(n)]
    seg_rows: list[tuple[np.ndarray, np.ndarray, int, int, bool, int]] = []
    base_steps = decisions = 0
    while active.any():
        episode = ep_id.copy()  # the episode each env is in before this decision
        d = collector.step(obs, active)
        for i in np.flatnonzero(active):
            ret[i] += float(d.env_rewards[i])
            rav[i] += float(d.rewards[i])
            decisions += 1
            if d.choices[i] == base_index:
                base_steps += 1
                if not seg_open[i]:
                    seg_open[i], seg_start[i], seg_len[i] = True, d.obs[i], 0
                seg_len[i] += 1
                seg_end[i] = d.end_obs[i]
            elif seg_open[i]:
                ep_segments[i].append(
                    (seg_start[i].copy(), seg_end[i].copy(), int(seg_len[i]), int(d.choices[i]))
                )
                seg_open[i] = False
            if d.ended[i]:
                if seg_open[i]:
                    nxt = -1 if d.terminated[i] else -2
                    ep_segments[i].append(
                        (seg_start[i].copy(), seg_end[i].copy(), int(seg_len[i]), nxt)
                    )
                    seg_open[i] = False
                ok = bool(d.success[i])
                returns.append(float(ret[i]))
                ravs.append(float(rav[i]))
                successes.append(ok)
                for s0, s1, ln, nx in ep_segments[i]:
                    seg_rows.append((s0, s1, ln, nx, ok, int(episode[i])))
                ep_segments[i] = []
                ret[i] = rav[i] = 0.0
                active[i] = ep_id[i] != episode[i]  # a new episode began, else the env stops
        obs = d.new_obs
    for env in envs:
        env.close()
    metrics = {
        "eval_episodes": len(returns),
        "eval_mean_reward": float(np.mean(returns)) if returns else float("nan"),
        "eval_rav": float(np.mean(ravs)) if ravs else float("nan"),
        "eval_success_rate": float(np.mean(successes)) if successes else float("nan"),
        "eval_base_frac": base_steps / max(decisions, 1),
        "eval_segments": len(seg_rows),
    }
    return metrics, _segments(seg_rows, trainer.obs_dim)


def _segments(rows: list[tuple], obs_dim: int) -> dict[str, np.ndarray]:
    def stack(j: int) -> np.ndarray:
        if not rows:
            return np.zeros((0, obs_dim), np.float32)
        return np.stack([r[j] for r in rows])

    return {
        "start_obs": stack(0),
        "end_obs": stack(1),
        "lengths": np.array([r[2] for r in rows], dtype=np.int64),
        "next_option": np.array([r[3] for r in rows], dtype=np.int64),
        "success": np.array([r[4] for r in rows], dtype=np.int64),
        "episode": np.array([r[5] for r in rows], dtype=np.int64),
    }


def play(trainer: Any, seeds: Sequence[int], greedy: bool = False) -> list[dict[str, Any]]:
    """One episode of ``trainer``'s agent in each world ``env.reset(seed=s)`` of ``seeds``
    (sampling as in training, or ``greedy``: the most probable choice and action), with its
    own generator, so the training state is untouched. Per episode, in ``seeds``' order:
    ``seed``, ``steps`` (primitive), ``success``, ``rav`` (R_av's per-episode sum) and the last
    decision's ``last_choice`` (``trainer.agent.base_index`` for the base network) and
    ``last_steps`` (its primitive length, which discounts the goal's +1 in R_av)."""
    seeds = [int(s) for s in seeds]
    n = min(trainer.config.num_envs, len(seeds))
    if n == 0:
        return []
    envs, obs, ep_id, collector = episode_players(trainer, n, len(seeds), seeds.__getitem__, greedy)
    out: list[dict[str, Any] | None] = [None] * len(seeds)
    active = np.ones(n, dtype=bool)
    steps, rav = np.zeros(n, dtype=np.int64), np.zeros(n)
    while active.any():
        episode = ep_id.copy()
        d = collector.step(obs, active)
        steps[active] += d.durations[active]
        rav[active] += d.rewards[active]
        for i in np.flatnonzero(active & d.ended):
            k = int(episode[i])
            out[k] = {
                "seed": seeds[k],
                "steps": int(steps[i]),
                "success": bool(d.success[i]),
                "rav": float(rav[i]),
                "last_choice": int(d.choices[i]),
                "last_steps": int(d.durations[i]),
            }
            steps[i], rav[i] = 0, 0.0
            active[i] = ep_id[i] != episode[i]
        obs = d.new_obs
    for env in envs:
        env.close()
    return [o for o in out if o is not None]


def episode_players(
    trainer: Any,
    n: int,
    n_episodes: int,
    seed_of: Callable[[int], int | None],
    greedy: bool = False,
) -> tuple[list[Any], np.ndarray, np.ndarray, Collector]:
    """``n`` fresh SMDP envs for ``n_episodes`` episodes, episode ``k`` reset with
    ``seed_of(k)`` (None: unseeded), and a collector with the evaluation generator and fresh
    mask memories: the envs, their first observations, each env's episode number (advanced as
    the collector starts the next episode; an env with none left stops) and the collector.
    Public for diagnostics that step the agent themselves (``experiments/tried_rule.py``,
    ``experiments/bridge_legs.py``): ``collector.step(obs, active)`` per decision, as
    :func:`play` does."""
    from optlib.envs.smdp import SMDPEnv

    cfg = trainer.config
    envs = [
        SMDPEnv(trainer.api.make_env(cfg.task), trainer.options, mode=cfg.mode, base=cfg.base)
        for _ in range(n)
    ]
    obs = np.stack(
        [np.asarray(e.reset(seed=seed_of(i))[0], np.float32) for i, e in enumerate(envs)]
    )
    ep_id = np.arange(n)
    started = [n]

    def next_episode(i: int) -> dict[str, Any] | None:
        if started[0] >= n_episodes:
            return None
        ep_id[i], started[0] = started[0], started[0] + 1
        seed = seed_of(int(ep_id[i]))
        return {} if seed is None else {"seed": seed}

    rng = np.random.default_rng(cfg.run.seed + 7919)
    noop = None if trainer.noop is None else trainer.noop.fresh(n)
    collector = Collector(
        trainer.agent,
        SingleEnvs(envs, rng, next_episode=next_episode),
        rng,
        noop,
        cfg.masks_options,
    )
    collector.greedy = greedy
    return envs, obs, ep_id, collector
