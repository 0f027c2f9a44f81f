"""The grid's 8 symmetries: transformed observations are the transformed world's, and actions map
so that stepping commutes with the transform."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.envs.craftworld import api
from optlib.envs.craftworld.world import SIZE, World

OBS_PERMS, ACT_PERMS = api.symmetries()


def transformed(world: World, g: int) -> World:
    """``world`` mirrored / rotated by symmetry ``g`` (bits: transpose, flip rows, flip cols)."""
    grid, y, x = world.grid.copy(), world.y, world.x
    if g & 4:
        grid, y, x = grid.T.copy(), x, y
    if g & 2:
        grid, y = grid[::-1].copy(), SIZE - 1 - y
    if g & 1:
        grid, x = grid[:, ::-1].copy(), SIZE - 1 - x
    out = World(world.book, world.spec, grid, y, x)
    out.facing = int(ACT_PERMS[g][world.facing])  # facings are the moves' directions
    out.inv[:] = world.inv
    out.inventory_changed()
    out.obs = out.observe()
    return out


def test_they_are_permutations_with_the_identity_first():
    assert OBS_PERMS.shape == (8, api.OBS_DIM) and ACT_PERMS.shape == (8, api.N_ACTIONS)
    for p in (*OBS_PERMS, *ACT_PERMS):
        assert sorted(p.tolist()) == list(range(len(p)))
    assert (OBS_PERMS[0] == np.arange(api.OBS_DIM)).all()
    assert (ACT_PERMS[:, 4] == 4).all()  # USE is USE in every frame
    assert len({tuple(p) for p in OBS_PERMS}) == 8


@pytest.mark.parametrize("g", range(8))
def test_a_transformed_world_is_seen_through_the_permutation(g):
    env = api.make_env("bridge")
    env.reset(seed=g)
    world = env.unwrapped.state
    assert np.array_equal(world.observe()[OBS_PERMS[g]], transformed(world, g).observe())


@pytest.mark.parametrize("g", range(8))
def test_stepping_commutes_with_the_symmetry(g):
    """Play random actions in a world and their images in its transform: the observations
    stay each other's images (the facing is mapped too, so every USE acts on the image cell)."""
    env = api.make_env("plank")
    env.reset(seed=10 + g)
    a_world = env.unwrapped.state.copy()
    b_world = transformed(a_world, g)
    rng = np.random.default_rng(g)
    for a in rng.integers(0, 5, size=60):
        a_world.apply(int(a))
        b_world.apply(int(ACT_PERMS[g][a]))
        assert np.array_equal(a_world.observe()[OBS_PERMS[g]], b_world.observe())
