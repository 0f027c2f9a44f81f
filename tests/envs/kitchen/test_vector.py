"""KitchenVectorEnv: the vector API, autoreset, same transitions as single envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import optlib.envs  # noqa: F401
from optlib.envs.kitchen.env import KitchenEnv
from optlib.envs.kitchen.vector import KitchenVectorEnv

TASK = "put_egg_on_countertop-v000"


def test_vector_matches_single_envs():
    n = 3
    venv = KitchenVectorEnv(n, TASK, max_steps=15)
    singles = [KitchenEnv(TASK, max_steps=15) for _ in range(n)]
    obs, _ = venv.reset(seed=10)
    for i, e in enumerate(singles):
        assert np.array_equal(obs[i], e.reset(seed=10 + i)[0])
    rng = np.random.default_rng(0)
    done = np.zeros(n, bool)
    for _ in range(40):
        a = rng.integers(0, 44, size=n)
        obs, r, term, trunc, info = venv.step(a)
        for i, e in enumerate(singles):
            if done[i]:
                o = e.reset()[0]
                assert r[i] == 0 and not term[i]
            else:
                o, ri, ti, tri, _ = e.step(a[i])
                assert r[i] == ri and term[i] == ti and trunc[i] == tri
            assert np.array_equal(obs[i], o)
        done = term | trunc
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP


def test_make_vec_entry_point():
    venv = gym.make_vec(
        "optlib/Kitchen-v0", num_envs=2, vectorization_mode="vector_entry_point", task=TASK
    )
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (2, 680)
