"""Generalised Advantage Estimation over SMDP decisions, with broken accumulation.

One function serves both learners:

* the high-level policy: every decision counts (``mask`` all ones); a decision that ran an option
  for ``d`` primitive steps is discounted by ``gamma**d`` (``discounts``);
* the base network: only the decisions where it was picked count (``mask``); the backward
  accumulation is *broken* wherever it was not picked, even inside one rollout (the thesis,
  Section 4.2), so a base step never takes credit through steps that other options played.
"""

from __future__ import annotations

import numpy as np


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    discounts: np.ndarray,
    episode_ends: np.ndarray,
    lam: float,
    mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Advantages and returns, arrays of shape ``[T, N]`` (T steps of N envs).

    Args:
        rewards: reward of step t (for an option: its discounted sum over its duration).
        values: V(s_t).
        next_values: the bootstrap value of step t's next state, *explicit* for every step: 0 where
            the episode terminated, V(final observation) where it was truncated, V(s_{t+1})
            otherwise. The caller decides, so truncation is never mistaken for termination.
        discounts: the discount of step t, ``gamma ** duration_t``.
        episode_ends: 1 where step t ended its episode (terminated or truncated): the
            accumulation from step t+1 (the next episode) does not flow back into t.
        lam: GAE lambda, applied once per decision.
        mask: 1 where step t belongs to this learner. Elsewhere the advantage is 0 and the
            accumulation is broken: A_t takes A_{t+1} only if step t+1 is masked in too.

    Returns:
        ``(advantages, returns)`` with ``returns = advantages + values`` on masked steps, 0 elsewhere.

    ``delta_t = r_t + discounts_t * next_values_t - values_t`` and
    ``A_t = m_t * (delta_t + discounts_t * lam * (1 - end_t) * m_{t+1} * A_{t+1})``.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    T = rewards.shape[0]
    values = np.asarray(values, dtype=np.float64)
    next_values = np.asarray(next_values, dtype=np.float64)
    discounts = np.asarray(discounts, dtype=np.float64)
    ends = np.asarray(episode_ends, dtype=np.float64)
    checks = [
        ("values", values),
        ("next_values", next_values),
        ("discounts", discounts),
        ("episode_ends", ends),
    ]
    if mask is not None:
        m = np.asarray(mask, dtype=np.float64)
        checks.append(("mask", m))
    for name, arr in checks:
        if arr.shape != rewards.shape:
            raise ValueError(f"gae: {name} has shape {arr.shape}, rewards {rewards.shape}")
    deltas = rewards + discounts * next_values - values
    carry = discounts * lam * (1.0 - ends)
    adv = np.zeros_like(rewards)
    last = np.zeros(rewards.shape[1:], dtype=np.float64)
    if mask is None:  # the same arithmetic with m = 1 (multiplying by 1.0 is exact), cheaper
        for t in range(T - 1, -1, -1):
            last = deltas[t] + carry[t] * last
            adv[t] = last
        return adv.astype(np.float32), (adv + values).astype(np.float32)
    next_mask = np.zeros(rewards.shape[1:], dtype=np.float64)
    for t in range(T - 1, -1, -1):
        last = m[t] * (deltas[t] + carry[t] * next_mask * last)
        adv[t] = last
        next_mask = m[t]
    returns = (adv + values) * m
    return adv.astype(np.float32), returns.astype(np.float32)
