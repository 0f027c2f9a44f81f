"""The 15 pre-encoded options: specs, initiation, shortest paths, both execution modes."""

from __future__ import annotations

import json
from collections import deque

import numpy as np
import pytest

from optlib.core.errors import NotFoundError
from optlib.envs.craftworld import api
from optlib.envs.craftworld.world import DX, DY
from optlib.envs.options import Option
from optlib.envs.smdp import SMDPEnv


def test_names_and_specs():
    names = api.option_names()
    assert names[:10] == [
        f"get_{p}"
        for p in ("wood", "grass", "iron", "rock", "clay", "sand", "wool", "reed", "gold", "gem")
    ]
    assert names[10:] == [f"use_workshop{i}" for i in range(5)]
    specs = api.option_specs()
    assert [s["name"] for s in specs] == names
    for s in specs:
        assert (
            s["kind"] == "scripted" and s["abstraction"] == "none" and s["abstraction_params"] == {}
        )
        assert s["action_space"] == {"type": "Discrete", "n": 5}
        assert {"pre-encoded", "craftworld"} <= set(s["tags"])
        assert s["initiation"]["type"] == "reachable" and s["termination"]["type"] == "used"
        assert json.loads(json.dumps(s)) == s  # plain JSON data
        assert s["description"]
    gold = specs[names.index("get_gold")]["initiation"]
    assert gold["or_holding"] == "bridge" and gold["through"] == "water"


def test_make_option():
    opt = api.make_option("get_wood")
    assert isinstance(opt, Option) and opt.name == "get_wood"
    with pytest.raises(NotFoundError, match="unknown CraftWorld option 'get_diamond'"):
        api.make_option("get_diamond")


def _bfs_duration(world, target_code: int) -> int:
    """Independent check: BFS over (row, col, facing) to a state facing a target, plus the USE."""
    grid = world.grid
    start = (world.y, world.x, world.facing)
    seen = {start}
    queue = deque([(start, 0)])
    while queue:
        (y, x, f), d = queue.popleft()
        if grid[y + DY[f], x + DX[f]] == target_code:
            return d + 1
        for a in range(4):
            ny, nx = y + DY[a], x + DX[a]
            nxt = (ny, nx, a) if grid[ny, nx] == 0 else (y, x, a)
            if nxt not in seen:
                seen.add(nxt)
                queue.append((nxt, d + 1))
    return -1


def test_durations_are_shortest_paths(book):
    env = api.make_env("bridge")
    rng = np.random.default_rng(0)
    checked = 0
    for seed in range(6):
        env.reset(seed=seed)
        for _ in range(3):
            env.relocate_agent(rng)
            for name in ("get_wood", "get_iron", "get_rock", "use_workshop2", "use_workshop0"):
                opt = api.make_option(name)
                expected = _bfs_duration(env.state, opt.code)
                assert opt.can_start(env.state) == (expected > 0)
                if expected > 0:
                    assert opt.distance(env.state) == expected
                    checked += 1
    assert checked > 50


def test_teleport_and_primitive_give_the_same_world_and_reward():
    names = api.option_names()
    rng = np.random.default_rng(1)
    for seed in range(8):
        worlds = {}
        choices = rng.integers(0, len(names), 6).tolist()
        for mode in ("teleport", "primitive"):
            env = api.make_env("sword")
            smdp = SMDPEnv(env, [api.make_option(n) for n in names], mode=mode, base=False)
            smdp.reset(seed=seed)
            trace = []
            for c in choices:
                obs, r, term, trunc, info = smdp.step(c)
                trace.append(
                    (r, term, trunc, info["duration"], info["option_failed"], obs.tobytes())
                )
                if term or trunc:
                    break
            s = env.state
            worlds[mode] = (trace, s.grid.tobytes(), s.inv.tobytes(), s.y, s.x, s.facing, s.t)
        assert worlds["teleport"] == worlds["primitive"]


def test_teleport_result_lists_the_primitive_actions():
    env = api.make_env("plank")
    env.reset(seed=2)
    opt = api.make_option("get_wood")
    planned = opt.teleport(env.state)
    smdp = SMDPEnv(env, [opt], mode="primitive", base=False)
    _, _, _, _, info = smdp.step(0)
    assert info["trace_actions"] == planned.actions and info["duration"] == planned.duration
    assert planned.actions[-1] == 4 and info["trace_obs"].shape == (planned.duration, 2091)


def test_guarded_options_need_their_tool(book, world_grid):
    grid = world_grid(
        gold=[(1, 1)], water=[(1, 2), (2, 1)], gem=[(10, 10)], stone=[(10, 9), (9, 10)]
    )
    env = api.make_env("gold")
    env.set_world(grid, 5, 5)
    get_gold, get_gem = api.make_option("get_gold"), api.make_option("get_gem")
    assert not get_gold.can_start(env.state) and not get_gem.can_start(env.state)
    env.set_world(grid, 5, 5, inventory={"bridge": 1, "axe": 1})
    assert get_gold.can_start(env.state) and get_gem.can_start(env.state)
    out = env.teleport(get_gold)
    inv = env.state.inv
    assert out.terminated and inv[book.index["gold"]] == 1 and inv[book.index["bridge"]] == 0
    assert (env.state.grid == book.index["water"] + 1).sum() == 1  # one water cell crossed
    env2 = api.make_env("gem")
    env2.set_world(grid, 5, 5, inventory={"axe": 1})
    out = env2.teleport(get_gem)
    assert out.terminated and env2.state.inv[book.index["axe"]] == 1


def test_failed_option_costs_one_step(world_grid):
    env = api.make_env("plank")
    env.set_world(world_grid(), 5, 5)  # nothing to get
    smdp = SMDPEnv(env, [api.make_option("get_wood")], mode="teleport", base=True)
    _, r, term, trunc, info = smdp.step(0)
    assert info["option_failed"] and info["duration"] == 1 and r == 0.0 and env.state.t == 1
    assert (env.state.y, env.state.x) == (5, 5)


class _WalkRight(Option):
    """A stand-in for a learned option: it reads only ``state.obs`` (the inventory bits)."""

    name = "walk_right_until_wood"
    max_steps = 6

    def can_start(self, state) -> bool:
        return True

    def policy(self, state) -> int:
        wood_ahead = state.obs[13 * 41 + 8]  # local cell (dy 0, dx +1) holds wood
        return 4 if wood_ahead else 3

    def should_stop(self, state) -> bool:
        return bool(state.obs[-41 + 8])  # holding wood


def test_other_options_see_fresh_observations_when_teleported(world_grid):
    env = api.make_env("plank")
    env.set_world(world_grid(wood=[(5, 8)]), 5, 5, facing=3)
    modes = {}
    for mode in ("teleport", "primitive"):
        env.set_world(world_grid(wood=[(5, 8)]), 5, 5, facing=3)
        smdp = SMDPEnv(env, [_WalkRight()], mode=mode, base=False)
        _, _, _, _, info = smdp.step(0)
        modes[mode] = (info["duration"], env.state.inv.tobytes(), env.state.x)
    assert modes["teleport"] == modes["primitive"]
    assert env.state.inv[8] == 1  # it walked up to the wood and picked it up


def test_teleport_of_an_option_that_cannot_start_waits(world_grid):
    env = api.make_env("plank")
    env.set_world(world_grid(grass=[(5, 6)]), 5, 5, facing=3)
    out = env.teleport(api.make_option("get_wood"))  # no wood: must not USE the faced grass
    assert out.duration == 1 and env.state.inv.sum() == 0 and env.state.grid[5, 6] != 0
