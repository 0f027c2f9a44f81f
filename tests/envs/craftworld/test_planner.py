"""The planner: shortest option sequences that solve every task, in both execution modes."""

from __future__ import annotations

import pytest

from optlib.core.errors import NotFoundError
from optlib.envs.craftworld import api


def test_bridge_plans_as_the_thesis():
    env = api.make_env("bridge")
    env.reset(seed=0)
    plans = api.plan("bridge", env.state)
    assert plans[0] == ["get_wood", "get_iron", "use_workshop2"]
    assert ["get_iron", "get_wood", "use_workshop2"] in plans
    assert all(len(p) == 3 for p in plans)


def test_plans_are_shortest_first_and_ordered():
    env = api.make_env("axe")
    env.reset(seed=0)
    plans = api.plan("axe", env.state)
    assert len({len(p) for p in plans}) == 1
    assert plans == sorted(plans, key=lambda p: [api.option_names().index(n) for n in p])


@pytest.mark.parametrize("task", api.task_names())
def test_every_task_is_solved_in_both_modes(task, play_plan):
    for seed in (0, 1):
        results = []
        for mode in ("teleport", "primitive"):
            env, total, terminated, _ = play_plan(task, seed, mode)
            assert terminated, (task, seed, mode)
            assert total == pytest.approx(1.0)  # the thesis's +1 at the goal, no stray pick-up
            results.append((env.state.t, env.state.grid.tobytes(), env.state.inv.tobytes()))
        assert results[0] == results[1]


def test_plan_from_a_later_state_uses_what_is_held(world_grid):
    env = api.make_env("bridge")
    env.reset(seed=3)
    env.teleport(api.make_option("get_wood"))
    assert api.plan("bridge", env.state)[0] == ["get_iron", "use_workshop2"]


def test_gold_plan_builds_a_bridge_first():
    env = api.make_env("gold")
    env.reset(seed=0)
    assert api.plan("gold", env.state)[0] == ["get_wood", "get_iron", "use_workshop2", "get_gold"]


def test_no_plan_when_the_world_lacks_it(world_grid):
    env = api.make_env("plank")
    env.set_world(world_grid(workshop0=[(3, 3)]), 5, 5)
    assert api.plan("plank", env.state) == []
    env.set_world(world_grid(), 5, 5, inventory={"plank": 1})
    assert api.plan("plank", env.state) == [[]]


def test_plan_bad_input():
    env = api.make_env("plank")
    env.reset(seed=0)
    with pytest.raises(NotFoundError, match="unknown CraftWorld task 'pizza'"):
        api.plan("pizza", env.state)
    with pytest.raises(NotFoundError, match="not a CraftWorld state"):
        api.plan("plank", object())
    assert api.plan("plank", env) == api.plan("plank", env.state)


def test_goal_descriptor():
    d = api.goal_descriptor("bridge")
    assert d.dtype.name == "float32" and d.shape == (41,) and d.sum() == 1.0
    assert d.argmax() == 8 + 10 + api.task_names().index("bridge")
    with pytest.raises(NotFoundError):
        api.goal_descriptor("pizza")


@pytest.mark.parametrize("task", ["bed", "axe", "lantern", "goldbar", "sword", "gem", "flag"])
def test_plans_from_mid_episode_states_solve_the_task(task):
    """After random primitive steps (stray pick-ups, half-made items), the plan still works."""
    import numpy as np

    rng = np.random.default_rng(0)
    solved = 0
    for seed in range(6):
        env = api.make_env(task, max_steps=400)
        env.reset(seed=seed)
        # wander, with more USEs than chance, picking things up and crafting on the way
        for a in rng.choice(5, size=40, p=[0.15, 0.15, 0.15, 0.15, 0.4]).tolist():
            _, _, term, _, _ = env.step(a)
            if term:
                break
        if term:
            continue
        plans = api.plan(task, env.state)
        assert plans, (task, seed)
        for name in plans[0]:
            out = env.teleport(api.make_option(name))
            assert out.duration > 0
        assert env.state.goal_reached, (task, seed, plans[0])
        solved += 1
    assert solved >= 4
