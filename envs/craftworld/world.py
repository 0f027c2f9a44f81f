"""One CraftWorld episode's state and rules: the world generator, the transition, the observation.

Grid cells hold ``kind + 1`` (0 is an empty cell); the agent is not a kind and stands on an empty
cell. The env (``env.py``) and the batched env (``vector.py``) share the task specs, the generator
and the observation tables here, so that they give the same transitions. Retrieval's varied
worlds are drawn on top of the default one (``variants.py``).
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np

from optlib.core.errors import InvalidInputError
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
    room = (SIZE - 2) ** 2 - len(pockets) * (1 + 2 + 3) - 1  # pockets, walls, moats, agent
    if len(objects) > room:
        raise InvalidInputError(
            f"task {name!r} places {len(objects)} objects; the interior holds at most {room}"
        )
    return TaskSpec(name, goal, needed, penalty, tuple(objects), pockets, tuple(groups))


def _reach(free: int, start: int) -> int:
    """Flood fill on a SIZE*SIZE bitmask (bit r*SIZE+c); the boundary ring stops wrap-around."""
    return flood(free, 1 << start)


def flood(free: int, reach: int) -> int:
    """The free cells connected to the cells of ``reach`` (and those cells): a flood fill on
    bitmasks, of one world or of many laid end to end (each world's boundary ring keeps the
    fills apart)."""
    while True:
        grown = (reach | (reach << 1) | (reach >> 1) | (reach << SIZE) | (reach >> SIZE)) & free
        grown |= reach
        if grown == reach:
            return reach
        reach = grown


def bitmask(mask: np.ndarray) -> int:
    """A flat bool array as a Python int (bit i = mask[i]): the cell sets that the options'
    distance fields, the flood fills and the shortest-path search shift and combine."""
    return int.from_bytes(np.packbits(mask, bitorder="little").tobytes(), "little")


CELL_STEP = tuple(DY[a] * SIZE + DX[a] for a in range(4))
"""The flat-cell offset of each move (DOWN, UP, LEFT, RIGHT)."""


def shift_cells(bits: int, step: int) -> int:
    """Move every set cell by ``step`` flat cells (the boundary ring absorbs row wrap-around)."""
    return bits << step if step > 0 else bits >> -step


def _grow(bits: int) -> int:
    return bits | (bits << 1) | (bits >> 1) | (bits << SIZE) | (bits >> SIZE)


def reachable(grid: np.ndarray, y: int, x: int) -> int:
    """Bitmask of the free cells the agent at (y, x) can walk to."""
    return _reach(bitmask(grid.ravel() == 0), y * SIZE + x)


_INTERIOR = np.array([r * SIZE + c for r in range(1, SIZE - 1) for c in range(1, SIZE - 1)])
_RING = np.array([i for i in range(SIZE * SIZE) if i not in set(_INTERIOR.tolist())])


def generate(
    book: Cookbook, spec: TaskSpec, rng: np.random.Generator
) -> tuple[np.ndarray, int, int]:
    """A random world for ``spec``: (grid of kind+1 codes, agent row, agent col).

    The world :func:`generate_batch` draws from ``rng`` (the single and the batched env draw
    alike; tested), by the same steps on one world's 1-D arrays: a single env resets one world
    at a time, where the batch's 2-D bookkeeping costs more than the draw.
    """
    t = _templates(book.boundary, spec)
    n_pockets, n_free, n_obj = len(spec.pockets), t.free.shape[1], len(spec.objects)
    n_corners = len(CORNERS)
    n_draw = n_corners + n_free + 1
    for _ in range(1000):
        u = rng.random(n_draw)
        corners = np.argsort(u[:n_corners])[:n_pockets]
        pid = int((corners * t.radix).sum())
        cells = t.free[pid][np.argsort(u[n_corners : n_corners + n_free])[:n_obj]]
        flat = t.base[pid].copy()
        flat[cells] = t.codes
        empty = flat == 0
        agent = int(np.flatnonzero(empty)[int(u[-1] * t.n_open)])
        free = bitmask(empty)
        near = _grow(_reach(free, agent))
        if n_pockets and not all(
            any((near >> int(c)) & 1 for c in pocket)
            for pocket in t.walls[pid].reshape(n_pockets, -1)
        ):
            continue
        if len(t.starts):
            seen = [(near >> int(c)) & 1 for c in cells[t.order]]
            got = np.add.reduceat(np.asarray(seen, dtype=np.int64), t.starts)
            if not (got >= t.needs).all():
                continue
        return flat.reshape(SIZE, SIZE), agent // SIZE, agent % SIZE
    raise RuntimeError(f"could not place a reachable world for task {spec.name!r}")


def generate_batch(
    book: Cookbook, spec: TaskSpec, rngs: list[np.random.Generator]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One random world per generator: grids (m, SIZE, SIZE) of codes, agent rows, agent cols.

    Guarded primitives sit in distinct random corners behind their obstacle (the cells next to
    the obstacle are left free); the other objects take random distinct free interior cells and
    the agent a random free cell. A draw is kept only if what the goal needs (every workshop,
    the primitives of its hungriest shortest plan, an obstacle cell of each pocket) can be
    reached from the agent; else that world redraws. Each try of a world takes one
    ``rng.random`` call of its own generator, so a world depends only on its generator.
    """
    t = _templates(book.boundary, spec)
    n_pockets, n_free, n_obj = len(spec.pockets), t.free.shape[1], len(spec.objects)
    n_draw = len(CORNERS) + n_free + 1
    m = len(rngs)
    grids = np.empty((m, SIZE * SIZE), dtype=np.uint8)
    agents = np.empty(m, dtype=np.int64)
    todo = np.arange(m)
    for _ in range(1000):
        u = np.stack([rngs[i].random(n_draw) for i in todo.tolist()])
        corners = np.argsort(u[:, : len(CORNERS)], axis=1)[:, :n_pockets]
        pid = (corners * t.radix).sum(axis=1)
        perm = np.argsort(u[:, len(CORNERS) : len(CORNERS) + n_free], axis=1)[:, :n_obj]
        cells = np.take_along_axis(t.free[pid], perm, axis=1)
        flat = t.base[pid]  # fancy indexing: a copy
        rows = np.arange(len(todo))[:, None]
        flat[rows, cells] = t.codes
        empty = flat == 0  # exactly the free interior cells: the ring and pockets are filled
        rank = (u[:, -1] * t.n_open).astype(np.int64)
        agent = np.argmax(np.cumsum(empty, axis=1) > rank[:, None], axis=1)
        # reachability: a flood fill per world on Python ints, then checks in numpy
        packed = np.packbits(empty, axis=1, bitorder="little")
        near = np.empty((len(todo), _NBYTES), dtype=np.uint8)
        for j, a in enumerate(agent.tolist()):
            bits = _grow(_reach(int.from_bytes(packed[j].tobytes(), "little"), a))
            near[j] = np.frombuffer(bits.to_bytes(_NBYTES + 2, "little")[:_NBYTES], np.uint8)
        seen = np.unpackbits(near, axis=1, count=SIZE * SIZE, bitorder="little").view(bool)
        ok = np.ones(len(todo), dtype=bool)
        if n_pockets:
            walls = seen[rows, t.walls[pid]].reshape(len(todo), n_pockets, -1)
            ok &= walls.any(axis=2).all(axis=1)
        if len(t.starts):
            got = np.add.reduceat(seen[rows, cells[:, t.order]], t.starts, axis=1)
            ok &= (got >= t.needs).all(axis=1)
        done = todo[ok]
        grids[done], agents[done] = flat[ok], agent[ok]
        todo = todo[~ok]
        if not len(todo):
            return grids.reshape(m, SIZE, SIZE), agents // SIZE, agents % SIZE
    raise RuntimeError(f"could not place a reachable world for task {spec.name!r}")


_NBYTES = (SIZE * SIZE + 7) // 8


@dataclass(frozen=True)
class _Templates:
    """Per ordered choice of pocket corners (index ``sum(corner_j * radix_j)``): the grid with
    its ring and pockets, the cells left for objects, each pocket's wall cells."""

    base: np.ndarray
    free: np.ndarray
    walls: np.ndarray
    radix: np.ndarray
    codes: np.ndarray
    n_open: int
    order: np.ndarray
    starts: np.ndarray
    needs: np.ndarray


@functools.cache
def _templates(boundary: int, spec: TaskSpec) -> _Templates:
    n_pockets = len(spec.pockets)
    radix = len(CORNERS) ** np.arange(n_pockets)
    size = len(CORNERS) ** n_pockets
    base = np.zeros((size, SIZE * SIZE), dtype=np.uint8)
    n_free = (SIZE - 2) ** 2 - sum(1 + len(CORNERS[0][1]) + len(MOATS[0]) for _ in spec.pockets)
    free = np.zeros((size, n_free), dtype=np.int64)
    walls = np.zeros((size, n_pockets * len(CORNERS[0][1])), dtype=np.int64)
    for combo in itertools.permutations(range(len(CORNERS)), n_pockets):
        i = int((np.array(combo, dtype=np.int64) * radix).sum())
        flat = base[i]
        flat[_RING] = boundary + 1
        taken = np.zeros(SIZE * SIZE, dtype=bool)
        wall_cells = []
        for (item, obstacle), ci in zip(spec.pockets, combo, strict=True):
            (r, c), wall = CORNERS[ci]
            flat[r * SIZE + c] = item + 1
            for wr, wc in wall:
                flat[wr * SIZE + wc] = obstacle + 1
                wall_cells.append(wr * SIZE + wc)
            taken[list(MOATS[ci])] = True
        taken |= flat > 0
        free[i] = _INTERIOR[~taken[_INTERIOR]]
        walls[i] = wall_cells
    n_open = (SIZE - 2) ** 2 - n_pockets * (1 + len(CORNERS[0][1])) - len(spec.objects)
    # the objects whose reachability is required, grouped by kind (for np.add.reduceat)
    order, starts, needs = [], [], []
    for start, end, need in spec.groups:
        starts.append(len(order))
        order.extend(range(start, end))
        needs.append(need)
    return _Templates(
        base=base,
        free=free,
        walls=walls,
        radix=radix,
        codes=np.asarray(spec.objects, dtype=np.uint8) + 1,
        n_open=n_open,
        order=np.asarray(order, dtype=np.int64),
        starts=np.asarray(starts, dtype=np.int64),
        needs=np.asarray(needs, dtype=np.int64),
    )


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
        "_key",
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
        self._key: bytes | None = None
        self._table = ObsTable(1, book.n_kinds)
        self._table.load(_ZERO, grid[None])
        self.obs = self.observe()

    # -- copying ------------------------------------------------------------------------------
    def copy(self, observe: bool = True) -> World:
        """A copy; ``observe=False`` leaves out the observation and its caches (``obs`` and
        ``observe`` are then unusable): searches that only play the rules skip their upkeep."""
        w = object.__new__(World)
        w.book, w.spec = self.book, self.spec
        w.grid, w.inv = self.grid.copy(), self.inv.copy()
        w.y, w.x, w.facing, w.t = self.y, self.x, self.facing, self.t
        w.used_on, w.picked = self.used_on, self.picked
        observed = observe and self._table is not None
        w.obs = self.obs.copy() if observed else None
        w._table = self._table.copy() if observed else None
        w._key = self._key
        return w

    # -- rules --------------------------------------------------------------------------------
    def grid_key(self) -> bytes:
        """The grid's bytes (options cache their paths by it), kept until a cell changes."""
        if self._key is None:
            self._key = self.grid.tobytes()
        return self._key

    def faced(self) -> tuple[int, int]:
        return self.y + DY[self.facing], self.x + DX[self.facing]

    def clear(self, r: int, c: int) -> None:
        """Empty cell (r, c) and keep the observation caches in step."""
        self.grid[r, c] = 0
        self._key = None
        if self._table is not None:
            self._table.clear_one(r, c)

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
                    self.inventory_changed()
            return 0.0
        if k in book.at_workshop:
            recipe = book.craft(k, self.inv)
            if recipe is not None:
                for i, n in recipe.use:
                    self.inv[i] -= n
                self.inv[recipe.item] += 1
                self.inventory_changed()
            return 0.0
        if k == book.boundary:
            return 0.0
        # a primitive: pick it up
        self.clear(r, c)
        self.inv[k] += 1
        self.inventory_changed()
        self.picked = k
        return float(self.spec.penalty[k])

    def inventory_changed(self) -> None:
        """The inventory changed: refresh its observation row."""
        if self._table is not None:
            self._table.held[0] = self.inv > 0

    @property
    def goal_reached(self) -> bool:
        return bool(self.inv[self.spec.goal] > 0)

    # -- observation --------------------------------------------------------------------------
    def observe(self) -> np.ndarray:
        """The 2091-vector (uint8): local one-hots, pooled one-hots, inventory bits."""
        return self._table.observe_one(self.y, self.x)
