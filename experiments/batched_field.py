"""Diagnostic: would a batched SMDP env (the issue's "teleport options resolve in batch") make the
hierarchical agent's option resolution cheaper at the batch sizes it trains with?

An option's teleport costs one distance field of the world (then a walk down it). This times,
per world, on TASK's worlds (seeds 0..WORLDS-1, the option ``get_wood``):

* ``bitset``: :class:`optlib.envs.craftworld.options.Field`, one world at a time (the single
  env's path: breadth-first layers as bit sets of Python ints), the grid's bit packing included;
* ``numpy_<m>``: the same field computed for m worlds at once with numpy boolean arrays
  ``[m, SIZE, SIZE]`` (one shifted OR per direction per layer), m = 1, 3 (a decision's worlds
  that chose one option of three), 10 (every world of the agent's 10 at once) and 100;

and checks that both give every free cell the same walking distance.

Usage: python experiments/batched_field.py TASK WORLDS
Prints JSON (docs/adaptation.md, "Speed of the hierarchical agent").
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from optlib.envs.craftworld import api
from optlib.envs.craftworld.options import UNREACHABLE, Field
from optlib.envs.craftworld.world import SIZE, bitmask

# (dy, dx) of DOWN, UP, LEFT, RIGHT, as the world's moves
DIRECTIONS = ((1, 0), (-1, 0), (0, -1), (0, 1))


def _pull(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """``out[:, y, x] = a[:, y + dy, x + dx]`` (False off the grid)."""
    out = np.zeros_like(a)
    ys, yd = (
        (slice(0, SIZE - dy), slice(dy, SIZE))
        if dy >= 0
        else (slice(-dy, SIZE), slice(0, SIZE + dy))
    )
    xs, xd = (
        (slice(0, SIZE - dx), slice(dx, SIZE))
        if dx >= 0
        else (slice(-dx, SIZE), slice(0, SIZE + dx))
    )
    out[:, ys, xs] = a[:, yd, xd]
    return out


def numpy_walk(grids: np.ndarray, code: int) -> np.ndarray:
    """The walking distances of :class:`Field` for every world of ``grids [m, SIZE, SIZE]`` at
    once: sources are the free cells facing a target and those one step behind them in line."""
    free, targets = grids == 0, grids == code
    sources = np.zeros_like(free)
    for dy, dx in DIRECTIONS:
        facing = _pull(targets, dy, dx) & free
        sources |= facing | (_pull(facing, dy, dx) & free)
    walk = np.full(grids.shape, UNREACHABLE, dtype=np.int64)
    layer, seen, d = sources, sources.copy(), 0
    while layer.any():
        walk[layer] = d
        grown = np.zeros_like(layer)
        for dy, dx in DIRECTIONS:
            grown |= _pull(layer, dy, dx)
        layer = grown & free & ~seen
        seen |= layer
        d += 1
    return walk


def bitset_field(grid: np.ndarray, code: int) -> Field:
    flat = grid.ravel()
    return Field(bitmask(flat == 0), bitmask(flat == code))


def _per_world_us(f, n_worlds: int, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return 1e6 * best / n_worlds


def main(task: str, worlds: int) -> dict:
    env = api.make_env(task)
    grids = []
    for seed in range(worlds):
        env.reset(seed=seed)
        grids.append(env.unwrapped.state.grid.copy())
    g = np.stack(grids)
    code = api.make_option("get_wood").code
    same = True
    walks = numpy_walk(g, code)
    for i, grid in enumerate(grids):
        field = bitset_field(grid, code)
        free = grid.ravel() == 0
        same &= all(field.walk(c) == walks[i].ravel()[c] for c in np.flatnonzero(free).tolist())
    out: dict = {"task": task, "worlds": worlds, "same_distances": bool(same), "per_world_us": {}}
    out["per_world_us"]["bitset"] = _per_world_us(
        lambda: [bitset_field(grid, code) for grid in grids], worlds
    )
    for m in (1, 3, 10, 100):
        m = min(m, worlds)
        n = worlds // m * m
        out["per_world_us"][f"numpy_{m}"] = _per_world_us(
            lambda m=m, n=n: [numpy_walk(g[i : i + m], code) for i in range(0, n, m)], n
        )
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], int(sys.argv[2])), indent=1))
