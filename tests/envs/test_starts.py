"""An episode's recorded start rebuilds the world it began in, for every registered family."""

from __future__ import annotations

import json

import numpy as np
import pytest

from optlib.core.errors import InvalidInputError
from optlib.envs.catalog import families, family
from optlib.envs.starts import episode_start, reset_to_start


def _an_env(name: str):
    api = family(name)
    return api, api.make_env(api.task_names()[0])


@pytest.mark.parametrize("name", families())
def test_a_start_replays_the_world_after_unseeded_resets(name):
    api, env = _an_env(name)
    env.reset(seed=11)
    env.reset()  # the generator moves on from reset to reset
    start = episode_start(env)
    obs, _ = env.reset()
    json.dumps(start)  # plain JSON: it goes into checkpoints and run folders

    _, other = _an_env(name)
    other.reset(seed=999)
    replayed, _ = reset_to_start(other, json.loads(json.dumps(start)))
    np.testing.assert_array_equal(np.asarray(replayed), np.asarray(obs))


@pytest.mark.parametrize("name", families())
def test_a_seeded_start_is_the_seed(name):
    api, env = _an_env(name)
    start = episode_start(env, 7)
    assert start == {"seed": 7}
    obs, _ = env.reset(seed=7)
    _, other = _an_env(name)
    np.testing.assert_array_equal(np.asarray(reset_to_start(other, start)[0]), np.asarray(obs))


def test_a_start_of_another_generator_is_refused():
    _, env = _an_env("craftworld")
    env.reset(seed=0)
    bad = {"rng": {**env.unwrapped.np_random.bit_generator.state, "bit_generator": "MT19937"}}
    with pytest.raises(InvalidInputError, match="MT19937"):
        reset_to_start(env, bad)
    with pytest.raises(InvalidInputError, match="seed or an rng"):
        reset_to_start(env, {"world": 3})
