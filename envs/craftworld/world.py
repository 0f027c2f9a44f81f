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
from optlib.envs.craftworld.obs import BLOCK, LOCAL, SIZE, ObsTable

N_ACTIONS = 5
DOWN, UP, LEFT, RIGHT, USE = range(5)
ACTION_NAMES = ("DOWN", "UP", "LEFT", "RIGHT", "USE")
DY = (1, -1, 0, 0)
DX = (0, 0, -1, 1)
PENALTY = -0.3
"""Reward for picking up a primitive that no recipe of the goal needs."""

CORNERS = (
    ((1, 1), ((1, 2), (2, 1))),
    ((1, SIZE - 2), ((1, SIZE - 3), (2, SIZE - 2))),
    ((SIZE - 2, 1), ((SIZE - 3, 1), (SIZE - 2, 2))),
    ((SIZE - 2, SIZE - 2), ((SIZE - 3, SIZE - 2), (SIZE - 2, SIZE - 3))),
)
"""Pocket cells for guarded primitives: the corner, and its two interior neighbours (the wall)."""


def _moat(corner: int) -> tuple[int, ...]:
    """Interior cells next to a pocket's wall: kept free so that the wall can be reached."""
    (r, c), wall = CORNERS[corner]
    pocket = {(r, c), *wall}
    out = set()
    for wr, wc in wall:
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            q = (wr + dr, wc + dc)
            if q not in pocket and 0 < q[0] < SIZE - 1 and 0 < q[1] < SIZE - 1:
                out.add(q[0] * SIZE + q[1])
    return tuple(sorted(out))


MOATS = tuple(_moat(i) for i in range(len(CORNERS)))


def discounts(gamma: float, max_steps: int) -> np.ndarray:
    """``gamma**t`` for t = 0..max_steps, the goal reward by step (one table for both envs)."""
    return np.float64(gamma) ** np.arange(max_steps + 1, dtype=np.float64)


def obs_dim(n_kinds: int) -> int:
    """LOCAL^2 one-hots + 5x5 pooled one-hots + inventory bits: 2091 for 41 kinds."""
    return (LOCAL * LOCAL + BLOCK * BLOCK + 1) * n_kinds


@dataclass(frozen=True, eq=False)  # identity hash: specs key the generator's templates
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
    groups: tuple[tuple[int, int, int], ...]
    """(start, end, need): of ``objects[start:end]`` (one kind), ``need`` must be reachable."""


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
    groups = []
    for kind in dict.fromkeys(objects):  # runs of one kind, in order
        start = objects.index(kind)
        end = start + objects.count(kind)
        need = 1 if kind in book.workshops else max(1, counts.get(kind, 0)) if kind in needed else 0
        if need:
            groups.append((start, end, need))
    return TaskSpec(name, goal, needed, penalty, tuple(objects), pockets, tuple(groups))


def _reach(free: int, start: int) -> int:
    """Flood fill on a SIZE*SIZE bitmask (bit r*SIZE+c); the boundary ring stops wrap-around."""
    reach = 1 << start
    while True:
        grown = (reach | (reach << 1) | (reach >> 1) | (reach << SIZE) | (reach >> SIZE)) & free
        grown |= reach
        if grown == reach:
            return reach
        reach = grown


def _bits(mask: np.ndarray) -> int:
    """A flat bool array as a Python int (bit i = mask[i])."""
    return int.from_bytes(np.packbits(mask, bitorder="little").tobytes(), "little")


def _grow(bits: int) -> int:
    return bits | (bits << 1) | (bits >> 1) | (bits << SIZE) | (bits >> SIZE)


def reachable(grid: np.ndarray, y: int, x: int) -> int:
    """Bitmask of the free cells the agent at (y, x) can walk to."""
    return _reach(_bits(grid.ravel() == 0), y * SIZE + x)


_INTERIOR = np.array([r * SIZE + c for r in range(1, SIZE - 1) for c in range(1, SIZE - 1)])
_RING = np.array([i for i in range(SIZE * SIZE) if i not in set(_INTERIOR.tolist())])


def generate(
    book: Cookbook, spec: TaskSpec, rng: np.random.Generator
) -> tuple[np.ndarray, int, int]:
    """A random world for ``spec``: (grid of kind+1 codes, agent row, agent col).

    Guarded primitives sit in distinct random corners behind their obstacle (the cells next to
    the obstacle are left free); the other objects take random distinct free interior cells and
    the agent a random free cell. A draw is kept only if what the goal needs (every workshop,
    the primitives of its hungriest shortest plan, an obstacle cell of each pocket) can be
    reached from the agent; else it redraws.
    """
    codes = np.asarray(spec.objects, dtype=np.uint8) + 1
    n_obj = len(codes)
    for _ in range(1000):
        corners = rng.permutation(len(CORNERS))[: len(spec.pockets)]
        base, free, walls = _template(book.boundary, spec, tuple(corners.tolist()))
        flat = base.copy()
        cells = free[rng.permutation(len(free))[:n_obj]]
        flat[cells] = codes
        empty = flat == 0  # exactly the free interior cells: the ring and pockets are filled
        open_cells = np.flatnonzero(empty)
        agent = int(open_cells[rng.integers(len(open_cells))])
        near = _grow(_reach(_bits(empty), agent))
        if all(near & w for w in walls) and _enough(near, cells.tolist(), spec.groups):
            y, x = divmod(agent, SIZE)
            return flat.reshape(SIZE, SIZE), y, x
    raise RuntimeError(f"could not place a reachable world for task {spec.name!r}")


def _enough(near: int, cells: list[int], groups: tuple[tuple[int, int, int], ...]) -> bool:
    """Whether, for each (start, end, need) run of objects, ``need`` of them touch ``near``."""
    for start, end, need in groups:
        if sum((near >> c) & 1 for c in cells[start:end]) < need:
            return False
    return True


@functools.cache
def _template(
    boundary: int, spec: TaskSpec, corners: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """The grid with its ring and pockets, the cells left for objects (moats excluded), and
    each pocket's wall as a bitmask."""
    flat = np.zeros(SIZE * SIZE, dtype=np.uint8)
    flat[_RING] = boundary + 1
    taken = np.zeros(SIZE * SIZE, dtype=bool)
    walls = []
    for (item, obstacle), ci in zip(spec.pockets, corners, strict=True):
        (r, c), wall = CORNERS[ci]
        flat[r * SIZE + c] = item + 1
        bits = 0
        for wr, wc in wall:
            flat[wr * SIZE + wc] = obstacle + 1
            bits |= 1 << (wr * SIZE + wc)
        walls.append(bits)
        taken[list(MOATS[ci])] = True
    taken |= flat > 0
    return flat, _INTERIOR[~taken[_INTERIOR]], tuple(walls)


_ZERO = np.zeros(1, dtype=np.int64)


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
        "_table",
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
        # observation rows (see obs.ObsTable), updated where a cell empties or the inventory changes
        self._table = ObsTable(1, book.n_kinds)
        self._table.load(_ZERO, grid[None])
        self.obs = self.observe()

    # -- copying ------------------------------------------------------------------------------
    def copy(self) -> World:
        w = object.__new__(World)
        w.book, w.spec = self.book, self.spec
        w.grid, w.inv = self.grid.copy(), self.inv.copy()
        w.y, w.x, w.facing, w.t = self.y, self.x, self.facing, self.t
        w.used_on, w.picked = self.used_on, self.picked
        w.obs = self.obs.copy()
        w._table = self._table.copy()
        return w

    # -- rules --------------------------------------------------------------------------------
    def faced(self) -> tuple[int, int]:
        return self.y + DY[self.facing], self.x + DX[self.facing]

    def clear(self, r: int, c: int) -> None:
        """Empty cell (r, c) and keep the observation caches in step."""
        self.grid[r, c] = 0
        self._table.clear(_ZERO, np.array([r]), np.array([c]))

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
        self._table.set_held(_ZERO, self.inv[None])
        return self._table.observe(_ZERO, np.array([self.y]), np.array([self.x]))[0]
