"""Success in the batched collectors is :func:`optlib.core.metrics.successes`, the one rule:
a world that reached its goal and was reset in the same step counts as a success (before, the
flat agent's batched env read the new episode's ``goal_reached`` and counted none)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from optlib.adaptation.collector import BatchedEnvs
from optlib.envs.catalog import family
from optlib.envs.smdp import SMDPEnv


def _plank_actions(seed: int) -> list[int]:
    """The planner's options played in primitive mode on the single env of ``seed``: the
    primitive actions that reach plank's goal there (the test's script, not the agent's)."""
    api = family("craftworld")
    env = api.make_env("plank")
    env.reset(seed=seed)
    smdp = SMDPEnv(env, [], mode="primitive", base=True)
    actions: list[int] = []
    for name in api.plan("plank", env.unwrapped.state)[0]:
        out = smdp.run_primitive(api.make_option(name))
        actions += out.actions
    assert out.terminated
    return actions


def test_a_goal_reached_and_reset_in_the_same_step_is_a_success():
    seed = 4000
    actions = _plank_actions(seed)
    vec = gym.make_vec(
        "optlib/CraftWorld-v0",
        num_envs=2,
        vectorization_mode="vector_entry_point",
        task="plank",
        autoreset_mode="same_step",
    )
    obs, _ = vec.reset(seed=[seed, seed + 1])
    envs = BatchedEnvs(vec, gamma=0.99)
    active = np.ones(2, bool)
    successes = []
    for a in actions:
        d = envs.step(obs, np.array([a, 4]), np.ones(2, bool), active)
        obs = d["new_obs"]
        successes.append(bool(d["success"][0]))
        assert not d["success"][1]  # world 1 never gets there
    assert successes[-1] and d["ended"][0] and not any(successes[:-1])
    assert not np.array_equal(d["next_obs"][0], d["new_obs"][0])  # it was reset in that step


def test_batched_is_refused_where_the_vector_env_cannot_reset_in_the_same_step():
    import pytest

    from optlib.adaptation.config import for_env
    from optlib.adaptation.trainer import Trainer
    from optlib.core.errors import InvalidInputError

    cfg = for_env("kitchen", task="put_egg_on_countertop-v000", options=[], num_envs=2)
    with pytest.raises(InvalidInputError, match="no same-step autoreset"):
        Trainer(cfg, batched=True)  # before: a TypeError from KitchenEnv's constructor
