"""Observations of many CraftWorld worlds at once, copied from one table of prepared rows.

The observation of a world is 51 rows of ``n_kinds`` bytes: 25 local cells (row-major, the
agent in the middle), 25 pooled blocks of the 25 x 25 window (row-major, 5 x 5 cells each) and
the inventory. Every such row already exists in :attr:`ObsTable.table`:

* the one-hot of each cell code (shared by all worlds: rows ``0..n_kinds``),
* the pooled block rows of each world, for every block position that overlaps the grid
  (plus one all-zero row for blocks that lie outside it),
* each world's inventory row.

So a step's observations are one ``np.take`` of 51 rows per world, and the table changes only
where a cell empties (the 25 blocks around it) or an inventory changes (one row).
"""

from __future__ import annotations

import functools

import numpy as np

SIZE = 12
LOCAL = 5
BLOCK = 5
WIDE = BLOCK * BLOCK
N_SLOTS = LOCAL * LOCAL + BLOCK * BLOCK + 1
"""Rows of n_kinds values in one observation: local cells, pooled blocks, the inventory."""
MAX_KINDS = 64
"""Block rows are computed through 64-bit masks over kinds."""

_H = LOCAL // 2  # the local window's pad
_LSIZE = SIZE + 2 * _H
_W = WIDE // 2  # the wide window's pad: every 25 x 25 window around the agent fits
_WSIZE = SIZE + 2 * _W
_FIRST = _W - BLOCK + 1
"""Smallest block start (in wide-padded coordinates) whose block overlaps the grid."""
_NPOS = _W + SIZE - _FIRST
"""Block starts that overlap the grid per axis (16); one more index is the empty block."""
_PSIDE = _NPOS + 1

_LOCAL_OFF = np.array(
    [dy * _LSIZE + dx for dy in range(-_H, _H + 1) for dx in range(-_H, _H + 1)], dtype=np.int64
)


def _remap() -> np.ndarray:
    """Block start s (wide coords of the block's first row, 0..WSIZE) -> pooled table index."""
    out = np.full(_WSIZE + 1, _NPOS, dtype=np.int64)
    out[_FIRST : _FIRST + _NPOS] = np.arange(_NPOS)
    return out


_REMAP = _remap()
# the blocks containing a cell: starts s = R - di for di in 0..BLOCK-1 (each axis)
_DI, _DJ = (a.ravel() for a in np.mgrid[0:BLOCK, 0:BLOCK])
_CELL_REL = (_DI[None, :] - _DI[:, None]) * _WSIZE + (_DJ[None, :] - _DJ[:, None])
"""[b, j]: wide-flat offset of cell j of block b (b = (di, dj) back from the cell)."""


@functools.cache
def kind_bits(n_kinds: int) -> np.ndarray:
    """(n_kinds + 1,) uint64 by cell code: 0 for empty, ``1 << kind`` otherwise."""
    out = np.zeros(n_kinds + 1, dtype=np.uint64)
    out[1:] = np.uint64(1) << np.arange(n_kinds, dtype=np.uint64)
    return out


def _unpack(masks: np.ndarray, n_kinds: int) -> np.ndarray:
    """(...,) uint64 masks -> (..., n_kinds) uint8 bits (little-endian: bit k is byte k//8)."""
    as_bytes = np.ascontiguousarray(masks).view(np.uint8).reshape(*masks.shape, 8)
    return np.unpackbits(as_bytes, axis=-1, count=n_kinds, bitorder="little")


_BI, _BJ = (a.ravel() for a in np.mgrid[0:BLOCK, 0:BLOCK])
_BLOCK_ROWS = (
    _REMAP[np.arange(SIZE)[:, None, None] + BLOCK * _BI[None, None, :]] * _PSIDE
    + _REMAP[np.arange(SIZE)[None, :, None] + BLOCK * _BJ[None, None, :]]
).reshape(SIZE * SIZE, BLOCK * BLOCK)
"""[y * SIZE + x]: a world's pooled rows of the 25 blocks around an agent at (y, x)."""


def _one_cell() -> list[tuple[np.ndarray, np.ndarray]]:
    """Per grid cell of world 0: the wide-flat cells of the 25 blocks around it, and their
    pooled-table rows (what :meth:`ObsTable.clear` computes, prepared for the single env)."""
    out = []
    for cell in range(SIZE * SIZE):
        R, C = divmod(cell, SIZE)
        R, C = R + _W, C + _W
        cells = R * _WSIZE + C + _CELL_REL
        rows = (R - _DI - _FIRST) * _PSIDE + (C - _DJ - _FIRST)
        out.append((cells, rows))
    return out


_ONE_CELL = _one_cell()
_ROWS_ONE: dict[tuple[int, int], np.ndarray] = {}
"""World 0's observation rows per agent cell, by (kinds, worlds) of the table (never written)."""


class ObsTable:
    """Observation rows (and the padded grids they come from) for ``n`` worlds.

    ``table`` holds, in this order: the one-hot row of every cell code; for every world, the
    pooled row of every block start (s, t) overlapping the grid, shifted by _FIRST, with index
    _NPOS for the empty block; every world's inventory row.
    """

    def __init__(self, n: int, n_kinds: int) -> None:
        k = self.k = n_kinds
        self.n = n
        self.pool_base = k + 1
        self.held_base = self.pool_base + n * _PSIDE * _PSIDE
        self.table = np.zeros((self.held_base + n, k), dtype=np.uint8)
        self.table[1 : k + 1] = np.eye(k, dtype=np.uint8)
        self.local = np.zeros((n, _LSIZE, _LSIZE), dtype=np.uint8)
        self.wide = np.zeros((n, _WSIZE, _WSIZE), dtype=np.uint8)
        self._views()

    def _views(self) -> None:
        shape = (self.n, _PSIDE, _PSIDE, self.k)
        self.pool = self.table[self.pool_base : self.held_base].reshape(shape)
        self.held = self.table[self.held_base :]

    def __getstate__(self) -> dict:
        # pool and held are views into table: a copy (deepcopy, a process pool) carries the
        # table once and rebuilds the views
        state = dict(self.__dict__)
        del state["pool"], state["held"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._views()

    def copy(self) -> ObsTable:
        out = object.__new__(ObsTable)
        out.n, out.k, out.pool_base, out.held_base = self.n, self.k, self.pool_base, self.held_base
        out.table, out.local, out.wide = self.table.copy(), self.local.copy(), self.wide.copy()
        out._views()
        return out

    def load(self, e: np.ndarray, grids: np.ndarray) -> None:
        """Worlds ``e`` now hold ``grids`` (m, SIZE, SIZE) of codes and an empty inventory."""
        self.local[e, _H : _H + SIZE, _H : _H + SIZE] = grids
        self.wide[e] = 0
        self.wide[e, _W : _W + SIZE, _W : _W + SIZE] = grids
        cells = np.take(kind_bits(self.k), self.wide[e])  # (m, WSIZE, WSIZE)
        span = slice(_FIRST, _FIRST + _NPOS + BLOCK - 1)
        cells = cells[:, span, span]
        rows = cells[:, 0:_NPOS].copy()
        for j in range(1, BLOCK):
            rows |= cells[:, j : j + _NPOS]
        blocks = rows[:, :, 0:_NPOS].copy()
        for j in range(1, BLOCK):
            blocks |= rows[:, :, j : j + _NPOS]
        self.pool[e, :_NPOS, :_NPOS] = _unpack(blocks, self.k)
        self.held[e] = 0

    def clear(self, e: np.ndarray, r: np.ndarray, c: np.ndarray) -> None:
        """Cells (r, c) of worlds ``e`` are now empty: update the 25 blocks around each."""
        self.local[e, r + _H, c + _H] = 0
        R, C = r + _W, c + _W
        self.wide[e, R, C] = 0
        at = e * (_WSIZE * _WSIZE) + R * _WSIZE + C
        codes = self.wide.reshape(-1)[at[:, None, None] + _CELL_REL]  # (m, 25 blocks, 25 cells)
        masks = np.bitwise_or.reduce(np.take(kind_bits(self.k), codes), axis=-1)
        rows = (
            e[:, None] * (_PSIDE * _PSIDE)
            + (R[:, None] - _DI - _FIRST) * _PSIDE
            + (C[:, None] - _DJ - _FIRST)
        )
        self.pool.reshape(-1, self.k)[rows] = _unpack(masks, self.k)

    def clear_one(self, r: int, c: int) -> None:
        """:meth:`clear` for world 0 of a one-world table (the single env), with the cell's
        block and table indices looked up instead of computed."""
        self.local[0, r + _H, c + _H] = 0
        self.wide[0, r + _W, c + _W] = 0
        cells, rows = _ONE_CELL[r * SIZE + c]
        codes = np.take(self.wide.reshape(-1), cells)
        masks = np.bitwise_or.reduce(np.take(kind_bits(self.k), codes), axis=-1)
        self.pool.reshape(-1, self.k)[rows] = _unpack(masks, self.k)

    def set_held(self, e: np.ndarray, inv: np.ndarray) -> None:
        """Inventory rows of worlds ``e`` from their counts (m, n_kinds)."""
        self.held[e] = inv > 0

    def rows(self, e: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(m, N_SLOTS) table rows of the observations of worlds ``e`` with agents at (y, x)."""
        out = np.empty((len(e), N_SLOTS), dtype=np.int64)
        n_local = LOCAL * LOCAL
        at = e * (_LSIZE * _LSIZE) + (y + _H) * _LSIZE + (x + _H)
        out[:, :n_local] = self.local.reshape(-1).take(at[:, None] + _LOCAL_OFF)
        base = self.pool_base + e * (_PSIDE * _PSIDE)
        np.add(_BLOCK_ROWS[y * SIZE + x], base[:, None], out=out[:, n_local:-1])
        out[:, -1] = self.held_base + e
        return out

    def observe_one(self, y: int, x: int) -> np.ndarray:
        """The observation of world 0 with its agent at (y, x) (the single env's fast path:
        index rows per agent cell are prepared once, the local window is a slice)."""
        table = _ROWS_ONE.get((self.k, self.n))
        if table is None:  # row indices, the same for every table of this size: made once
            cells = np.arange(SIZE * SIZE)
            table = _ROWS_ONE[self.k, self.n] = self.rows(
                np.zeros(SIZE * SIZE, dtype=np.int64), cells // SIZE, cells % SIZE
            )
        rows = table[y * SIZE + x].copy()
        rows[: LOCAL * LOCAL] = self.local[0, y : y + LOCAL, x : x + LOCAL].ravel()
        return np.take(self.table, rows, axis=0).reshape(N_SLOTS * self.k)

    def observe(self, e: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(m, N_SLOTS * n_kinds) uint8 observations of worlds ``e`` with agents at (y, x)."""
        rows = self.rows(e, y, x)
        return self.table.take(rows, axis=0).reshape(len(e), N_SLOTS * self.k)
