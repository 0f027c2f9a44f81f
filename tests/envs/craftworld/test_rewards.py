"""Rewards as the thesis's Table 2 counts them: +1 at the goal, -0.3 per stray pick-up, and an
option's reward discounted over its own length; the ``clock`` variant pays ``gamma**t``."""

from __future__ import annotations

import pytest

from optlib.core.errors import InvalidInputError
from optlib.envs.craftworld import api


def test_one_step_solve_gives_one(world_grid):
    env = api.make_env("gold")
    grid = world_grid(gold=[(5, 6)])
    env.set_world(grid, 5, 5, facing=3)
    _, reward, terminated, truncated, info = env.step(4)
    assert reward == 1.0 and terminated and not truncated
    assert info["goal_reached"] and info["picked"] == "gold"


def test_goal_reward_is_one_whatever_the_clock(play_plan):
    env, total, terminated, _ = play_plan("bridge", seed=0, mode="primitive")
    assert terminated and env.state.t > 1 and total == 1.0


def test_the_clock_variant_pays_gamma_to_the_steps_taken(world_grid):
    env = api.make_env("gold", reward="clock")
    env.set_world(world_grid(gold=[(5, 6)]), 5, 5, facing=3)
    env.step(2)  # left, then back: two steps before the goal
    env.step(3)
    _, reward, terminated, *_ = env.step(4)
    assert terminated and reward == pytest.approx(0.99**3)
    with pytest.raises(InvalidInputError, match="unknown CraftWorld reward"):
        api.make_env("gold", reward="gamma")


def test_r_av_of_the_planners_sequence_by_hand():
    """Teleport mode: R_av = the sum of each decision's reward discounted over its own length,
    so the planner's plank sequence earns gamma**(d_last - 1) (the +1 arrives on the last step
    of the last option), whatever the first option cost."""
    from optlib.envs.smdp import SMDPEnv

    names = ["get_wood", "use_workshop0"]
    env = api.make_env("plank")
    smdp = SMDPEnv(env, [api.make_option(n) for n in names], mode="teleport", base=False)
    smdp.reset(seed=3)
    durations, rav = [], 0.0
    for i in (0, 1):
        _, r, term, _, info = smdp.step(i)
        durations.append(info["duration"])
        rav += r
    assert term and durations[0] > 1 and durations[1] > 1
    assert rav == pytest.approx(0.99 ** (durations[1] - 1))
    assert sum(durations) == env.state.t  # ... not gamma**(t - 1) on the episode's clock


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
