"""Helpers shared by the CraftWorld tests: worlds drawn by hand, plans played in either mode."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.envs.craftworld import api
from optlib.envs.craftworld.cookbook import load_cookbook
from optlib.envs.craftworld.world import SIZE
from optlib.envs.smdp import SMDPEnv


@pytest.fixture
def book():
    return load_cookbook()


@pytest.fixture
def world_grid(book):
    """``world_grid(wood=[(5, 6)], ...)``: the boundary ring plus those kinds at those cells."""

    def make(**cells: list[tuple[int, int]]) -> np.ndarray:
        grid = np.zeros((SIZE, SIZE), dtype=np.uint8)
        grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = book.boundary + 1
        for name, where in cells.items():
            for cell in where:
                grid[cell] = book.index[name] + 1
        return grid

    return make


@pytest.fixture
def play_plan():
    return _play_plan


def _play_plan(task: str, seed: int, mode: str, plan_index: int = 0):
    """Reset ``task`` with ``seed`` and play the planner's sequence through the SMDP layer.

    Returns (env, total undiscounted env reward, terminated, info of the last step).
    """
    names = api.option_names()
    env = api.make_env(task)
    smdp = SMDPEnv(env, [api.make_option(n) for n in names], mode=mode, base=False)
    smdp.reset(seed=seed)
    seq = api.plan(task, env.state)[plan_index]
    total, terminated, info = 0.0, False, {}
    for name in seq:
        _, _, terminated, truncated, info = smdp.step(names.index(name))
        assert not info["option_failed"], (task, seed, name)
        total += info["env_reward"]
        if terminated or truncated:
            break
    return env, total, terminated, info
