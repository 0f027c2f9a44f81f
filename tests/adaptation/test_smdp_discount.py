"""SMDP discounting in the training loop: an option of duration d is discounted gamma**d."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.adaptation.config import for_env
from optlib.adaptation.trainer import Trainer


def test_rollout_discounts_are_gamma_to_the_duration():
    cfg = for_env(
        "craftworld", task="plank", options=["get_wood", "use_workshop0"], base=True, seed=1
    )
    t = Trainer(cfg)
    t.collect()
    buf = t.buf
    np.testing.assert_allclose(buf.discounts, cfg.gamma**buf.durations, rtol=1e-6)
    base = buf.choices == t.agent.base_index
    assert base.any() and (~base).any()
    assert (buf.durations[base] == 1).all()
    # teleporting options stand for their whole walk: longer than one step where they started
    assert (buf.durations[~base] > 1).any()


def test_rewards_are_discounted_within_the_option():
    # [get_wood, use_workshop0] solves plank: the env pays +1 at the goal, so an episode's
    # undiscounted return is 1 and its R_av (the sum of per-decision discounted rewards) is
    # gamma**(d - 1), d = the crafting option's length: less than the whole clock's gamma**t.
    cfg = for_env(
        "craftworld", task="plank", options=["get_wood", "use_workshop0"], base=False, seed=2
    )
    t = Trainer(cfg)
    for _ in range(4):
        t.collect()
    wins = [(ret, length, rav) for _, ret, success, length, rav in t.episodes if success]
    assert wins, "no episode solved"
    for ret, length, rav in wins:  # no penalty is possible with these two options
        assert ret == 1.0
        assert cfg.gamma ** (length - 1) < rav < 1.0


def test_the_learner_discounts_once():
    """A fixed teleport episode (get_wood, then use_workshop0: T primitive steps in two
    decisions) as the learner sees it: with V = 0 and lambda = 1, the return of the first
    decision is gamma**(T - 1), the goal's +1 discounted once over the episode's steps, not
    gamma**(2T - 1) as a clock-based goal reward gave."""
    from optlib.adaptation.gae import gae
    from optlib.envs.catalog import family
    from optlib.envs.smdp import SMDPEnv

    api = family("craftworld")
    smdp = SMDPEnv(
        api.make_env("plank"), [api.make_option("get_wood"), api.make_option("use_workshop0")],
        mode="teleport", base=False,
    )  # fmt: skip
    smdp.reset(seed=4)
    rewards, discounts, ends = [], [], []
    for choice in (0, 1):
        _, r, term, _, info = smdp.step(choice)
        rewards.append(r)
        discounts.append(info["discount"])
        ends.append(float(term))
    assert ends == [0.0, 1.0]
    T = smdp.state.t
    col = lambda xs: np.array(xs, dtype=np.float64)[:, None]  # noqa: E731
    zeros = np.zeros((2, 1))
    _, ret = gae(col(rewards), zeros, zeros, col(discounts), col(ends), 1.0)
    assert ret[0, 0] == pytest.approx(0.99 ** (T - 1))
    assert ret[1, 0] == pytest.approx(0.99 ** (info["duration"] - 1))
