"""The augmented hierarchical agent: a high-level A2C over K options + the base network.

* High level: actor with K+1 outputs (hard choice; the last one is the base network when it is on)
  and its critic, trained with A2C on the SMDP (a decision that ran an option for d primitive steps
  is discounted by gamma**d).
* Base network: its own actor over the A primitive actions and its **own critic** (sharing the
  high-level critic is wrong, the thesis found). It learns on the decisions where it was picked,
  with GAE broken wherever it was not picked, and - optionally, in primitive mode - off-policy
  from the primitive actions that the options played (the A2T rule, importance weighted).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from optlib.adaptation.base_reward import base_rewards
from optlib.adaptation.buffer import OptionTrace, RolloutBuffer
from optlib.adaptation.config import AgentConfig
from optlib.adaptation.fused import FusedA2C
from optlib.adaptation.fused_agent import FusedBase, FusedHigh
from optlib.adaptation.gae import gae
from optlib.adaptation.networks import actor, base_networks, critic, symmetric
from optlib.adaptation.offpolicy import offpolicy_loss
from optlib.adaptation.optim import RMSprop
from optlib.adaptation.policy import masked_entropy, masked_logits, pick, sample_categorical
from optlib.adaptation.sil import SelfImitationBuffer
from optlib.adaptation.values import critic_values, next_values, shift_up

__all__ = [
    "AugmentedAgent",
    "critic_values",
    "masked_entropy",
    "masked_logits",
    "next_values",
    "pick",
    "sample_categorical",
]


class AugmentedAgent:
    """Networks, optimizers and the A2C update of the augmented agent."""

    def __init__(
        self, config: AgentConfig, obs_dim: int, n_primitive: int, fused: bool = True
    ) -> None:
        """``fused=False`` keeps every network on torch's autograd (a comparison of the two
        paths): the code otherwise picks ``adaptation.fused`` (the flat agent) and
        ``adaptation.fused_agent`` (the high level; the base network with its own critic,
        plain or symmetric first layers, no off-policy term) wherever they apply."""
        self.config = config
        self.obs_dim = int(obs_dim)
        self.n_options = len(config.options)
        self.n_primitive = int(n_primitive)
        self.n_choices = self.n_options + (1 if config.base else 0)
        self.base_index = self.n_options if config.base else -1
        h = config.hidden
        self.high_actor = actor(obs_dim, self.n_choices, h)
        self.high_critic = critic(obs_dim, h)
        if config.symmetric.high:  # an option is the same choice in every view: invariant outputs
            self.high_actor = symmetric(self.high_actor, config.env, False)
            self.high_critic = symmetric(self.high_critic, config.env, False)
        self.high_opt = RMSprop(
            list(self.high_actor.parameters()) + list(self.high_critic.parameters()),
            lr=config.lr,
            alpha=config.rms_alpha,
            eps=config.rms_eps,
        )
        self.base_actor: nn.Module | None = None
        self.base_critic: nn.Module | None = None
        self.base_opt: torch.optim.Optimizer | None = None
        # The flat agent (nothing to choose, the env's reward, one pass) updates through
        # adaptation.fused, whose first layers are stored input-major: the same update to float
        # rounding, faster; every other agent runs through torch's autograd.
        fuse = (
            fused
            and config.base
            and self.n_choices == 1
            and config.base_reward == "true"
            and config.passes.epochs == 1
            and not config.offpolicy.enabled
            and config.base_gamma is None
            and not config.symmetric.enabled
            and not config.factored.enabled
            and not config.sil.enabled
            and not config.base_shared_critic
        )
        if config.base:
            self.base_actor, self.base_critic = base_networks(
                obs_dim, n_primitive, h, config.env, config.symmetric.enabled, config.factored
            )
            own = list(self.base_critic.parameters())
            if config.base_shared_critic:  # the thesis: the high level's critic, trained there
                self.base_critic, own = self.high_critic, []
            self.base_opt = RMSprop(
                list(self.base_actor.parameters()) + own,
                lr=config.base_lr if config.base_lr is not None else config.lr,
                alpha=config.rms_alpha,
                eps=config.rms_eps,
            )
        self.fused: FusedA2C | None = None
        if fuse:
            assert self.base_actor is not None and self.base_critic is not None
            assert self.base_opt is not None
            self.fused = FusedA2C(
                self.base_actor,
                self.base_critic,
                self.base_opt,
                vf_coef=config.base_vf_coef,
                gae_lambda=config.gae_lambda,
                max_grad_norm=config.max_grad_norm,
            )
        self.fused_high = FusedHigh(self) if fused and not fuse else None
        # the base network with its own critic and a plain or symmetric first layer; the
        # off-policy term stays on autograd
        own = config.base and not config.base_shared_critic and not config.factored.enabled
        numpy_base = fused and not fuse and own and not config.offpolicy.enabled
        self.fused_base = FusedBase(self) if numpy_base else None
        self.missing_last = bool(config.base_missing_last)
        self.progress = 0.0
        """Fraction of ``total_steps`` done (the trainer sets it before each update)."""

    def base_ent_coef(self) -> float:
        """The base entropy bonus at the current ``progress`` (0 at the start, 1 at the end)."""
        cfg = self.config
        if cfg.schedule.base_ent_coef_final is None:
            return cfg.base_ent_coef
        f = min(max(self.progress, 0.0), 1.0)
        return cfg.base_ent_coef + f * (cfg.schedule.base_ent_coef_final - cfg.base_ent_coef)

    def base_lr(self) -> float:
        """The base network's learning rate at the current ``progress``."""
        cfg = self.config
        lr = cfg.base_lr if cfg.base_lr is not None else cfg.lr
        if cfg.schedule.base_lr_final is None:
            return lr
        f = min(max(self.progress, 0.0), 1.0)
        return lr + f * (cfg.schedule.base_lr_final - lr)

    # -- acting ----------------------------------------------------------------------------
    def act(
        self,
        obs: np.ndarray,
        rng: np.random.Generator,
        mask: np.ndarray | None = None,
        base_mask: np.ndarray | None = None,
        greedy: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sample a high-level choice per env and, where it is the base, a primitive action
        (``greedy``: the most probable of each instead, as evaluations may ask).

        ``mask [N, K+1]`` (optional) marks the available choices, ``base_mask [N, A]`` the
        available primitive actions. Returns ``(choices [N],
        base_actions [N])`` with ``base_actions = -1`` where the base network was not picked.
        """
        if self.fused is not None:  # numpy only: no autograd to switch off
            probs = self.fused.probs(obs, None if base_mask is None else np.asarray(base_mask))
            return np.zeros(len(obs), dtype=np.int64), pick(probs, rng, greedy)
        return self._act_torch(obs, rng, mask, base_mask, greedy)

    @torch.no_grad()
    def _act_torch(
        self,
        obs: np.ndarray,
        rng: np.random.Generator,
        mask: np.ndarray | None,
        base_mask: np.ndarray | None,
        greedy: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        x = torch.from_numpy(obs)
        if self.n_choices == 1:  # nothing to choose (flat A2C, or a single option)
            choices = np.zeros(len(obs), dtype=np.int64)
        else:
            if self.fused_high is not None:
                probs = self.fused_high.actor.probs(obs, mask)
            else:
                logits = masked_logits(self.high_actor.act_forward(x), mask)
                probs = torch.softmax(logits, dim=-1).numpy()
            choices = pick(probs, rng, greedy)
        base_actions = np.full(len(obs), -1, dtype=np.int64)
        picked = choices == self.base_index
        if picked.any():
            bm = None if base_mask is None else np.asarray(base_mask)[picked]
            if self.fused_base is not None:
                bp = self.fused_base.actor.probs(obs if picked.all() else obs[picked], bm)
            else:
                xb = x if picked.all() else x[torch.from_numpy(picked)]
                bp = torch.softmax(masked_logits(self.base_actor.act_forward(xb), bm), -1).numpy()
            base_actions[picked] = pick(bp, rng, greedy)
        return choices, base_actions

    def smdp_actions(self, choices: np.ndarray, base_actions: np.ndarray) -> np.ndarray:
        """SMDPEnv actions: option k is ``k``; the base playing primitive a is ``K + a``."""
        return np.where(choices == self.base_index, self.n_options + base_actions, choices)

    # -- learning --------------------------------------------------------------------------
    def update(self, buf: RolloutBuffer) -> dict[str, float]:
        """One A2C update of the high level and one of the base network from a full rollout."""
        cfg = self.config
        if self.base_opt is not None and cfg.schedule.base_lr_final is not None:
            for group in self.base_opt.param_groups:
                group["lr"] = self.base_lr()
        if self.fused is not None:
            return self.fused.update(buf, self.base_ent_coef(), cfg.masks_base_actions)
        T, N, D = buf.T, buf.N, buf.obs_dim
        obs = torch.from_numpy(buf.obs.reshape(T * N, D))
        term, ends = buf.terminated, buf.episode_ends
        reuse = buf.next_is_next_obs()
        if (
            self.n_choices == 1
            and self.base_actor is not None
            and cfg.base_reward == "true"
            and not cfg.base_shared_critic
        ):
            # Flat A2C (base network alone, raw reward): the high level has nothing to learn.
            zeros = np.zeros((T, N), dtype=np.float32)
            return self._update_base(buf, obs, zeros, zeros, reuse)
        if self.fused_high is not None:
            stats, v_high, v_high_next = self.fused_high.update(buf)
        else:
            value, v_high, v_high_next = critic_values(self.high_critic, obs, buf, reuse)
            adv, ret = gae(
                buf.rewards, v_high, (1.0 - term) * v_high_next, buf.discounts, ends, cfg.gae_lambda
            )
            masks = buf.masks.reshape(T * N, -1) if cfg.masks_options else None
            stats = self._update_high(obs, value, buf.choices, adv, ret, masks)
        if self.base_actor is not None:
            stats.update(self._update_base(buf, obs, v_high, v_high_next, reuse))
        return stats

    def _update_high(
        self,
        obs: torch.Tensor,
        value: torch.Tensor,
        choices: np.ndarray,
        adv: np.ndarray,
        ret: np.ndarray,
        masks: np.ndarray | None = None,
    ) -> dict[str, float]:
        cfg = self.config
        logits = masked_logits(self.high_actor(obs), masks)
        logp_all = F.log_softmax(logits, dim=-1)
        a = torch.from_numpy(choices.reshape(-1))
        logp = logp_all.gather(1, a[:, None]).squeeze(1)
        entropy = masked_entropy(logp_all)
        adv_t = torch.from_numpy(adv.reshape(-1))
        ret_t = torch.from_numpy(ret.reshape(-1))
        pg_loss = -(adv_t * logp).mean()
        v_loss = F.mse_loss(value, ret_t)
        loss = pg_loss + cfg.vf_coef * v_loss - cfg.ent_coef * entropy
        self._step(self.high_opt, loss)
        return {
            "high_pg_loss": pg_loss.item(),
            "high_v_loss": v_loss.item(),
            "high_entropy": entropy.item(),
        }

    def _base_discounts(self, discounts: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The discounts of the base network's steps (``mask``): ``base_gamma`` per primitive
        step where it is set (a base step is one), else the env's."""
        g = self.config.base_gamma
        if g is None:
            return discounts
        return np.where(mask > 0, np.float32(g), discounts).astype(np.float32)

    def _base_next_values(self, buf: RolloutBuffer, v_base_next: np.ndarray) -> np.ndarray:
        """Bootstrap values of the base critic, per the rule's view of a base segment.

        ``shaping``: the shaped reward already carries ``V_high(s')`` (what follows once control
        returns), so the base's return ends with its segment: bootstrap ``V_base(s')`` only where
        the base is picked again at ``s'`` (at the rollout's end: weighted by the probability that
        it will be). ``thesis`` / ``true``: bootstrap ``V_base(s')`` always (the thesis's A2C).
        """
        alive = 1.0 - buf.terminated
        if self.config.base_reward != "shaping":
            return alive * v_base_next
        picked_next = shift_up(buf.choices == self.base_index).astype(np.float32)
        with torch.no_grad():  # masks.bootstrap: the masked policy, the one the high level uses
            logits = self.high_actor.act_forward(torch.from_numpy(buf.next_obs[-1]))
            logits = masked_logits(logits, buf.last_masks)
        p = torch.softmax(logits, dim=-1)[:, self.base_index].numpy()
        picked_next[-1] = p
        return (1.0 - buf.episode_ends) * picked_next * v_base_next

    def base_targets(
        self,
        buf: RolloutBuffer,
        mask: np.ndarray,
        value: np.ndarray,
        v_high: np.ndarray,
        v_high_next: np.ndarray,
        reuse: np.ndarray,
        critic: Any,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The base network's advantages and returns on its steps (``mask [T, N]``, in order),
        from its critic's ``value`` there; ``critic.act_forward`` values the next observations
        that no stored step holds (the torch critic, or ``adaptation.fused_agent``'s)."""
        cfg = self.config
        on = np.flatnonzero(mask.reshape(-1))
        v_base = np.zeros(mask.shape, dtype=np.float32)
        v_base.reshape(-1)[on] = value
        # V_base(s') is needed where the base is picked at s (its targets), bootstrapped
        # from the stored values where s' is the next picked step's s.
        v_base_next = next_values(critic, v_base, buf, reuse & shift_up(mask), mask)
        disc = self._base_discounts(buf.discounts, mask)
        rb = base_rewards(
            cfg.base_reward,
            buf.rewards,
            disc,
            buf.terminated,
            v_high,
            v_high_next,
            self.missing_last,
        )
        nv = self._base_next_values(buf, v_base_next)
        adv, ret = gae(rb, v_base, nv, disc, buf.episode_ends, cfg.gae_lambda, mask)
        return adv.reshape(-1)[on], ret.reshape(-1)[on]

    def _update_base(
        self,
        buf: RolloutBuffer,
        obs: torch.Tensor,
        v_high: np.ndarray,
        v_high_next: np.ndarray,
        reuse: np.ndarray,
    ) -> dict[str, float]:
        if self.fused_base is not None:
            return self.fused_base.update(buf, v_high, v_high_next, reuse)
        return self._update_base_nets(buf, obs, v_high, v_high_next, reuse)

    def _update_base_nets(
        self,
        buf: RolloutBuffer,
        obs: torch.Tensor,
        v_high: np.ndarray,
        v_high_next: np.ndarray,
        reuse: np.ndarray,
    ) -> dict[str, float]:
        cfg = self.config
        T, N = buf.T, buf.N
        mask = (buf.choices == self.base_index).astype(np.float32)
        n_on = int(mask.sum())
        traces = buf.traces if cfg.offpolicy.enabled else []
        if n_on == 0 and not traces:
            return {"base_frac": 0.0}
        assert self.base_actor is not None and self.base_critic is not None
        assert self.base_opt is not None
        loss = torch.zeros(())
        stats: dict[str, float] = {"base_frac": n_on / (T * N)}
        if n_on:
            idx = torch.from_numpy(np.flatnonzero(mask.reshape(-1)))
            all_on = n_on == T * N
            x = obs if all_on else obs[idx]
            shared = cfg.base_shared_critic  # then the critic is the high level's, trained there
            with torch.set_grad_enabled(not shared):
                value = self.base_critic(x).squeeze(1)
            adv, ret = self.base_targets(
                buf, mask, value.detach().numpy(), v_high, v_high_next, reuse, self.base_critic
            )
            a = torch.from_numpy(buf.base_actions.reshape(-1)[idx.numpy()])
            bm = None
            if cfg.masks_base_actions:
                bm = buf.base_masks.reshape(T * N, -1)[idx.numpy()]
            adv_t, ret_t = torch.from_numpy(adv), torch.from_numpy(ret)
            old_logp: torch.Tensor | None = None
            for epoch in range(cfg.passes.epochs):
                if epoch and not shared:  # a later pass: the networks moved, evaluate again
                    value = self.base_critic(x).squeeze(1)
                logp_all = F.log_softmax(masked_logits(self.base_actor(x), bm), dim=-1)
                logp = logp_all.gather(1, a[:, None]).squeeze(1)
                entropy = masked_entropy(logp_all)
                if old_logp is None:  # the first pass is A2C's update
                    old_logp = logp.detach()
                    pg = -(adv_t * logp).mean()
                else:  # PPO's clipped surrogate keeps the re-used samples' update bounded
                    ratio = torch.exp(logp - old_logp)
                    clipped = torch.clamp(ratio, 1.0 - cfg.passes.clip, 1.0 + cfg.passes.clip)
                    pg = -torch.min(ratio * adv_t, clipped * adv_t).mean()
                vl = F.mse_loss(value, ret_t)
                if shared:  # no value term: the high level trains its critic on its own targets
                    vl = vl.detach()
                loss = loss + pg + cfg.base_vf_coef * vl - self.base_ent_coef() * entropy
                if epoch == 0:
                    stats.update(
                        base_pg_loss=pg.item(), base_v_loss=vl.item(), base_entropy=entropy.item()
                    )
                    loss = loss + self._offpolicy_term(traces, stats)
                if epoch < cfg.passes.epochs - 1:
                    self._step_base(loss)
                    loss = torch.zeros(())
        else:
            loss = loss + self._offpolicy_term(traces, stats)
        self._step_base(loss)
        return stats

    def sil_update(self, replay: SelfImitationBuffer) -> dict[str, float]:
        """``sil_updates`` self-imitation steps of the base network on ``replay``: the policy
        term ``-log pi(a|s) (R - V(s))+`` and the value term ``(R - V(s))+^2 / 2``. With the
        shaping rule the base critic values what follows *beyond* ``V_high``, so the return is
        compared with ``V_high(s) + V_base(s)``."""
        assert self.base_actor is not None and self.base_critic is not None
        if self.fused_base is not None:
            return self.fused_base.sil(replay)
        return self._sil_steps(replay)

    def _sil_steps(self, replay: SelfImitationBuffer) -> dict[str, float]:
        cfg = self.config
        assert self.base_actor is not None and self.base_critic is not None
        stats: dict[str, float] = {}
        for _ in range(cfg.sil.updates):
            batch = replay.sample(cfg.sil.batch)
            if batch is None:
                return stats
            obs_np, actions, masks, returns = batch
            obs, ret = torch.from_numpy(obs_np), torch.from_numpy(returns)
            if cfg.base_reward == "shaping":
                with torch.no_grad():
                    ret = ret - self.high_critic(obs).squeeze(1)
            bm = masks if cfg.masks_base_actions else None
            logp_all = F.log_softmax(masked_logits(self.base_actor(obs), bm), dim=-1)
            logp = logp_all.gather(1, torch.from_numpy(actions)[:, None]).squeeze(1)
            value = self.base_critic(obs).squeeze(1)
            gap = (ret - value).clamp_min(0.0)
            pg = -(logp * gap.detach()).mean()
            vl = 0.5 * (gap**2).mean()
            self._step_base(pg + cfg.sil.vf_coef * vl)
            stats = {"sil_pg_loss": pg.item(), "sil_active": float((gap > 0).float().mean())}
        return stats

    def _offpolicy_term(self, traces: list[OptionTrace], stats: dict[str, float]) -> torch.Tensor:
        if not traces:
            return torch.zeros(())
        off, off_stats = offpolicy_loss(self, traces)
        stats.update(off_stats)
        return self.config.offpolicy.coef * off

    def _step_base(self, loss: torch.Tensor) -> None:
        assert self.base_opt is not None
        self._step(self.base_opt, loss)

    def _step(self, opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
        """One gradient step of ``opt``'s networks on ``loss``: backward, then clip and step.
        The two stages are methods of their own so that ``optlib bench train`` can time them
        (on its own instance)."""
        opt.zero_grad(set_to_none=True)
        self._backward(loss)
        self._optimize(opt)

    def _backward(self, loss: torch.Tensor) -> None:
        loss.backward()

    def _optimize(self, opt: torch.optim.Optimizer) -> None:
        """Clip the global gradient norm of ``opt``'s parameters, then step."""
        params = [p for g in opt.param_groups for p in g["params"]]
        nn.utils.clip_grad_norm_(params, self.config.max_grad_norm)
        opt.step()

    # -- persistence -----------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "high_actor": self.high_actor.state_dict(),
            "high_critic": self.high_critic.state_dict(),
            "high_opt": self.high_opt.state_dict(),
        }
        if self.base_actor is not None:
            assert self.base_critic is not None and self.base_opt is not None
            d.update(
                base_actor=self.base_actor.state_dict(),
                base_critic=self.base_critic.state_dict(),
                base_opt=self.base_opt.state_dict(),
            )
        return d

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.high_actor.load_state_dict(d["high_actor"])
        self.high_critic.load_state_dict(d["high_critic"])
        self.high_opt.load_state_dict(d["high_opt"])
        if self.base_actor is not None:
            assert self.base_critic is not None and self.base_opt is not None
            self.base_actor.load_state_dict(d["base_actor"])
            self.base_critic.load_state_dict(d["base_critic"])
            self.base_opt.load_state_dict(d["base_opt"])
