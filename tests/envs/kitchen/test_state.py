"""KitchenEnv.state_dict / load_state_dict: an episode carried through a checkpoint file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from optlib.adaptation.checkpoint import encode, from_bytes, to_bytes
from optlib.core.errors import InvalidInputError
from optlib.envs.kitchen.env import KitchenEnv

TASK = "put_egg_on_countertop-v000"


def _same_future(a: KitchenEnv, b: KitchenEnv, seed: int, n: int = 120) -> None:
    actions = np.random.default_rng(seed).integers(0, a.action_space.n, n).tolist()
    for act in actions:
        ra, rb = a.step(act), b.step(act)
        assert np.array_equal(ra[0], rb[0]) and ra[1:] == rb[1:]
        if ra[2] or ra[3]:
            break
    # the generator came along: the next kitchen and start pose are the same
    assert np.array_equal(a.reset()[0], b.reset()[0])


@pytest.mark.parametrize("layout_seed", [None, 7])
def test_state_dict_restores_another_env_mid_episode(layout_seed):
    env = KitchenEnv(TASK, layout_seed=layout_seed)
    env.reset(seed=5)
    env.teleport("pickup_egg")
    for a in (0, 1, 0):
        env.step(a)
    twin = KitchenEnv(TASK, layout_seed=layout_seed)
    obs = twin.load_state_dict(from_bytes(to_bytes(env.state_dict())))
    assert np.array_equal(obs, env.state.obs) and twin.world.held == env.world.held
    assert twin.world.key() == env.world.key() and twin.t == env.t and twin.pose == env.pose
    _same_future(env, twin, seed=1)


def test_state_dict_is_plain_data_and_checked():
    env = KitchenEnv(TASK)
    assert KitchenEnv(TASK).load_state_dict(from_bytes(to_bytes(env.state_dict()))) is None
    env.reset(seed=2)
    tree, arrays = encode(env.state_dict())
    json.dumps(tree, allow_nan=False)
    assert "layout.cells" in arrays and "world.present" in arrays
    with pytest.raises(InvalidInputError, match="cannot restore a Kitchen env"):
        KitchenEnv("put_egg_on_plate-v000").load_state_dict(env.state_dict())
    with pytest.raises(InvalidInputError, match="layout_seed"):
        KitchenEnv(TASK, layout_seed=3).load_state_dict(env.state_dict())
    # a fixed kitchen is rebuilt from its seed, not stored
    fixed = KitchenEnv(TASK, layout_seed=3)
    fixed.reset(seed=0)
    assert not any(name.startswith("layout.") for name in encode(fixed.state_dict())[1])
