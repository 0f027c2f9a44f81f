"""Initial-state variants (retrieval's instances): the needed options depend on the world."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from optlib.envs.craftworld import api
from optlib.envs.craftworld.variants import NO_VARIANTS, Variants, vary


def _needed(task: str, seed: int, vary_: bool = True) -> frozenset[str]:
    env = api.make_env(task)
    api.reset_instance(env, seed, vary=vary_)
    return frozenset(api.plan(task, env.state)[0])


def test_same_seed_same_world_and_off_is_the_default_world():
    env, again, plain = api.make_env("axe"), api.make_env("axe"), api.make_env("axe")
    for seed in range(6):
        a, b = api.reset_instance(env, seed), api.reset_instance(again, seed)
        assert np.array_equal(a, b) and np.array_equal(env.state.grid, again.state.grid)
        assert np.array_equal(env.state.inv, again.state.inv)
        off = api.reset_instance(env, seed, vary=False)
        ref, _ = plain.reset(seed=seed)
        assert np.array_equal(off, ref) and np.array_equal(env.state.grid, plain.state.grid)


def test_the_env_reset_option():
    from gymnasium.utils.env_checker import check_env

    env, plain = api.make_env("gem"), api.make_env("gem")
    for seed in range(4):
        a, _ = env.reset(seed=seed, options={"vary": True})
        b = api.reset_instance(plain, seed)
        assert np.array_equal(a, b) and np.array_equal(env.state.inv, plain.state.inv)
        c, _ = env.reset(seed=seed, options={"vary": NO_VARIANTS})
        d, _ = plain.reset(seed=seed)
        assert np.array_equal(c, d)
    check_env(api.make_env("gem"), skip_render_check=True)


def test_no_variants_is_the_world_itself():
    env = api.make_env("bridge")
    env.reset(seed=3)
    w = env.state
    grid, inv = vary(env.book, w.spec, w.grid, w.y, w.x, np.random.default_rng(0), NO_VARIANTS)
    assert np.array_equal(grid, w.grid) and inv == {}


@pytest.mark.parametrize("task", ["plank", "axe", "paper", "goldbar", "gem"])
def test_needed_sets_vary_with_the_world(task):
    sets = Counter(_needed(task, s) for s in range(16))
    assert len(sets) >= 2, sets
    assert Counter(_needed(task, s, False) for s in range(16)).most_common(1)[0][1] == 16


def test_each_variant_changes_the_plan_as_documented():
    book = api.make_env("axe").book
    env = api.make_env("axe")
    only = {
        "held": Variants(held=1.0),
        "missing": Variants(missing=1.0),
        "opened": Variants(opened=1.0),
    }
    env.reset(seed=1)
    w = env.state
    # no wood in the world: the axe is rod + iron at workshop1
    grid, inv = vary(book, w.spec, w.grid, w.y, w.x, np.random.default_rng(0), only["missing"])
    assert not (grid == book.index["wood"] + 1).any() and inv == {}
    env.set_world(grid, w.y, w.x)
    assert set(api.plan("axe", env.state)[0]) == {"get_iron", "use_workshop3", "use_workshop1"}
    # gold's pocket open: no bridge needed
    g = api.make_env("gold")
    g.reset(seed=1)
    w = g.state
    grid, _ = vary(book, w.spec, w.grid, w.y, w.x, np.random.default_rng(0), only["opened"])
    g.set_world(grid, w.y, w.x)
    assert api.plan("gold", g.state)[0] == ["get_gold"]
    # holding wood: plank needs only its workshop
    p = api.make_env("plank")
    p.reset(seed=1)
    w = p.state
    grid, inv = vary(book, w.spec, w.grid, w.y, w.x, np.random.default_rng(0), only["held"])
    assert inv == {"wood": 1}
    p.set_world(grid, w.y, w.x, inventory=inv)
    assert api.plan("plank", p.state)[0] == ["use_workshop0"]


@pytest.mark.parametrize("task", api.task_names())
def test_varied_instances_are_solved_by_their_plan(task):
    from optlib.envs.smdp import SMDPEnv

    names = api.option_names()
    for seed in (0, 1):
        env = api.make_env(task)
        smdp = SMDPEnv(env, [api.make_option(n) for n in names], mode="teleport", base=False)
        smdp.reset(seed=seed)
        api.reset_instance(env, seed)
        assert not env.state.goal_reached
        terminated = False
        for name in api.plan(task, env.state)[0]:
            _, _, terminated, truncated, info = smdp.step(names.index(name))
            assert not info["option_failed"], (task, seed, name)
        assert terminated, (task, seed)


def test_state_descriptor():
    env = api.make_env("plank")
    env.set_world(
        np.pad(np.zeros((10, 10), np.uint8), 1, constant_values=1), 5, 5, inventory={"wood": 2}
    )
    d = api.state_descriptor(env)
    assert d.shape == (2 * api.N_KINDS,) and d.dtype == np.float32
    assert d[env.book.index["wood"]] == pytest.approx(2 / 3)
    assert d[api.N_KINDS + env.book.boundary] == 1.0 and d[api.N_KINDS :].sum() == 1.0
