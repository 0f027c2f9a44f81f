"""The base network's reward rules and its critic's bootstrap (segment view vs the thesis's)."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.adaptation.base_reward import base_rewards
from optlib.core.errors import InvalidInputError

G = 0.99


def arrays():
    r = np.array([0.0, 0.0, 1.0], dtype=np.float32)
    d = np.full(3, G, dtype=np.float32)
    term = np.array([0, 0, 1], dtype=np.float32)
    vh = np.array([0.5, 0.6, 0.8], dtype=np.float32)
    vh_next = np.array([0.6, 0.8, 0.9], dtype=np.float32)  # the last is ignored: terminated
    return r, d, term, vh, vh_next


def test_shaping_is_potential_based():
    r, d, term, vh, vh_next = arrays()
    out = base_rewards("shaping", r, d, term, vh, vh_next)
    np.testing.assert_allclose(out, [G * 0.6 - 0.5, G * 0.8 - 0.6, 1.0 - 0.8], rtol=1e-6)


def test_shaping_telescopes_to_the_segment_advantage():
    # Over a base segment s0 -> s3, the discounted sum of shaped rewards is
    # sum_i G^i r_i + G^3 V(s3) - V(s0): the high-level advantage of what the segment did.
    rng = np.random.default_rng(1)
    v = rng.normal(size=4).astype(np.float32)
    r = rng.normal(size=3).astype(np.float32)
    d = np.full(3, G, dtype=np.float32)
    shaped = base_rewards("shaping", r, d, np.zeros(3), v[:-1], v[1:])
    total = sum(G**i * shaped[i] for i in range(3))
    expect = sum(G**i * r[i] for i in range(3)) + G**3 * v[3] - v[0]
    assert total == pytest.approx(expect, rel=1e-5)


def test_thesis_cases():
    r, d, term, vh, vh_next = arrays()
    case1 = base_rewards("thesis", r, d, term, vh, vh_next, missing_last=False)
    np.testing.assert_allclose(case1, [0.6, 0.8, 1.0], rtol=1e-6)  # r + V_high(s'), V=0 at end
    case2 = base_rewards("thesis", r, d, term, vh, vh_next, missing_last=True)
    np.testing.assert_allclose(case2, r)
    np.testing.assert_allclose(base_rewards("true", r, d, term, vh, vh_next), r)


def test_unknown_rule():
    r, d, term, vh, vh_next = arrays()
    with pytest.raises(InvalidInputError, match="bogus"):
        base_rewards("bogus", r, d, term, vh, vh_next)


def test_base_gamma_discounts_only_the_base_steps():
    """``base_gamma`` replaces the discount of the decisions where the base was picked (one
    primitive step each); the options' decisions keep theirs, and None keeps the env's."""
    from optlib.adaptation.agent import AugmentedAgent
    from optlib.adaptation.config import for_env

    disc = np.array([[G**7, G], [G, G**3]], dtype=np.float32)  # options ran 7 and 3 steps
    mask = np.array([[0, 1], [1, 0]], dtype=np.float32)  # where the base was picked
    agent = AugmentedAgent(for_env("craftworld", options=["get_wood"], base_gamma=0.9), 2091, 5)
    np.testing.assert_allclose(agent._base_discounts(disc, mask), [[G**7, 0.9], [0.9, G**3]])
    plain = AugmentedAgent(for_env("craftworld", options=["get_wood"]), 2091, 5)
    assert plain._base_discounts(disc, mask) is disc


def test_base_gamma_is_validated():
    from optlib.adaptation.config import for_env

    with pytest.raises(InvalidInputError, match="base_gamma"):
        for_env("craftworld", base_gamma=1.5).validate()
