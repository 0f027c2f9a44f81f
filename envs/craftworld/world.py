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


# The observation is built from 64-bit masks over kinds (bit k = kind k is there), unpacked
# to bytes at the end: a cell's one-hot is its mask, a pooled block's is the OR of its cells.
MAX_KINDS = 64
PAD = WIDE // 2
"""The grid is padded by PAD empty cells so that every 25 x 25 window around the agent fits."""
PSIZE = SIZE + 2 * PAD
BSIZE = PSIZE - BLOCK + 1
N_SLOTS = LOCAL * LOCAL + BLOCK * BLOCK + 1
"""Rows of n_kinds values in the observation: local cells, pooled blocks, the inventory."""
LOCAL_OFFSETS = np.array(
    [
        dy * PSIZE + dx
        for dy in range(-(LOCAL // 2), LOCAL // 2 + 1)
        for dx in range(-(LOCAL // 2), LOCAL // 2 + 1)
    ]
)
"""Flat offsets (in the padded mask grid) of the local window's cells, row-major."""
BLOCK_OFFSETS = np.array(
    [bi * BLOCK * BSIZE + bj * BLOCK for bi in range(BLOCK) for bj in range(BLOCK)]
)
"""Flat offsets (in the block-OR grid) of the 5 x 5 pooled blocks, row-major."""


@functools.cache
def kind_bits(n_kinds: int) -> np.ndarray:
    """(n_kinds + 1,) uint64 by cell code: 0 for empty, ``1 << kind`` otherwise."""
    out = np.zeros(n_kinds + 1, dtype=np.uint64)
    out[1:] = np.uint64(1) << np.arange(n_kinds, dtype=np.uint64)
    return out


def mask_caches(grid: np.ndarray, n_kinds: int) -> tuple[np.ndarray, np.ndarray]:
    """Kind masks of the padded grid and their OR over every BLOCK x BLOCK square.

    ``grid`` is (..., SIZE, SIZE) of codes. Returns ``cells`` (..., PSIZE, PSIZE): the mask of
    grid cell (r, c) at (r + PAD, c + PAD); and ``blocks`` (..., BSIZE, BSIZE): the OR of
    ``cells[s:s+BLOCK, t:t+BLOCK]`` at (s, t). The pooled block (bi, bj) of an agent at (y, x)
    is then ``blocks[y + BLOCK*bi, x + BLOCK*bj]``.
    """
    lead = grid.shape[:-2]
    cells = np.zeros((*lead, PSIZE, PSIZE), dtype=np.uint64)
    cells[..., PAD : PAD + SIZE, PAD : PAD + SIZE] = kind_bits(n_kinds)[grid]
    rows = cells[..., 0:BSIZE, :].copy()
    for j in range(1, BLOCK):
        rows |= cells[..., j : j + BSIZE, :]
    blocks = rows[..., :, 0:BSIZE].copy()
    for j in range(1, BLOCK):
        blocks |= rows[..., :, j : j + BSIZE]
    return cells, blocks


_DI, _DJ = (a.ravel() for a in np.mgrid[0:BLOCK, 0:BLOCK])
_BLOCK_REL = -(_DI * BSIZE + _DJ)
"""Flat offsets of the BLOCK*BLOCK blocks that contain a cell, from that cell's own block."""
_CELL_REL = (_DI[None, :] - _DI[:, None]) * PSIZE + (_DJ[None, :] - _DJ[:, None])
"""[b, j]: flat offset (in ``cells``) of cell j of block b (as in _BLOCK_REL) from the cell."""


def clear_masks(
    cells: np.ndarray, blocks: np.ndarray, e: np.ndarray, r: np.ndarray, c: np.ndarray
) -> None:
    """Empty grid cells (r, c) of worlds e in the (N, PSIZE, PSIZE) / (N, BSIZE, BSIZE) caches.

    Only the BLOCK*BLOCK block ORs that contain each cell are recomputed.
    """
    flat_cells, flat_blocks = cells.reshape(-1), blocks.reshape(-1)
    at = e * (PSIZE * PSIZE) + (r + PAD) * PSIZE + (c + PAD)
    flat_cells[at] = 0
    block_at = e * (BSIZE * BSIZE) + (r + PAD) * BSIZE + (c + PAD)
    flat_blocks[block_at[:, None] + _BLOCK_REL] = np.bitwise_or.reduce(
        flat_cells[at[:, None, None] + _CELL_REL], axis=-1
    )


def unpack_obs(masks: np.ndarray, n_kinds: int) -> np.ndarray:
    """(..., N_SLOTS) uint64 masks -> (..., N_SLOTS * n_kinds) uint8 bits (kind-minor)."""
    lead = masks.shape[:-1]
    as_bytes = masks.view(np.uint8).reshape(*lead, N_SLOTS, 8)  # little-endian: bit k = byte k//8
    bits = np.unpackbits(as_bytes, axis=-1, count=n_kinds, bitorder="little")
    return bits.reshape(*lead, N_SLOTS * n_kinds)


def inventory_mask(inv: np.ndarray) -> np.ndarray:
    """(..., n_kinds) counts -> (...,) uint64 mask of the kinds held."""
    packed = np.packbits(inv > 0, axis=-1, bitorder="little")
    out = np.zeros((*inv.shape[:-1], 8), dtype=np.uint8)
    out[..., : packed.shape[-1]] = packed
    return out.view(np.uint64)[..., 0]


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
    reach_counts: np.ndarray
    """(n_kinds + 1,) by code: how many cells of each the agent must be able to reach."""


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
    reach = np.zeros(book.n_kinds + 1, dtype=np.int64)
    reach[[w + 1 for w in book.workshops]] = 1
    for p in needed:
        if p not in book.guarded:
            reach[p + 1] = max(1, counts.get(p, 0))
    for _, o in pockets:
        reach[o + 1] += 1
    return TaskSpec(name, goal, needed, penalty, tuple(objects), pockets, reach)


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
    the agent a random free cell. A draw is kept only if every object
    the goal needs (every workshop, the primitives of its hungriest shortest plan, an obstacle
    cell of each pocket) can be reached from the agent; else it redraws.
    """
    codes = np.asarray(spec.objects, dtype=np.uint8) + 1
    need = spec.reach_counts
    for _ in range(1000):
        corners = rng.permutation(len(CORNERS))[: len(spec.pockets)]
        base, free = _template(book.boundary, spec, tuple(corners.tolist()))
        flat = base.copy()
        flat[free[rng.permutation(len(free))[: len(codes)]]] = codes
        # the agent may stand anywhere free, moats included
        open_cells = _INTERIOR[flat[_INTERIOR] == 0]
        agent = int(open_cells[rng.integers(len(open_cells))])
        near = _grow(_reach(_bits(flat == 0), agent))
        mask = np.frombuffer(near.to_bytes(SIZE * SIZE // 8 + 2, "little"), dtype=np.uint8)
        mask = np.unpackbits(mask, bitorder="little")[: SIZE * SIZE].view(bool)
        if (np.bincount(flat[mask], minlength=len(need)) >= need).all():
            y, x = divmod(agent, SIZE)
            return flat.reshape(SIZE, SIZE), y, x
    raise RuntimeError(f"could not place a reachable world for task {spec.name!r}")


@functools.cache
def _template(
    boundary: int, spec: TaskSpec, corners: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """The grid with its ring and pockets, and the cells left for objects (moats excluded)."""
    flat = np.zeros(SIZE * SIZE, dtype=np.uint8)
    flat[_RING] = boundary + 1
    taken = np.zeros(SIZE * SIZE, dtype=bool)
    for (item, obstacle), ci in zip(spec.pockets, corners, strict=True):
        (r, c), wall = CORNERS[ci]
        flat[r * SIZE + c] = item + 1
        for wr, wc in wall:
            flat[wr * SIZE + wc] = obstacle + 1
        taken[list(MOATS[ci])] = True
    taken |= flat > 0
    return flat, _INTERIOR[~taken[_INTERIOR]]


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
        "_cells",
        "_blocks",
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
        # observation caches (see mask_caches), updated whenever a cell empties
        self._cells, self._blocks = mask_caches(grid, book.n_kinds)
        self.obs = self.observe()

    # -- copying ------------------------------------------------------------------------------
    def copy(self) -> World:
        w = object.__new__(World)
        w.book, w.spec = self.book, self.spec
        w.grid, w.inv = self.grid.copy(), self.inv.copy()
        w.y, w.x, w.facing, w.t = self.y, self.x, self.facing, self.t
        w.used_on, w.picked = self.used_on, self.picked
        w.obs = self.obs.copy()
        w._cells, w._blocks = self._cells.copy(), self._blocks.copy()
        return w

    # -- rules --------------------------------------------------------------------------------
    def faced(self) -> tuple[int, int]:
        return self.y + DY[self.facing], self.x + DX[self.facing]

    def clear(self, r: int, c: int) -> None:
        """Empty cell (r, c) and keep the observation caches in step."""
        self.grid[r, c] = 0
        clear_masks(self._cells[None], self._blocks[None], _ZERO, np.array([r]), np.array([c]))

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
        masks = np.empty(N_SLOTS, dtype=np.uint64)
        n_local = LOCAL * LOCAL
        masks[:n_local] = self._cells.ravel()[(self.y + PAD) * PSIZE + self.x + PAD + LOCAL_OFFSETS]
        masks[n_local:-1] = self._blocks.ravel()[self.y * BSIZE + self.x + BLOCK_OFFSETS]
        masks[-1] = inventory_mask(self.inv)
        return unpack_obs(masks, self.book.n_kinds)
