"""One CraftWorld episode's state and rules: the world generator, the transition, the observation.

Grid cells hold ``kind + 1`` (0 is an empty cell); the agent is not a kind and stands on an empty
cell. The env (``env.py``) and the batched env (``vector.py``) share the task specs, the generator
and the observation tables here, so that they give the same transitions.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from optlib.envs.craftworld.cookbook import Cookbook

SIZE = 12
"""The grid is SIZE x SIZE: a ring of boundary around a (SIZE-2) x (SIZE-2) interior."""
N_ACTIONS = 5
DOWN, UP, LEFT, RIGHT, USE = range(5)
ACTION_NAMES = ("DOWN", "UP", "LEFT", "RIGHT", "USE")
DY = (1, -1, 0, 0)
DX = (0, 0, -1, 1)
LOCAL = 5
"""Side of the egocentric one-hot window."""
BLOCK = 5
"""The 25 x 25 window is max-pooled in BLOCK x BLOCK blocks (5 x 5 of them)."""
WIDE = BLOCK * BLOCK
PENALTY = -0.3
"""Reward for picking up a primitive that no recipe of the goal needs."""

CORNERS = (
    ((1, 1), ((1, 2), (2, 1))),
    ((1, SIZE - 2), ((1, SIZE - 3), (2, SIZE - 2))),
    ((SIZE - 2, 1), ((SIZE - 3, 1), (SIZE - 2, 2))),
    ((SIZE - 2, SIZE - 2), ((SIZE - 3, SIZE - 2), (SIZE - 2, SIZE - 3))),
)
"""Pocket cells for guarded primitives: the corner, and its two interior neighbours (the wall)."""


def obs_dim(n_kinds: int) -> int:
    """LOCAL^2 one-hots + 5x5 pooled one-hots + inventory bits: 2091 for 41 kinds."""
    return (LOCAL * LOCAL + BLOCK * BLOCK + 1) * n_kinds


def _bands() -> tuple[np.ndarray, np.ndarray]:
    """Which rows (cols) each of the 5 pooled blocks covers, for every agent row (col)."""
    rows = np.zeros((SIZE, BLOCK, SIZE), dtype=bool)
    masks = np.zeros((SIZE, BLOCK), dtype=np.uint16)
    for p in range(SIZE):
        for b in range(BLOCK):
            lo = p - WIDE // 2 + BLOCK * b
            for r in range(max(lo, 0), min(lo + BLOCK, SIZE)):
                rows[p, b, r] = True
                masks[p, b] |= np.uint16(1 << r)
    return rows, masks


BAND_ROWS, BAND_MASK = _bands()


@dataclass(frozen=True)
class TaskSpec:
    """What a task's generator places and how its reward is scored."""

    name: str
    goal: int
    needed: frozenset[int]
    penalty: np.ndarray
    """(n_kinds,) float: the reward of picking up each kind (PENALTY if the goal never needs it)."""
    objects: tuple[int, ...]
    """Kinds placed at random interior cells (workshops, primitives)."""
    pockets: tuple[tuple[int, int], ...]
    """(guarded primitive, obstacle) pairs, each walled into its own corner."""


@functools.cache
def task_spec(book: Cookbook, name: str) -> TaskSpec:
    """The spec of the task whose goal is kind ``name`` (must be one of ``book.goals``)."""
    from optlib.envs.craftworld.planner import supply  # planner -> world only via this call

    goal = book.index[name]
    needed = book.needs(goal)
    penalty = np.zeros(book.n_kinds, dtype=np.float64)
    for p in book.primitives:
        if p not in needed:
            penalty[p] = PENALTY
    counts = supply(book, goal)
    objects: list[int] = list(book.workshops)
    for p in book.primitives:
        if p in book.guarded:
            continue
        # several of each needed primitive (one more than the hungriest shortest plan), two of
        # each distractor
        objects += [p] * (max(2, counts.get(p, 0)) + 1 if p in needed else 2)
    pockets = tuple((p, o) for p, o in book.guarded.items())
    return TaskSpec(name, goal, needed, penalty, tuple(objects), pockets)


def _reach(free: int, start: int) -> int:
    """Flood fill on a SIZE*SIZE bitmask (bit r*SIZE+c); the boundary ring stops wrap-around."""
    reach = 1 << start
    while True:
        grown = (reach | (reach << 1) | (reach >> 1) | (reach << SIZE) | (reach >> SIZE)) & free
        grown |= reach
        if grown == reach:
            return reach
        reach = grown


def generate(
    book: Cookbook, spec: TaskSpec, rng: np.random.Generator
) -> tuple[np.ndarray, int, int]:
    """A random world for ``spec``: (grid of kind+1 codes, agent row, agent col).

    Guarded primitives sit in distinct random corners behind their obstacle; the other objects
    and the agent take random distinct free interior cells. A draw is kept only if every object
    outside the pockets (and every obstacle) can be reached from the agent; else it redraws.
    """
    interior = [(r, c) for r in range(1, SIZE - 1) for c in range(1, SIZE - 1)]
    for _ in range(1000):
        grid = np.zeros((SIZE, SIZE), dtype=np.uint8)
        grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = book.boundary + 1
        corners = rng.permutation(len(CORNERS))[: len(spec.pockets)]
        for (item, obstacle), ci in zip(spec.pockets, corners, strict=True):
            (r, c), wall = CORNERS[ci]
            grid[r, c] = item + 1
            for wr, wc in wall:
                grid[wr, wc] = obstacle + 1
        free = [cell for cell in interior if grid[cell] == 0]
        picks = rng.choice(len(free), size=len(spec.objects) + 1, replace=False)
        for kind, i in zip(spec.objects, picks[:-1], strict=True):
            grid[free[i]] = kind + 1
        y, x = free[picks[-1]]
        flat = grid.ravel()
        free_bits = sum(1 << i for i in np.flatnonzero(flat == 0).tolist())
        reach = _reach(free_bits, y * SIZE + x)
        near = reach | (reach << 1) | (reach >> 1) | (reach << SIZE) | (reach >> SIZE)
        must = [int(p) for p, _ in spec.pockets]
        targets = np.flatnonzero((flat > 0) & (flat != book.boundary + 1))
        ok = all((near >> int(i)) & 1 for i in targets.tolist() if int(flat[i]) - 1 not in must)
        if ok:
            return grid, int(y), int(x)
    raise RuntimeError(f"could not place a reachable world for task {spec.name!r}")


class World:
    """The full state of one episode: grid, agent (row, col, facing), inventory, clock.

    This is what ``env.unwrapped.state`` returns. ``obs`` is the current observation; options
    and the planner read ``grid``, ``y``, ``x``, ``facing``, ``inv`` (counts per kind),
    ``used_on`` (kind the last USE acted on, -1 if none) and ``picked`` (kind picked up by the
    last step, -1 if none).
    """

    __slots__ = (
        "book",
        "spec",
        "grid",
        "y",
        "x",
        "facing",
        "inv",
        "t",
        "used_on",
        "picked",
        "obs",
        "_pad",
        "_rows",
        "_bands",
    )

    def __init__(self, book: Cookbook, spec: TaskSpec, grid: np.ndarray, y: int, x: int) -> None:
        self.book = book
        self.spec = spec
        self.grid = grid
        self.y, self.x, self.facing = y, x, DOWN
        self.inv = np.zeros(book.n_kinds, dtype=np.int16)
        self.t = 0
        self.used_on = -1
        self.picked = -1
        # Observation caches: the grid padded for the local window, per-row column bitmasks of
        # every kind, and their OR over each pooled row band (updated when a cell empties).
        self._pad = np.zeros((SIZE + LOCAL - 1,) * 2, dtype=np.uint8)
        self._pad[LOCAL // 2 : LOCAL // 2 + SIZE, LOCAL // 2 : LOCAL // 2 + SIZE] = grid
        k = book.n_kinds
        rows = np.zeros((SIZE, k + 1), dtype=np.uint16)
        bits = (np.uint16(1) << np.arange(SIZE, dtype=np.uint16))[None, :]
        for code in range(1, k + 1):
            rows[:, code] = ((grid == code) * bits).sum(axis=1, dtype=np.uint16)
        self._rows = rows[:, 1:].copy()
        self._bands = np.bitwise_or.reduce(
            np.where(BAND_ROWS[..., None], self._rows[None, None], np.uint16(0)), axis=2
        )
        self.obs = self.observe()

    # -- copying ------------------------------------------------------------------------------
    def copy(self) -> World:
        w = object.__new__(World)
        w.book, w.spec = self.book, self.spec
        w.grid, w.inv = self.grid.copy(), self.inv.copy()
        w.y, w.x, w.facing, w.t = self.y, self.x, self.facing, self.t
        w.used_on, w.picked = self.used_on, self.picked
        w.obs = self.obs.copy()
        w._pad, w._rows, w._bands = self._pad.copy(), self._rows.copy(), self._bands.copy()
        return w

    # -- rules --------------------------------------------------------------------------------
    def faced(self) -> tuple[int, int]:
        return self.y + DY[self.facing], self.x + DX[self.facing]

    def clear(self, r: int, c: int) -> None:
        """Empty cell (r, c) and keep the observation caches in step."""
        k = int(self.grid[r, c]) - 1
        self.grid[r, c] = 0
        self._pad[r + LOCAL // 2, c + LOCAL // 2] = 0
        self._rows[r, k] &= np.uint16(~(1 << c) & 0xFFFF)
        col = self._rows[:, k]
        self._bands[:, :, k] = np.bitwise_or.reduce(
            np.where(BAND_ROWS, col[None, None, :], np.uint16(0)), axis=2
        )

    def apply(self, action: int) -> float:
        """One primitive step (the clock advances); returns the pick-up penalty part of reward."""
        self.t += 1
        self.used_on = self.picked = -1
        if action < USE:
            self.facing = action
            ny, nx = self.y + DY[action], self.x + DX[action]
            if self.grid[ny, nx] == 0:
                self.y, self.x = ny, nx
            return 0.0
        r, c = self.faced()
        code = int(self.grid[r, c])
        if code == 0:
            return 0.0
        k = code - 1
        book = self.book
        self.used_on = k
        if k in book.obstacles:
            o = book.obstacles[k]
            if self.inv[o.tool] > 0:
                self.clear(r, c)
                if o.consumed:
                    self.inv[o.tool] -= 1
            return 0.0
        if k in book.at_workshop:
            recipe = book.craft(k, self.inv)
            if recipe is not None:
                for i, n in recipe.use:
                    self.inv[i] -= n
                self.inv[recipe.item] += 1
            return 0.0
        if k == book.boundary:
            return 0.0
        # a primitive: pick it up
        self.clear(r, c)
        self.inv[k] += 1
        self.picked = k
        return float(self.spec.penalty[k])

    @property
    def goal_reached(self) -> bool:
        return bool(self.inv[self.spec.goal] > 0)

    # -- observation --------------------------------------------------------------------------
    def observe(self) -> np.ndarray:
        """The 2091-vector (uint8): local one-hots, pooled one-hots, inventory bits."""
        k = self.book.n_kinds
        n_local = LOCAL * LOCAL * k
        out = np.empty(obs_dim(k), dtype=np.uint8)
        window = self._pad[self.y : self.y + LOCAL, self.x : self.x + LOCAL]
        out[:n_local] = onehot_table(k)[window].ravel()
        pooled = out[n_local : 2 * n_local].view(bool).reshape(BLOCK, BLOCK, k)
        np.not_equal(
            self._bands[self.y][:, None, :] & BAND_MASK[self.x][None, :, None], 0, out=pooled
        )
        np.greater(self.inv, 0, out=out[2 * n_local :].view(bool))
        return out


@functools.cache
def onehot_table(n_kinds: int) -> np.ndarray:
    """(n_kinds + 1, n_kinds) uint8: row ``code`` is the one-hot of kind ``code - 1`` (0: none)."""
    return np.eye(n_kinds + 1, n_kinds, k=-1, dtype=np.uint8)
