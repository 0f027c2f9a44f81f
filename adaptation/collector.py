"""The one collector: the agent makes one SMDP decision in each of N envs, which step.

Training (:meth:`optlib.adaptation.trainer.Trainer.collect`) and evaluation
(:mod:`optlib.adaptation.evaluation`) both step their envs through :meth:`Collector.step`; they
differ only in what they keep of a :class:`Decision`. Two kinds of envs sit behind it:

* :class:`SingleEnvs`: N :class:`~optlib.envs.smdp.SMDPEnv` (options and the base network), each
  reset by hand when its episode ends, with the episode's final observation kept for the
  truncation bootstrap; optionally the agent is relocated after an option (``relocate``).
* :class:`BatchedSMDPEnvs`: the same N SMDP worlds as ``SingleEnvs`` in training (options and
  the base network), stepped in one numpy pass by a family's ``make_smdp_vector`` layer: the
  same decisions, bit for bit (``Trainer(smdp_batched=...)``; tested).
* :class:`BatchedEnvs`: the flat agent (base network alone) on a family's batched gymnasium
  env, one numpy step for all N worlds (``Trainer(batched=True)``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from optlib.core.metrics import is_success, successes
from optlib.envs.starts import episode_start


@dataclass
class Decision:
    """One decision of every env (rows: envs)."""

    obs: np.ndarray
    """Observations the decision was made on ``[N, D]``."""
    choices: np.ndarray
    """High-level choices ``[N]`` (the base network is ``agent.base_index``)."""
    base_actions: np.ndarray
    """The base network's primitive action, -1 where an option was chosen ``[N]``."""
    rewards: np.ndarray
    """The SMDP reward: the decision's rewards discounted over its own length ``[N]``."""
    discounts: np.ndarray
    """``gamma ** duration`` ``[N]``."""
    env_rewards: np.ndarray
    """The env's undiscounted reward summed over the decision ``[N]``."""
    durations: np.ndarray
    """Primitive steps the decision took ``[N]``."""
    terminated: np.ndarray
    truncated: np.ndarray
    ended: np.ndarray
    """``terminated | truncated`` as bools ``[N]``."""
    success: np.ndarray
    """Whether an ended episode reached its goal ``[N]`` (False where none ended)."""
    end_obs: np.ndarray
    """The observation the env's step returned, before any reset or relocation ``[N, D]``."""
    next_obs: np.ndarray
    """The observation after the decision: an ended episode's final one, or the relocated
    agent's (what the critic bootstraps from) ``[N, D]``."""
    new_obs: np.ndarray
    """The observation the next decision is made on (a reset where an episode ended)."""
    masks: np.ndarray | None
    """Available high-level choices ``[N, K+1]`` (None without ``mask_unavailable``)."""
    base_masks: np.ndarray | None
    """Available primitive actions of the base network ``[N, A]`` (None without a mask rule)."""
    infos: list[dict[str, Any]] | None
    """Each env's step info (single envs only; the option traces of primitive mode)."""
    starts: list[dict[str, Any] | None] | None = None
    """Where each ended episode began (``envs.starts``; None elsewhere), where the envs record
    it (single envs given their first starts)."""


class SingleEnvs:
    """N single SMDP envs stepped in turn; an ended episode is reset at once.

    ``relocate``: after an option (any choice but ``base_index``) the agent is moved to a
    random free cell with ``rng`` (``AgentConfig.relocate_after_option``). ``next_episode(i)``
    (default: always ``{}``) gives the ``reset`` arguments of env ``i``'s next episode when one
    ends, or None: the env is left as it is (evaluation stops stepping it). ``starts``: where
    each env's current episode began (``envs.starts``); given, every reset records its own and
    an ended episode's is handed back in the step's ``starts``."""

    def __init__(
        self,
        envs: list[Any],
        rng: np.random.Generator,
        relocate: bool = False,
        next_episode: Callable[[int], dict[str, Any] | None] | None = None,
        starts: list[dict[str, Any]] | None = None,
    ) -> None:
        self.envs = envs
        self.rng = rng
        self.relocate = relocate
        self.next_episode = next_episode
        self.starts = starts

    def __len__(self) -> int:
        return len(self.envs)

    def option_masks(self, n_choices: int) -> np.ndarray:
        """Available high-level choices ``[N, n_choices]``: the options' initiation sets
        (``SMDPEnv.option_mask``) and the base network, always available (the last)."""
        masks = np.ones((len(self.envs), n_choices), dtype=bool)
        for i, env in enumerate(self.envs):
            m = env.option_mask()
            masks[i, : len(m)] = m
        return masks

    def step(
        self, obs: np.ndarray, actions: np.ndarray, is_base: np.ndarray, active: np.ndarray
    ) -> dict[str, Any]:
        N = len(self.envs)
        out = _empty(N, obs)
        infos: list[dict[str, Any]] = [{} for _ in range(N)]
        ended_starts: list[dict[str, Any] | None] = [None] * N
        for i in np.flatnonzero(active):
            env = self.envs[i]
            o, r, te, tr, info = env.step(int(actions[i]))
            o = np.asarray(o, dtype=np.float32)
            out["end_obs"][i] = o
            infos[i] = info
            env_r = float(info["env_reward"])
            out["rewards"][i], out["discounts"][i] = r, info["discount"]
            out["env_rewards"][i], out["durations"][i] = env_r, int(info["duration"])
            out["terminated"][i], out["truncated"][i] = te, tr
            if te or tr:
                out["ended"][i] = True
                out["success"][i] = is_success(te, env_r, info)
                out["next_obs"][i] = o
                if self.starts is not None:
                    ended_starts[i] = self.starts[i]
                kwargs = {} if self.next_episode is None else self.next_episode(i)
                if kwargs is not None:
                    if self.starts is not None:
                        # the family env's generator (SMDPEnv's own draws nothing)
                        self.starts[i] = episode_start(env.env, kwargs.get("seed"))
                    o = np.asarray(env.reset(**kwargs)[0], dtype=np.float32)
            elif self.relocate and not is_base[i]:
                env.env.unwrapped.relocate_agent(self.rng)
                o = np.asarray(env.state.obs, dtype=np.float32)
                out["next_obs"][i] = o
            else:
                out["next_obs"][i] = o
            out["new_obs"][i] = o
        out["infos"] = infos
        if self.starts is not None:
            out["starts"] = ended_starts
        return out


class BatchedSMDPEnvs:
    """:class:`SingleEnvs`' training decisions over a family's batched SMDP layer (CraftWorld's
    ``smdp_vector``): every env's decision in one pass; an ended episode is reset at once from
    the world's own generator, and ``relocate`` moves the agent after an option with ``rng``,
    in env order as ``SingleEnvs`` does. ``starts``: where each world's episode began."""

    def __init__(
        self,
        smdp: Any,
        rng: np.random.Generator,
        relocate: bool = False,
        starts: list[dict[str, Any]] | None = None,
    ) -> None:
        self.smdp = smdp
        self.rng = rng
        self.relocate = relocate
        self.starts = starts

    def __len__(self) -> int:
        return int(self.smdp.num_envs)

    def option_masks(self, n_choices: int) -> np.ndarray:
        masks = np.ones((len(self), n_choices), dtype=bool)
        masks[:, : self.smdp.n_options] = self.smdp.option_masks()
        return masks

    def step(
        self, obs: np.ndarray, actions: np.ndarray, is_base: np.ndarray, active: np.ndarray
    ) -> dict[str, Any]:
        N = len(self)
        res = self.smdp.step(actions, active)
        out = _empty(N, obs)
        o = np.asarray(res["obs"], dtype=np.float32)
        rows = np.flatnonzero(active)
        te, tr = res["terminated"], res["truncated"]
        out["end_obs"][rows] = o[rows]
        out["rewards"][rows], out["discounts"][rows] = res["reward"][rows], res["discount"][rows]
        out["env_rewards"][rows], out["durations"][rows] = (
            res["env_reward"][rows],
            res["duration"][rows],
        )
        out["terminated"][rows], out["truncated"][rows] = te[rows], tr[rows]
        ended = active & (te | tr)
        out["ended"], out["success"] = ended, successes(ended, te, res["env_reward"], res)
        out["next_obs"][rows] = o[rows]
        ended_starts: list[dict[str, Any] | None] = [None] * N
        done = np.flatnonzero(ended)
        if len(done):
            for i in done.tolist():
                if self.starts is not None:
                    ended_starts[i] = self.starts[i]
                    self.starts[i] = self.smdp.start(i)
            o[done] = self.smdp.reset_worlds(done)
        if self.relocate:
            moved = np.flatnonzero(active & ~ended & ~is_base)
            if len(moved):
                o[moved] = self.smdp.relocate(moved, self.rng)
                out["next_obs"][moved] = o[moved]
        out["new_obs"][rows] = o[rows]
        out["infos"] = None
        if self.starts is not None:
            out["starts"] = ended_starts
        return out


@functools.cache
def _constant(n: int, value: float, dtype: str) -> np.ndarray:
    """``n`` copies of ``value``, read-only: one array for every step, as nothing writes into a
    decision's rows (the rollout buffer copies them)."""
    out = np.full(n, value, dtype=dtype)
    out.flags.writeable = False
    return out


class BatchedEnvs:
    """The flat agent's batched env (``gym.make_vec``, same-step autoreset): every decision is
    one primitive step of every world."""

    def __init__(self, vec: Any, gamma: float) -> None:
        self.vec = vec
        self.gamma = np.float32(gamma)

    def __len__(self) -> int:
        return int(self.vec.num_envs)

    def step(
        self, obs: np.ndarray, actions: np.ndarray, is_base: np.ndarray, active: np.ndarray
    ) -> dict[str, Any]:
        o, r, te, tr, info = self.vec.step(actions)
        o = np.asarray(o, dtype=np.float32)
        te, tr = np.asarray(te), np.asarray(tr)
        ended = te | tr
        next_obs = o
        if ended.any():
            next_obs = o.copy()
            final = info["final_obs"]
            for i in np.flatnonzero(ended):
                next_obs[i] = final[i]
        n = len(o)
        raw = np.asarray(r, dtype=np.float64)
        return {
            "rewards": raw,
            "discounts": _constant(n, float(self.gamma), "float32"),
            "env_rewards": raw,
            "durations": _constant(n, 1, "int64"),
            "terminated": te,
            "truncated": tr,
            "ended": ended,
            "success": successes(ended, te, raw, info),
            "end_obs": next_obs,
            "next_obs": next_obs,
            "new_obs": o,
            "infos": None,
        }


def _empty(n: int, obs: np.ndarray) -> dict[str, Any]:
    return {
        # float64 as the envs return them: the episode sums and the self-imitation returns
        # add these; the rollout buffer stores float32
        "rewards": np.zeros(n, dtype=np.float64),
        "discounts": np.ones(n, dtype=np.float64),
        "env_rewards": np.zeros(n, dtype=np.float64),
        "durations": np.ones(n, dtype=np.int64),
        "terminated": np.zeros(n, dtype=np.float32),
        "truncated": np.zeros(n, dtype=np.float32),
        "ended": np.zeros(n, dtype=bool),
        "success": np.zeros(n, dtype=bool),
        "end_obs": obs.copy(),
        "next_obs": obs.copy(),
        "new_obs": obs.copy(),
    }


class Collector:
    """The agent acting in ``envs``: masks, sampling, the env steps and the move-back masks'
    memory (``noop``), one decision per call."""

    def __init__(
        self,
        agent: Any,
        envs: SingleEnvs | BatchedSMDPEnvs | BatchedEnvs,
        rng: np.random.Generator,
        noop: Any = None,
        mask_unavailable: bool = False,
    ) -> None:
        self.agent = agent
        self.envs = envs
        self.rng = rng
        self.noop = noop
        self.mask_unavailable = mask_unavailable and isinstance(envs, SingleEnvs | BatchedSMDPEnvs)
        self.greedy = False
        """Act on the most probable choice and action instead of sampling (evaluations)."""

    def option_masks(self) -> np.ndarray | None:
        """The high-level choices available in the envs' current states (None unmasked)."""
        if not self.mask_unavailable:
            return None
        return self.envs.option_masks(self.agent.n_choices)  # type: ignore[union-attr]

    def step(
        self,
        obs: np.ndarray,
        active: np.ndarray | None = None,
        before: Callable[[np.ndarray, np.ndarray], None] | None = None,
    ) -> Decision:
        """One decision of every env (of the ``active`` ones; the others keep their rows).
        ``before(choices, is_base)`` runs once the agent has chosen, before the envs step (to
        read an env's state at the decision)."""
        agent = self.agent
        n = len(obs)
        active = _constant(n, True, "bool") if active is None else active
        masks = self.option_masks()
        base_masks = self.noop.masks() if self.noop is not None else None
        choices, base_actions = agent.act(obs, self.rng, masks, base_masks, self.greedy)
        is_base = choices == agent.base_index
        actions = agent.smdp_actions(choices, base_actions)
        if before is not None:
            before(choices, is_base)
        out = self.envs.step(obs, actions, is_base, active)
        if self.noop is not None:
            moved = base_actions if active.all() else np.where(active, base_actions, -1)
            self.noop.update(moved, obs, out["new_obs"], out["ended"])
        return Decision(
            obs=obs,
            choices=choices,
            base_actions=base_actions,
            masks=masks,
            base_masks=base_masks,
            **out,
        )
