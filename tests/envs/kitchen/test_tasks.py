"""Tasks: the catalogue, the grammar, goal descriptors, sampling and the planner."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.envs.kitchen import api
from optlib.envs.kitchen.env import KitchenEnv
from optlib.envs.kitchen.tasks import GOAL_DIM, TABLE5, get_task


def test_table5_first_then_generated():
    names = api.task_names()
    assert names[:6] == list(TABLE5) and len(names) > 50 and len(set(names)) == len(names)
    assert "serve_microwaved_egg_on_table_countertop-v000" in names
    t = get_task("serve_coffee_egg_on_table_countertop-v000")
    assert t.recipe[-1] == "puton_countertop" and len(t.conditions) == 4


def test_every_generated_task_builds_and_its_recipe_solves_it():
    for i, name in enumerate(api.task_names()[6:]):
        env = KitchenEnv(name)
        env.reset(seed=i)
        for o in get_task(name).recipe:
            out = env.teleport(o)
            assert out.info["action_ok"], (name, o, out.info["failure"])
        assert out.terminated, name


def test_composites_and_bad_names():
    t = get_task("put_apple_on_plate-v000+serve_coffee_mug_on_countertop-v000")
    assert len(t.recipe) == 5 and len(t.conditions) == 3
    with pytest.raises(InvalidInputError, match="share objects"):
        get_task("put_apple_on_plate-v000+put_apple_on_bowl-v000")
    with pytest.raises(NotFoundError):
        get_task("put_apple_on_moon-v000")


def test_goal_descriptor_fixed_size():
    ds = [api.goal_descriptor(n) for n in api.task_names()]
    assert all(d.shape == (GOAL_DIM,) and d.dtype == np.float32 for d in ds)
    assert len({d.tobytes() for d in ds}) == len(ds)  # distinct goals, distinct descriptors


def test_sample_tasks_deterministic_and_valid():
    a = api.sample_tasks(30, np.random.default_rng(0))
    assert a == api.sample_tasks(30, np.random.default_rng(0))
    assert any("+" in n for n in a)
    env = KitchenEnv(a[0])
    env.reset(seed=0)


def test_plan_shortest_first_and_solves():
    task = "serve_coffee_egg_on_table_countertop-v000"
    env = KitchenEnv(task)
    env.reset(seed=0)
    plans = api.plan(task, env.state)
    assert plans and all(len(p) >= len(plans[0]) for p in plans)
    snap = env.snapshot()
    for p in plans[:3]:
        env.restore(snap)
        for o in p:
            out = env.teleport(o)
        assert out.terminated, p


def test_plan_from_mid_state_and_done_state():
    task = "put_egg_on_plate-v000"
    env = KitchenEnv(task)
    env.reset(seed=2)
    env.teleport("pickup_mug")  # an unrelated object in hand
    plans = api.plan(task, env.state)
    assert plans[0][0] == "puton_countertop" or "puton_" in plans[0][0]
    for o in plans[0]:
        env.teleport(o)
    assert get_task(task).satisfied(env.world)
    assert api.plan(task, env.state) == [[]]


def test_sampled_tasks_are_solved_by_their_first_plan():
    for i, name in enumerate(api.sample_tasks(12, np.random.default_rng(1))):
        env = KitchenEnv(name)
        env.reset(seed=i)
        plans = api.plan(name, env.state)
        assert plans and plans[0], name
        for o in plans[0]:
            out = env.teleport(o)
        assert out.terminated, (name, plans[0])
