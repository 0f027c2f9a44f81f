"""GAE against hand-computed values: SMDP discounts, truncation bootstraps, broken accumulation."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.adaptation.gae import gae


def col(*xs: float) -> np.ndarray:
    """A [T, 1] array (one env)."""
    return np.array(xs, dtype=np.float64)[:, None]


def test_one_env_by_hand():
    # T = 3, lambda = 0.5, every discount 0.9, no episode end.
    r, v, nv = col(1, 0, 2), col(0.5, 1.0, 0.2), col(1.0, 0.2, 0.4)
    d = col(0.9, 0.9, 0.9)
    adv, ret = gae(r, v, nv, d, col(0, 0, 0), lam=0.5)
    d2 = 2 + 0.9 * 0.4 - 0.2  # 2.16
    d1 = 0 + 0.9 * 0.2 - 1.0  # -0.82
    d0 = 1 + 0.9 * 1.0 - 0.5  # 1.4
    a2 = d2
    a1 = d1 + 0.9 * 0.5 * a2  # 0.152
    a0 = d0 + 0.9 * 0.5 * a1  # 1.4684
    np.testing.assert_allclose(adv[:, 0], [a0, a1, a2], rtol=1e-6)
    np.testing.assert_allclose(ret[:, 0], [a0 + 0.5, a1 + 1.0, a2 + 0.2], rtol=1e-6)


def test_smdp_discount_is_per_decision():
    # An option that lasted 3 primitive steps is discounted gamma**3, in the TD error and in the
    # accumulation; a one-step decision by gamma.
    g = 0.99
    r, v, nv = col(0.0, 1.0), col(0.3, 0.6), col(0.6, 0.0)
    d = col(g**3, g)
    adv, _ = gae(r, v, nv, d, col(0, 0), lam=1.0)
    a1 = 1.0 + g * 0.0 - 0.6
    a0 = 0.0 + g**3 * 0.6 - 0.3 + g**3 * 1.0 * a1
    np.testing.assert_allclose(adv[:, 0], [a0, a1], rtol=1e-6)


def test_episode_end_cuts_accumulation_and_truncation_bootstraps():
    # Step 0 truncated: it bootstraps from its final obs value (0.7, given by the caller) and
    # takes nothing from step 1 (the next episode). Step 1 terminated: next value 0.
    r, v = col(0.0, 1.0), col(0.2, 0.5)
    nv = col(0.7, 0.0)
    adv, _ = gae(r, v, nv, col(0.9, 0.9), col(1, 1), lam=0.95)
    np.testing.assert_allclose(adv[:, 0], [0.9 * 0.7 - 0.2, 1.0 - 0.5], rtol=1e-6)


def test_broken_accumulation_inside_a_rollout():
    # The base network is picked at steps 0, 1, 3 (not 2): A_1 must not take A_2 or A_3, A_0
    # takes A_1, A_3 starts afresh, A_2 is 0.
    lam, d = 0.9, col(0.99, 0.99, 0.95, 0.99)
    r = col(0.1, 0.2, 5.0, 0.3)
    v = col(0.0, 0.1, 9.0, 0.2)
    nv = col(0.1, 0.4, 0.2, 0.5)
    mask = col(1, 1, 0, 1)
    adv, ret = gae(r, v, nv, d, col(0, 0, 0, 0), lam=lam, mask=mask)
    delta = r[:, 0] + d[:, 0] * nv[:, 0] - v[:, 0]
    a3 = delta[3]
    a1 = delta[1]  # broken: step 2 was not the base's
    a0 = delta[0] + 0.99 * lam * a1
    np.testing.assert_allclose(adv[:, 0], [a0, a1, 0.0, a3], rtol=1e-6)
    assert ret[2, 0] == 0.0
    np.testing.assert_allclose(ret[3, 0], a3 + 0.2, rtol=1e-6)


def test_envs_are_independent_columns():
    rng = np.random.default_rng(0)
    T, N = 5, 3
    arrs = [rng.normal(size=(T, N)) for _ in range(3)]
    d = np.full((T, N), 0.97)
    ends = (rng.random((T, N)) < 0.3).astype(float)
    mask = (rng.random((T, N)) < 0.6).astype(float)
    adv, _ = gae(*arrs, d, ends, 0.9, mask)
    for j in range(N):
        one, _ = gae(
            *(a[:, j : j + 1] for a in arrs), d[:, :1], ends[:, j : j + 1], 0.9, mask[:, j : j + 1]
        )
        np.testing.assert_allclose(adv[:, j], one[:, 0], rtol=1e-6)


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="values"):
        gae(
            np.zeros((3, 2)),
            np.zeros((3, 1)),
            np.zeros((3, 2)),
            np.ones((3, 2)),
            np.zeros((3, 2)),
            0.9,
        )
