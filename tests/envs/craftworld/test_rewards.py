"""Rewards as the thesis's Table 2 counts them: gamma**t at the goal, -0.3 per stray pick-up."""

from __future__ import annotations

import pytest

from optlib.envs.craftworld import api


def test_one_step_solve_gives_gamma(world_grid):
    env = api.make_env("gold")
    grid = world_grid(gold=[(5, 6)])
    env.set_world(grid, 5, 5, facing=3)
    _, reward, terminated, truncated, info = env.step(4)
    assert reward == pytest.approx(0.99) and terminated and not truncated
    assert info["goal_reached"] and info["picked"] == "gold"


def test_goal_reward_is_gamma_to_the_steps_taken(play_plan):
    env, total, terminated, _ = play_plan("bridge", seed=0, mode="primitive")
    assert terminated and total == pytest.approx(0.99**env.state.t)


def test_stray_pickups_cost_and_needed_ones_do_not(world_grid):
    env = api.make_env("plank")
    grid = world_grid(grass=[(5, 6)], wood=[(5, 4)])
    env.set_world(grid, 5, 5, facing=3)
    _, r, *_ = env.step(4)
    assert r == pytest.approx(-0.3)
    env.step(2)  # face the wood
    _, r, *_ = env.step(4)
    assert r == 0.0


def test_tools_for_guarded_goals_are_needed(world_grid):
    env = api.make_env("gold")
    grid = world_grid(wood=[(5, 6)])
    env.set_world(grid, 5, 5, facing=3)
    _, r, *_ = env.step(4)
    assert r == 0.0  # wood makes the bridge that reaches gold


def test_teleport_discounts_like_the_primitive_run():
    names = api.option_names()
    env = api.make_env("plank")
    env.reset(seed=5)
    out = env.teleport(api.make_option("get_grass"))  # a stray pick-up at the option's end
    assert out.reward == pytest.approx(-0.3)
    assert out.discounted_reward == pytest.approx(-0.3 * 0.99 ** (out.duration - 1))
    assert "get_grass" in names
