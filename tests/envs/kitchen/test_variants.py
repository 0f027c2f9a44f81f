"""Initial-state variants of the Kitchen (retrieval's instances): part of a task already done."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from optlib.envs.kitchen import api
from optlib.envs.kitchen.env import KitchenEnv
from optlib.envs.kitchen.spec import BROKEN, COFFEE, OBJ
from optlib.envs.kitchen.tasks import get_task, vary_world

MUG = "serve_coffee_mug_on_diningtable-v000"
EGG = "microwave_eggcracked_to_diningtable-v000"


def _needed(task: str, seed: int, vary: bool = True) -> frozenset[str]:
    env = KitchenEnv(task)
    api.reset_instance(env, seed, vary=vary)
    return frozenset(api.plan(task, env.state)[0])


def test_same_seed_same_kitchen_and_off_is_the_default():
    a, b, plain = KitchenEnv(MUG), KitchenEnv(MUG), KitchenEnv(MUG)
    for seed in range(5):
        oa, ob = api.reset_instance(a, seed), api.reset_instance(b, seed)
        assert np.array_equal(oa, ob) and a.world.key() == b.world.key()
        off = api.reset_instance(a, seed, vary=False)
        ref, _ = plain.reset(seed=seed)
        assert np.array_equal(off, ref) and a.world.key() == plain.world.key()
        assert a.pose == plain.pose  # the pose is drawn before the variant


def test_check_env_still_passes():
    check_env(KitchenEnv(MUG))


def test_needed_sets_vary():
    for task in (MUG, EGG, "put_apple_on_plate-v000+serve_coffee_cup_on_countertop-v000"):
        sets = Counter(_needed(task, s) for s in range(12))
        assert len(sets) >= 2, (task, sets)
        assert len(Counter(_needed(task, s, False) for s in range(6))) == 1


def test_a_mug_already_filled_or_an_egg_already_cracked():
    rng = np.random.default_rng(0)
    env = KitchenEnv(MUG)
    seen_filled = seen_cracked = False
    for seed in range(30):
        api.reset_instance(env, seed)
        if env.world.attr[OBJ["Mug"], COFFEE]:
            seen_filled = True
            assert "fill_mug_with_coffee" not in api.plan(MUG, env.state)[0]
    egg = KitchenEnv(EGG)
    for seed in range(30):
        api.reset_instance(egg, seed)
        if egg.world.attr[OBJ["Egg"], BROKEN]:
            seen_cracked = True
            assert "break_egg" not in api.plan(EGG, egg.state)[0]
    assert seen_filled and seen_cracked
    # p = 0: the world itself
    env.reset(seed=1)
    assert vary_world(get_task(MUG), env.world, rng, 0.0) is env.world


@pytest.mark.parametrize("seed", range(4))
def test_varied_instances_are_solved_by_their_plan(seed):
    rng = np.random.default_rng(seed)
    for task in [MUG, EGG, *api.sample_tasks(3, rng)]:
        env = KitchenEnv(task)
        api.reset_instance(env, seed)
        assert not get_task(task).satisfied(env.world)
        out = None
        for name in api.plan(task, env.state)[0]:
            out = env.teleport(api.make_option(name))
            assert out.info["action_ok"], (task, seed, name, out.info["failure"])
        assert out is not None and out.terminated, (task, seed)


def test_state_descriptor():
    env = KitchenEnv(MUG)
    env.reset(seed=0)
    d = api.state_descriptor(env.state)
    assert d.shape == (601,) and d.dtype == np.float32
    assert d[-21:-1].sum() == env.world.present.sum() and d[-1] == float(env.world.microwave_on)
