"""CraftWorldEnv: spaces, seeding, bad input, rendering, the extras (relocate, snapshot, state)."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from optlib.adaptation.checkpoint import encode, from_bytes, to_bytes
from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.envs.craftworld import api
from optlib.envs.craftworld.env import CraftWorldEnv
from optlib.envs.craftworld.world import SIZE, generate, generate_batch, reachable, task_spec


def test_spaces_and_api_constants():
    env = api.make_env("plank")
    assert env.action_space.n == api.N_ACTIONS == 5
    assert env.observation_space.shape == (api.OBS_DIM,) == (2091,)
    assert env.observation_space.dtype == np.uint8
    assert env.gamma == 0.99
    assert api.task_names()[:3] == ["plank", "rope", "hammer"] and api.task_names()[-2:] == [
        "gold",
        "gem",
    ]
    assert len(api.task_names()) == 25


def test_same_seed_same_world_and_episode():
    a, b = api.make_env("bridge"), api.make_env("bridge")
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    assert (oa == ob).all() and (a.state.grid == b.state.grid).all()
    actions = np.random.default_rng(0).integers(0, 5, 300).tolist()
    for act in actions:
        ra, rb = a.step(act), b.step(act)
        assert (ra[0] == rb[0]).all() and ra[1:4] == rb[1:4]
        if ra[2] or ra[3]:
            a.reset()
            b.reset()
    c = api.make_env("bridge")
    c.reset(seed=8)
    assert not (c.state.grid == a.state.grid).all() or c.state.y != a.state.y


def test_generated_worlds_hold_what_the_task_needs(book):
    for task in ("plank", "bridge", "sword", "gold", "gem", "goldbar"):
        env = api.make_env(task)
        for seed in range(5):
            env.reset(seed=seed)
            grid = env.state.grid
            for w in book.workshops:
                assert (grid == w + 1).sum() == 1
            for p in book.guarded:
                assert (grid == p + 1).sum() == 1
            for p in book.needs(book.index[task]):
                assert (grid == p + 1).sum() >= 1
            assert grid[env.state.y, env.state.x] == 0
            assert (
                reachable(grid, env.state.y, env.state.x) >> (env.state.y * SIZE + env.state.x)
            ) & 1


def test_the_one_world_generator_draws_the_batchs_world(book):
    # the single env's generate and the batched env's generate_batch: one rule, two codes
    for task in ("plank", "bridge", "gold", "gem", "goldbar"):
        spec = task_spec(book, task)
        for seed in range(300):
            grid, y, x = generate(book, spec, np.random.default_rng(seed))
            grids, ys, xs = generate_batch(book, spec, [np.random.default_rng(seed)])
            assert (grid == grids[0]).all() and (y, x) == (ys[0], xs[0]), (task, seed)


def test_moves_turn_and_step_only_into_empty_cells(world_grid):
    env = api.make_env("plank")
    grid = world_grid(wood=[(5, 6)])
    env.set_world(grid, 5, 5)
    env.step(3)  # RIGHT into wood: turn only
    assert (env.state.y, env.state.x, env.state.facing) == (5, 5, 3)
    env.step(1)  # UP: move
    assert (env.state.y, env.state.x, env.state.facing) == (4, 5, 1)
    env.set_world(grid, 1, 1)
    env.step(1)  # into the boundary
    assert (env.state.y, env.state.x) == (1, 1)


def test_use_picks_up_crafts_and_removes_obstacles(book, world_grid):
    env = api.make_env("goldbar")
    grid = world_grid(wood=[(5, 6)], workshop2=[(4, 5)], water=[(6, 5)])
    env.set_world(grid, 5, 5, facing=3, inventory={"iron": 1})
    _, r, _, _, info = env.step(4)
    assert info["picked"] == "wood" and r == 0.0 and env.state.grid[5, 6] == 0
    env.step(1)  # face workshop2
    _, _, _, _, info = env.step(4)
    inv = env.state.inv
    assert (
        inv[book.index["bridge"]] == 1
        and inv[book.index["wood"]] == 0
        and inv[book.index["iron"]] == 0
    )
    assert info["picked"] is None
    env.step(0)  # face water
    env.step(4)
    assert env.state.grid[6, 5] == 0 and inv[book.index["bridge"]] == 0


def test_stone_keeps_the_axe(book, world_grid):
    env = api.make_env("gem")
    grid = world_grid(stone=[(5, 6)])
    env.set_world(grid, 5, 5, facing=3, inventory={"axe": 1})
    env.step(4)
    assert env.state.grid[5, 6] == 0 and env.state.inv[book.index["axe"]] == 1


def test_truncates_at_100_primitive_steps():
    env = api.make_env("plank")
    env.reset(seed=0)
    for t in range(1, 101):
        _, _, terminated, truncated, info = env.step(1 if t % 2 else 0)
        assert info["t"] == t
        if terminated:
            pytest.fail("a back-and-forth walk should not make a plank")
    assert truncated
    with pytest.raises(InvalidInputError, match="episode is over"):
        env.step(0)


@pytest.mark.parametrize("action", [-1, 5, 1.5, "a", None])
def test_bad_actions_are_refused(action):
    env = api.make_env("plank")
    env.reset(seed=0)
    with pytest.raises(InvalidInputError, match="action"):
        env.step(action)


def test_bad_construction_and_use():
    with pytest.raises(NotFoundError, match="unknown CraftWorld task 'diamond'"):
        api.make_env("diamond")
    with pytest.raises(InvalidInputError, match="max_steps"):
        CraftWorldEnv("plank", max_steps=0)
    with pytest.raises(InvalidInputError, match="render_mode"):
        CraftWorldEnv("plank", render_mode="human")
    with pytest.raises(InvalidInputError, match="before reset"):
        CraftWorldEnv("plank").step(0)


def test_render_text_and_rgb():
    env = api.make_env("bridge", render_mode="ansi")
    env.reset(seed=1)
    text = env.render()
    lines = text.splitlines()
    assert len(lines) == SIZE + 1 and all(len(row) == 2 * SIZE for row in lines[:SIZE])
    assert "@" in text and "goal=bridge" in lines[-1]
    env = api.make_env("bridge", render_mode="rgb_array")
    env.reset(seed=1)
    img = env.render()
    assert img.shape == (SIZE * 16, SIZE * 16, 3) and img.dtype == np.uint8
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 5


def test_relocate_keeps_the_world_and_clock():
    env = api.make_env("bridge")
    env.reset(seed=2)
    env.step(0)
    grid, t = env.state.grid.copy(), env.state.t
    rng = np.random.default_rng(0)
    cells = {(env.state.y, env.state.x)}
    for _ in range(20):
        obs = env.relocate_agent(rng)
        assert (env.state.grid == grid).all() and env.state.t == t
        assert grid[env.state.y, env.state.x] == 0 and (obs == env.state.obs).all()
        cells.add((env.state.y, env.state.x))
    assert len(cells) > 5


def test_snapshot_restore_round_trip():
    env = api.make_env("bridge")
    env.reset(seed=3)
    snap = env.snapshot()
    actions = np.random.default_rng(1).integers(0, 5, 60).tolist()
    first = [env.step(a)[:4] for a in actions]
    env.restore(snap)
    again = [env.step(a)[:4] for a in actions]
    for (o1, *r1), (o2, *r2) in zip(first, again, strict=True):
        assert (o1 == o2).all() and r1 == r2
    with pytest.raises(InvalidInputError, match="snapshot of task 'bridge'"):
        api.make_env("plank").restore(snap)
    with pytest.raises(InvalidInputError, match="CraftWorld snapshot"):
        env.restore("not a snapshot")


def _through_a_file(state):
    """``state`` after the trip a checkpoint makes: strict JSON plus safetensors bytes."""
    return from_bytes(to_bytes(state))


def test_state_dict_restores_another_env_mid_episode():
    env = api.make_env("bridge")
    env.reset(seed=4)
    for a in (0, 3, 4, 1):
        env.step(a)
    env.teleport(api.make_option("get_wood"))  # a cell emptied: the tables were updated in place
    twin = api.make_env("bridge")
    obs = twin.load_state_dict(_through_a_file(env.state_dict()))
    assert (obs == env.state.obs).all() and twin.state.spec is twin.spec_task
    assert twin.state._table.pool.base is twin.state._table.table  # views rebuilt, not copies
    assert (twin.state._table.table == env.state._table.table).all()
    actions = np.random.default_rng(3).integers(0, 5, 80).tolist()
    for a in actions:
        ra, rb = env.step(a), twin.step(a)
        assert (ra[0] == rb[0]).all() and ra[1:4] == rb[1:4]
        if ra[2] or ra[3]:
            break
    # the env's generator came along: the next episodes are the same worlds
    assert (env.reset()[0] == twin.reset()[0]).all()


def test_state_dict_is_plain_data_and_checked():
    env = api.make_env("bridge")
    assert api.make_env("bridge").load_state_dict(_through_a_file(env.state_dict())) is None
    env.reset(seed=5)
    tree, arrays = encode(env.state_dict())
    json.dumps(tree, allow_nan=False)  # nothing but JSON values besides the arrays
    assert set(arrays) == {"world.grid", "world.inv", "world.obs"}
    with pytest.raises(InvalidInputError, match="task 'bridge' cannot restore"):
        api.make_env("plank").load_state_dict(env.state_dict())


def test_a_copied_env_continues_the_same_episode():
    env = api.make_env("bridge")
    env.reset(seed=4)
    for a in (0, 3, 4, 1):
        env.step(a)
    twin = copy.deepcopy(env)
    actions = np.random.default_rng(3).integers(0, 5, 80).tolist()
    for a in actions:
        ra, rb = env.step(a), twin.step(a)
        assert (ra[0] == rb[0]).all() and ra[1:4] == rb[1:4]
        if ra[2] or ra[3]:
            break
    # the twin's observation table is its own (views rebuilt, not shared with the original)
    assert twin.state._table.pool.base is twin.state._table.table
