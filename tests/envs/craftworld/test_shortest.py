"""The exhaustive primitive search: the fewest steps to the goal, whatever the options do."""

from __future__ import annotations

import pytest

from optlib.envs.craftworld import api
from optlib.envs.smdp import SMDPEnv


def _plank_env(world_grid, **cells):
    env = api.make_env("plank")
    env.set_world(world_grid(**cells), 5, 5)
    return env


def test_wood_below_workshop_above_takes_three_steps(world_grid):
    # facing down at the wood: USE (t=1), UP bumps into workshop0 and turns (t=2), USE (t=3)
    env = _plank_env(world_grid, wood=[(6, 5)], workshop0=[(4, 5)])
    assert api.shortest_steps(env) == 3


def test_the_search_picks_the_better_wood_where_get_wood_takes_the_nearest(world_grid):
    # wood A (5, 3) is nearest; wood B (5, 8) lies on the way to workshop0 (5, 9):
    # RIGHT, RIGHT, USE (B), RIGHT, USE = 5 steps
    cells = dict(wood=[(5, 3), (5, 8)], workshop0=[(5, 9)])
    assert api.shortest_steps(_plank_env(world_grid, **cells)) == 5
    env = _plank_env(world_grid, **cells)
    smdp = SMDPEnv(env, [api.make_option("get_wood"), api.make_option("use_workshop0")])
    for i in (0, 1):
        smdp.step(i)
    assert env.state.goal_reached and env.state.t > 5


def test_none_when_the_goal_is_out_of_reach(world_grid):
    env = _plank_env(world_grid, wood=[(5, 3), (5, 8)], workshop0=[(5, 9)])
    assert api.shortest_steps(env, max_steps=4) is None
    assert api.shortest_steps(_plank_env(world_grid, workshop0=[(5, 9)])) is None


def test_a_reached_goal_costs_nothing_more(world_grid):
    env = api.make_env("plank")
    env.set_world(world_grid(), 5, 5, inventory={"plank": 1})
    assert api.shortest_steps(env) == 0


@pytest.mark.parametrize("task", ["plank", "bridge", "axe"])
def test_never_longer_than_the_planners_option_sequence(task, play_plan):
    for seed in range(4):
        env = api.make_env(task)
        env.reset(seed=seed)
        fastest = api.shortest_steps(env)
        played, _, terminated, _ = play_plan(task, seed, "teleport")
        assert terminated and fastest is not None
        assert fastest <= played.state.t


@pytest.mark.parametrize("task", ["plank", "bridge", "axe", "rope"])
def test_the_layout_search_finds_what_copying_every_node_finds(task):
    """The fast search (a world kept per grid-and-inventory layout, USE memoised per faced
    cell) and the plainest one (a copy of the world per node) agree, reachable or not."""
    from optlib.envs.craftworld.shortest import shortest_steps, shortest_steps_by_copies

    for seed in range(6):
        env = api.make_env(task)
        env.reset(seed=seed)
        world = env.unwrapped.state
        for limit in (env.max_steps, 9):
            assert shortest_steps(world, limit) == shortest_steps_by_copies(world, limit)


def _legs_by_copies(world, options, limit):
    """The plainest search for :func:`finishing_legs`: every state by breadth-first copies, each
    option run from each state first reached at ``t``, kept where it reaches the goal at T."""
    from optlib.envs.craftworld.shortest import _key, shortest_steps_by_copies

    best = shortest_steps_by_copies(world, limit)
    if best is None:
        return -1, []
    seen, layer, legs = {_key(world)}, [world], []
    while layer and layer[0].t < best:
        nxt = []
        for w in layer:
            for o in options:
                if o.available(w):
                    run = o.teleport(w)
                    sim = w.copy(observe=False)
                    stray = any(sim.apply(a) < 0 for a in run.actions)
                    if not stray and sim.goal_reached and w.t + run.duration == best:
                        legs.append(run.duration)
            for a in range(5):
                m = w.copy(observe=False)
                if m.apply(a) >= 0 and not m.goal_reached and _key(m) not in seen:
                    seen.add(_key(m))
                    nxt.append(m)
        layer = nxt
    return best, legs


def test_the_option_runs_that_end_a_fastest_path(world_grid):
    """Facing the wood below with workshop0 above: USE, UP (a turn), USE is fastest (T = 3);
    ``use_workshop0`` ends it from right after the pick-up (2 steps: turn, USE) or after the
    turn (1); ``get_wood`` never ends it."""
    from optlib.envs.craftworld.shortest import finishing_legs

    env = _plank_env(world_grid, wood=[(6, 5)], workshop0=[(4, 5)])
    world = env.state
    opts = [api.make_option("get_wood"), api.make_option("use_workshop0")]
    best, legs = finishing_legs(world, opts, 100)
    assert best == 3 and sorted(legs) == [1, 2]
    assert finishing_legs(world, opts[:1], 100) == (3, [])
    assert finishing_legs(world, opts, 2) == (-1, [])
    assert api.finishing_legs(env, ["use_workshop0"]) == (3, [2, 1])


@pytest.mark.parametrize(
    ("task", "names"),
    [("plank", ["get_wood", "use_workshop0"]), ("bridge", ["get_wood", "use_workshop2"])],
)
def test_finishing_legs_finds_what_copying_every_node_finds(task, names):
    from optlib.envs.craftworld.shortest import finishing_legs

    opts = [api.make_option(n) for n in names]
    for seed in range(4):
        env = api.make_env(task)
        env.reset(seed=seed)
        world = env.unwrapped.state
        best, legs = finishing_legs(world, opts, env.max_steps)
        ref_best, ref_legs = _legs_by_copies(world, opts, env.max_steps)
        assert best == ref_best and sorted(legs) == sorted(ref_legs) and legs
