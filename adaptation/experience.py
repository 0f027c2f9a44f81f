"""The agent's own recorded experience: what annexation learns a new option from.

After training, :func:`record_experience` runs the trained agent (its high-level policy, its
options and its base network, sampling as in training) on seeded episodes of its task and
records, as a run artifact named ``experience``:

* every **handover**: the state where the high-level policy gave control to the base network
  (the env's ``state_dict``, when the family has one, so that annexation can restart there),
  its observation, the observation when control went back and the segment's length;
* the **visited** observations (the states the agent was in while the base network acted);
* per episode: its env seed, whether it reached the goal and how often each choice (the run's
  options, then ``base``) was picked.

Nothing here reads a planner, a recipe or an option the run did not have: the experience is
what the agent did. Annexation uses it for the new option's evaluation and calibration starts
(the handovers, and random positional resets of them), its distillation states (the visits)
and its retrieval key's labels (OI-HRL's rule: an instance is a positive where the option, or
the base network doing its subtask, appears in a successful episode).
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError
from optlib.core.seeding import world_seeds

ARTIFACT = "experience"
"""The run artifact holding a recorded experience."""


# -- states as bytes --------------------------------------------------------------------------


def _enc(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return {"__nd__": str(x.dtype), "shape": list(x.shape), "data": x.ravel().tolist()}
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Mapping):
        return {str(k): _enc(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_enc(v) for v in x]
    return x


def _dec(x: Any) -> Any:
    if isinstance(x, dict):
        if "__nd__" in x:
            return np.array(x["data"], dtype=x["__nd__"]).reshape(x["shape"])
        return {k: _dec(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_dec(v) for v in x]
    return x


def encode_state(state: Mapping[str, Any]) -> bytes:
    """An env ``state_dict`` (JSON values and numpy arrays) as compressed JSON bytes."""
    return zlib.compress(json.dumps(_enc(state)).encode(), 6)


def decode_state(data: bytes) -> dict[str, Any]:
    """The ``state_dict`` that :func:`encode_state` encoded (numpy arrays restored)."""
    return _dec(json.loads(zlib.decompress(bytes(data)).decode()))


# -- the record -------------------------------------------------------------------------------


@dataclass
class Experience:
    """A recorded experience (see the module docstring); ``from_arrays`` reads the artifact."""

    episode_seed: np.ndarray
    episode_success: np.ndarray
    episode_choices: np.ndarray
    """(E, K+1) how often each choice was picked (the run's options, then ``base``)."""
    handover_obs: np.ndarray
    handover_end_obs: np.ndarray
    handover_length: np.ndarray
    handover_episode: np.ndarray
    handover_state: list[bytes | None]
    visited_obs: np.ndarray

    @property
    def n_episodes(self) -> int:
        return len(self.episode_seed)

    @property
    def has_states(self) -> bool:
        return bool(self.handover_state) and all(s is not None for s in self.handover_state)

    def to_arrays(self) -> dict[str, np.ndarray]:
        blobs = [s or b"" for s in self.handover_state]
        offsets = np.concatenate([[0], np.cumsum([len(b) for b in blobs])]).astype(np.int64)
        data = np.frombuffer(b"".join(blobs), dtype=np.uint8).copy()
        return {
            "episode_seed": np.asarray(self.episode_seed, np.int64),
            "episode_success": np.asarray(self.episode_success, np.int8),
            "episode_choices": np.asarray(self.episode_choices, np.int64),
            "handover_obs": np.asarray(self.handover_obs, np.float32),
            "handover_end_obs": np.asarray(self.handover_end_obs, np.float32),
            "handover_length": np.asarray(self.handover_length, np.int64),
            "handover_episode": np.asarray(self.handover_episode, np.int64),
            "handover_state_offsets": offsets,
            "handover_state_bytes": data if len(data) else np.zeros(1, np.uint8),
            "visited_obs": np.asarray(self.visited_obs, np.float32),
        }

    @classmethod
    def from_arrays(cls, a: Mapping[str, np.ndarray]) -> Experience:
        need = ("episode_seed", "episode_success", "handover_obs", "handover_state_offsets")
        missing = [k for k in need if k not in a]
        if missing:
            raise InvalidInputError(f"experience artifact lacks {missing}")
        off = np.asarray(a["handover_state_offsets"], np.int64)
        raw = np.asarray(a["handover_state_bytes"], np.uint8).tobytes()
        states: list[bytes | None] = [
            raw[off[i] : off[i + 1]] if off[i + 1] > off[i] else None for i in range(len(off) - 1)
        ]
        return cls(
            episode_seed=np.asarray(a["episode_seed"], np.int64),
            episode_success=np.asarray(a["episode_success"]).astype(bool),
            episode_choices=np.asarray(a["episode_choices"], np.int64),
            handover_obs=np.asarray(a["handover_obs"], np.float32),
            handover_end_obs=np.asarray(a["handover_end_obs"], np.float32),
            handover_length=np.asarray(a["handover_length"], np.int64),
            handover_episode=np.asarray(a["handover_episode"], np.int64),
            handover_state=states,
            visited_obs=np.asarray(a["visited_obs"], np.float32),
        )


def load_experience(lib: Any, run_id: int) -> Experience | None:
    """The run's recorded experience, or None when it recorded none."""
    if ARTIFACT not in set(lib.get_run(run_id).artifacts):
        return None
    return Experience.from_arrays(lib.run_artifact(run_id, ARTIFACT))


def record_experience(
    trainer: Any, episodes: int, *, max_visited: int = 4000, seed: int | None = None
) -> Experience:
    """Run ``trainer``'s agent for ``episodes`` seeded episodes and record what it did.

    The agent samples its choices and the base network's actions as in training (its own
    generator, so the training state is untouched); episode ``e`` is reset with env seed
    ``core.seeding.world_seed(seed, "experience", e)`` (``seed``: the run's). Handover states are kept where
    the family's env has ``state_dict`` (the built-ins do); visits are capped at
    ``max_visited`` (a regular subsample).
    """
    from optlib.adaptation.collector import Collector, SingleEnvs
    from optlib.envs.smdp import SMDPEnv

    cfg = trainer.config
    agent = trainer.agent
    s = int(cfg.run.seed if seed is None else seed)
    rng = np.random.default_rng(s + 104_729)
    n_ep = max(int(episodes), 0)
    k = len(trainer.options)
    n = min(int(cfg.num_envs), max(n_ep, 1))
    envs = [
        SMDPEnv(trainer.api.make_env(cfg.task), trainer.options, mode=cfg.mode, base=cfg.base)
        for _ in range(n)
    ]
    seeds = world_seeds(s, "experience", n_ep)
    ep_of = np.full(n, -1, dtype=np.int64)
    obs = np.zeros((n, trainer.obs_dim), np.float32)
    started = [0]

    def next_episode(i: int) -> dict[str, Any] | None:
        if started[0] >= n_ep:
            return None
        ep_of[i], started[0] = started[0], started[0] + 1
        return {"seed": seeds[ep_of[i]]}

    for i in range(n):
        kwargs = next_episode(i)
        if kwargs is not None:
            obs[i] = np.asarray(envs[i].reset(**kwargs)[0], np.float32)
    active = ep_of >= 0
    success = np.zeros(n_ep, dtype=bool)
    choices_n = np.zeros((n_ep, k + 1), dtype=np.int64)
    h_obs: list[np.ndarray] = []
    h_end: list[np.ndarray] = []
    h_len: list[int] = []
    h_ep: list[int] = []
    h_state: list[bytes | None] = []
    open_h = np.full(n, -1, dtype=np.int64)  # the handover each env's open segment belongs to
    visited: list[np.ndarray] = []
    noop = None
    if getattr(trainer, "noop", None) is not None:
        noop = trainer.noop.fresh(n)
    collector = Collector(
        agent,
        SingleEnvs(envs, rng, next_episode=next_episode),
        rng,
        noop,
        cfg.masks_options,
    )

    def handover(choices: np.ndarray, is_base: np.ndarray) -> None:
        """A segment opens where the base takes control: the env's state then, before it acts."""
        for i in np.flatnonzero(active):
            e = int(ep_of[i])
            choices_n[e, k if is_base[i] else int(choices[i])] += 1
            if not is_base[i]:
                open_h[i] = -1
                continue
            visited.append(obs[i].copy())
            if open_h[i] < 0:
                u = envs[i].env.unwrapped
                state = None
                if callable(getattr(u, "state_dict", None)):
                    state = encode_state(u.state_dict())
                open_h[i] = len(h_obs)
                h_obs.append(obs[i].copy())
                h_end.append(obs[i].copy())
                h_len.append(0)
                h_ep.append(e)
                h_state.append(state)

    while active.any():
        episode = ep_of.copy()
        d = collector.step(obs, active, before=handover)
        for i in np.flatnonzero(active):
            if d.choices[i] == agent.base_index:
                h_end[open_h[i]] = d.end_obs[i]
                h_len[open_h[i]] += 1
            if d.ended[i]:
                open_h[i] = -1
                success[episode[i]] = bool(d.success[i])
                active[i] = ep_of[i] != episode[i]
        obs = d.new_obs
    for env in envs:
        env.close()
    d = trainer.obs_dim
    if len(visited) > max_visited:
        pick = np.linspace(0, len(visited) - 1, max_visited).round().astype(int)
        visited = [visited[j] for j in pick]
    return Experience(
        episode_seed=np.array(seeds, np.int64),
        episode_success=success,
        episode_choices=choices_n,
        handover_obs=np.stack(h_obs) if h_obs else np.zeros((0, d), np.float32),
        handover_end_obs=np.stack(h_end) if h_end else np.zeros((0, d), np.float32),
        handover_length=np.array(h_len, np.int64),
        handover_episode=np.array(h_ep, np.int64),
        handover_state=h_state,
        visited_obs=np.stack(visited) if visited else np.zeros((0, d), np.float32),
    )
