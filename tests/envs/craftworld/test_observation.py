"""The 2091-value observation, checked against a direct (slow) reading of its definition."""

from __future__ import annotations

import numpy as np

from optlib.envs.craftworld import api
from optlib.envs.craftworld.world import SIZE


def reference_obs(world) -> np.ndarray:
    """local 5x5 one-hots, 25x25 window max-pooled in 5x5 blocks, inventory bits (row-major)."""
    k = world.book.n_kinds
    local = np.zeros((5, 5, k), dtype=np.uint8)
    pooled = np.zeros((5, 5, k), dtype=np.uint8)
    for r in range(SIZE):
        for c in range(SIZE):
            code = int(world.grid[r, c])
            if code == 0:
                continue
            dy, dx = r - world.y, c - world.x
            if abs(dy) <= 2 and abs(dx) <= 2:
                local[dy + 2, dx + 2, code - 1] = 1
            if abs(dy) <= 12 and abs(dx) <= 12:
                pooled[(dy + 12) // 5, (dx + 12) // 5, code - 1] = 1
    return np.concatenate([local.ravel(), pooled.ravel(), (world.inv > 0).astype(np.uint8)])


def test_layout_by_hand(book, world_grid):
    env = api.make_env("plank")
    grid = world_grid(wood=[(5, 6)])
    obs = env.set_world(grid, 5, 5, inventory={"iron": 2})
    k = book.n_kinds
    local = obs[: 25 * k].reshape(5, 5, k)
    assert local[2, 3, book.index["wood"]] == 1  # right of the agent
    assert local[2, 2].sum() == 0  # the agent's own cell is empty
    assert local[0, 0, book.index["boundary"]] == 0  # (3, 3) is interior
    pooled = obs[25 * k : 50 * k].reshape(5, 5, k)
    assert pooled[2, 2, book.index["wood"]] == 1  # same central block
    assert pooled[:, :, book.index["boundary"]].sum() > 0
    inventory = obs[50 * k :]
    assert inventory.tolist() == [int(i == book.index["iron"]) for i in range(k)]


def test_observation_matches_the_definition_along_random_episodes():
    for task in ("bridge", "gem"):
        env = api.make_env(task)
        env.reset(seed=11)
        rng = np.random.default_rng(2)
        for _ in range(400):
            obs, _, terminated, truncated, _ = env.step(int(rng.integers(5)))
            assert obs.dtype == np.uint8 and obs.shape == (2091,)
            assert (obs == reference_obs(env.state)).all()
            if terminated or truncated:
                env.reset()


def test_observation_after_options_matches_the_definition():
    env = api.make_env("sword")
    env.reset(seed=4)
    for name in api.plan("sword", env.state)[0]:
        out = env.teleport(api.make_option(name))
        assert (out.obs == reference_obs(env.state)).all()


def test_feature_names_follow_the_layout(book, world_grid):
    names = api.obs_feature_names()
    assert len(names) == api.OBS_DIM and len(set(names)) == api.OBS_DIM
    env = api.make_env("plank")
    obs = env.set_world(world_grid(wood=[(5, 6)]), 5, 5, inventory={"iron": 1})
    on = {names[i] for i in obs.nonzero()[0]}
    assert "local[2,3].wood" in on and "pooled[2,2].wood" in on and "inventory.iron" in on
