"""State abstractions: registry, spec round trip, the Kitchen's held-object transform."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.envs.abstraction import abstraction_names, from_spec
from optlib.envs.kitchen.env import KitchenEnv
from optlib.envs.kitchen.spec import OBJ


def test_registry_and_round_trip():
    assert {"none", "held-object"} <= set(abstraction_names())
    for name in ("none", "held-object"):
        a = from_spec(name, {})
        b = from_spec(*a.to_spec())
        assert a == b and b.to_spec()[0] == name
    with pytest.raises(NotFoundError, match="unknown abstraction 'blur'"):
        from_spec("blur", {})
    with pytest.raises(InvalidInputError):
        from_spec("none", {"x": 1})


def _holding(obj: str, seed: int = 0) -> np.ndarray:
    """A state with ``obj`` in hand, everything else as in the same kitchen."""
    env = KitchenEnv("put_crockery_bottle_on_table_countertop-v000", layout_seed=seed)
    env.reset(seed=0)
    w = env.world
    x = OBJ[obj]
    w.occupant[w.spot[x]] = -1
    w.spot[x], w.parent[x], w.held, w.attr[x, :] = -1, -1, x, 0
    w.attr[x, 0] = 1
    env._world_changed()
    return env.state.obs


def test_held_object_makes_the_held_thing_irrelevant():
    a = from_spec("held-object", {})
    bottle, mug = _holding("Bottle"), _holding("Mug")
    assert not np.array_equal(bottle, mug)
    ab, am = a(bottle), a(mug)
    # only the rows of the two objects differ (bottle on the counter vs mug on the counter)
    diff = np.flatnonzero((ab != am).reshape(20, 34).any(1))
    assert set(diff) <= {OBJ["Bottle"], OBJ["Mug"]}
    assert ab[0] == am[0] == 1.0  # the one "holding something" bit
    assert ab.reshape(20, 34)[OBJ["Bottle"]].sum() == 0
    batch = np.stack([bottle, mug])
    assert np.array_equal(a(batch), np.stack([ab, am]))
    t = a(torch.from_numpy(batch))
    assert isinstance(t, torch.Tensor) and np.array_equal(t.numpy(), np.stack([ab, am]))
    assert np.array_equal(from_spec("none")(bottle), bottle)


def test_held_object_refuses_craftworld():
    with pytest.raises(InvalidInputError, match="CraftWorld"):
        from_spec("held-object", {"env": "craftworld"})
    with pytest.raises(InvalidInputError, match="680"):
        from_spec("held-object")(np.zeros(2091, dtype=np.float32))


def test_held_object_feature_names():
    from optlib.envs.kitchen.api import obs_feature_names

    names = obs_feature_names()
    assert len(names) == 680 and names[0] == "Apple.isPickedUp" and names[14] == "Apple.in.Apple"
    abstract = from_spec("held-object").feature_names(names)
    assert abstract[0] == "holding" and abstract[1:] == names[1:]
