"""SMDP discounting in the training loop: an option of duration d is discounted gamma**d."""

from __future__ import annotations

import numpy as np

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
    # [get_wood, use_workshop0] solves plank: the decision that crafts the plank is paid
    # gamma**t, t = the episode's primitive clock at the goal (summed durations).
    cfg = for_env(
        "craftworld", task="plank", options=["get_wood", "use_workshop0"], base=False, seed=2
    )
    t = Trainer(cfg)
    for _ in range(4):
        t.collect()
    assert t.episodes, "no episode ended"
    wins = [(ret, length) for _, ret, success, length in t.episodes if success]
    assert wins
    for ret, length in wins:  # no penalty is possible with these two options
        assert abs(ret - cfg.gamma**length) < 1e-6
