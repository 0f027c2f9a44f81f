"""Intra-option off-policy learning of the base network from the options' primitive actions
(``AgentConfig.offpolicy``, primitive mode): the A2T rule with truncated importance weights."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from optlib.adaptation.base_reward import base_rewards
from optlib.adaptation.buffer import OptionTrace
from optlib.adaptation.gae import gae


def offpolicy_loss(agent: Any, traces: list[OptionTrace]) -> tuple[torch.Tensor, dict[str, float]]:
    """The A2T rule on the options' primitive actions, with truncated importance weights.

    Every primitive step (s, a, s') that an option played is a one-step transition for the
    base network: advantage = the one-step TD error of the base critic on the base reward
    (GAE with lambda 0, so no product of ratios is needed), policy-gradient term weighted by
    ``rho = min(rho_bar, pi_base(a|s) / mu(a|s))`` (mu = the option's own probability), which
    keeps the update an importance-weighted estimate of the base policy's gradient.
    """
    cfg = agent.config
    s = np.concatenate([t.obs for t in traces]).astype(np.float32)
    a = np.concatenate([t.actions for t in traces]).astype(np.int64)
    mu = np.concatenate([t.behaviour_probs for t in traces]).astype(np.float32)
    s_next = np.concatenate([np.concatenate([t.obs[1:], t.end_obs[None]]) for t in traces]).astype(
        np.float32
    )
    M = len(a)
    r = np.zeros(M, dtype=np.float32)
    term = np.zeros(M, dtype=np.float32)
    last = np.zeros(M, dtype=np.float32)
    ends = np.cumsum([len(t.actions) for t in traces]) - 1
    r[ends] = [t.reward for t in traces]
    term[ends] = [float(t.terminated) for t in traces]
    last[ends] = 1.0
    disc = np.full(M, cfg.gamma if cfg.base_gamma is None else cfg.base_gamma, np.float32)
    xs, xn = torch.from_numpy(s), torch.from_numpy(s_next)
    with torch.no_grad():
        vh = agent.high_critic(xs).squeeze(1).numpy()
        vh_next = agent.high_critic(xn).squeeze(1).numpy()
        vb = agent.base_critic(xs).squeeze(1).numpy()
        vb_next = agent.base_critic(xn).squeeze(1).numpy()
    rb = base_rewards(cfg.base_reward, r, disc, term, vh, vh_next, agent.missing_last)
    if cfg.base_reward == "shaping":
        nv = (1.0 - last) * vb_next  # the option's run ends the segment
    else:
        nv = (1.0 - term) * vb_next
    # T = 1, N = M: one-step TD errors through the same tested GAE function.
    adv, ret = gae(rb[None], vb[None], nv[None], disc[None], last[None], 0.0)
    logp_all = F.log_softmax(agent.base_actor(xs), dim=-1)
    at = torch.from_numpy(a)
    logp = logp_all.gather(1, at[:, None]).squeeze(1)
    with torch.no_grad():
        rho = torch.clamp(
            logp.exp() / torch.from_numpy(mu).clamp_min(1e-8), max=cfg.offpolicy.rho_bar
        )
    value = agent.base_critic(xs).squeeze(1)
    pg = -(rho * torch.from_numpy(adv[0]) * logp).mean()
    vl = (rho * (value - torch.from_numpy(ret[0])) ** 2).mean()
    loss = pg + cfg.base_vf_coef * vl
    return loss, {"off_pg_loss": pg.item(), "off_rho": rho.mean().item(), "off_n": float(M)}
