"""A wide first layer's two products on a sparse batch, as sums of weight rows in index order.

Why: CraftWorld's observations are 0/1 rows with about 42 ones among the 320-360 columns that
a rollout's rows touch, so a dense ``x @ W`` spends seven of every eight multiply-adds on
zeros. The symmetric base network's first layer (8 views x 64 = 512 outputs) made about three
quarters of the default hierarchical agent's arithmetic (``optlib bench train``'s
``optlib_hierarchical_arithmetic_floor``). Written as the nonzeros of ``x``, ``x @ W`` is for
each row the sum of the weight rows its nonzeros name, and ``x.T @ D`` for each column the sum
of the rows of ``D`` where that column is nonzero: torch's ``embedding_bag`` in ``sum`` mode
computes both, adding one row at a time in index order.

So these sums are the same bits on every CPU (no blocking that depends on the BLAS kernel;
``tests/adaptation/test_sparse.py`` checks them against a one-add-at-a-time loop). They are
not the dense product's bits, which add in BLAS's order. Finding the nonzeros costs about as
much as a dense product 64 wide, so a product narrower than :data:`MIN_WIDTH` (the high level,
a plain base network, the flat agent: their bits unchanged) or a batch denser than
:data:`DENSE_FRACTION` (an env with dense features) stays a dense product.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F

MIN_WIDTH = 256
"""Products at least this wide are summed sparsely. ``python experiments/first_layer_sums.py
3000`` on the default agent's base batch (49 rows, 42 ones of 355 touched columns, a slow
spell of the host): forward and gradient 61 + 56 us against 269 + 233 dense at 512 wide, but
12 + 12 against 36 + 34 at 64, where finding the nonzeros (56 us) and their column order (55)
cost more than the sums save."""

MIN_ROWS = 32
"""Batches of at least this many rows are summed sparsely: an update's (50 rows), not an acting
step's (10 rows), so that acting keeps the dense product's bits. (The same script finds the
sparse forward cheaper there too on a slow spell, 19 + 20 us against 63: left so, because a
change would move every acting step's last bits and every figure with them.)"""

DENSE_FRACTION = 0.25
"""A batch with more nonzeros than this fraction is multiplied densely."""


def bag_offsets(keys: np.ndarray, n: int) -> np.ndarray:
    """``embedding_bag``'s ``offsets`` for bags ``0..n-1`` that hold the entries of each key
    in turn (``keys`` in any order; its entries sorted by key): where each key's bag starts
    (an empty bag sums to 0)."""
    offsets = np.zeros(n, dtype=np.int64)
    np.cumsum(np.bincount(keys, minlength=n)[:-1], out=offsets[1:])
    return offsets


def _bags(x: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """``embedding_bag``'s ``(input, offsets, per_sample_weights)`` for ``x @ w``: each row's
    nonzero columns in order, where each row's start, and their values (``None`` for a 0/1
    batch, every CraftWorld observation: each term is then a plain add)."""
    nonzero = torch.nonzero(torch.from_numpy(x)).numpy()  # torch's: a third of numpy's time
    index = np.ascontiguousarray(nonzero[:, 1])
    weights = None
    if np.count_nonzero(x == 1) != len(nonzero):
        weights = torch.from_numpy(x[nonzero[:, 0], index].astype(np.float32))
    offsets = bag_offsets(nonzero[:, 0], len(x))
    return torch.from_numpy(index), torch.from_numpy(offsets), weights


def _transposed(
    bags: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None], shape: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """The bags of ``x.T`` from those of ``x [B, c]``: each column's rows, ascending (a stable
    sort of the row-major nonzeros by column keeps their rows in order)."""
    index, offsets, weights = (None if t is None else t.numpy() for t in bags)
    B, c = shape
    rows = np.repeat(np.arange(B), np.diff(offsets, append=len(index)))
    by_col = np.argsort(index, kind="stable")
    w = None if weights is None else torch.from_numpy(weights.take(by_col))
    return torch.from_numpy(rows.take(by_col)), torch.from_numpy(bag_offsets(index, c)), w


def sparse_enough(x: np.ndarray, width: int) -> bool:
    """Whether ``x @ w`` for a ``w`` ``width`` wide costs less as sums over ``x``'s nonzeros."""
    if width < MIN_WIDTH or len(x) < MIN_ROWS:
        return False
    return np.count_nonzero(x) <= DENSE_FRACTION * x.size


def row_sums(x: np.ndarray, w: torch.Tensor) -> torch.Tensor:
    """``x @ w`` as ``embedding_bag`` sums, ``w`` a tensor that autograd may track (its
    gradient is torch's ``embedding_bag`` backward): ``networks.first_layer``'s product."""
    index, offsets, weights = _bags(x)
    return F.embedding_bag(index, w, offsets, mode="sum", per_sample_weights=weights)


class FirstLayerBatch:
    """``x [B, c]`` (a batch's touched columns) and its two first-layer products, sparse or
    dense by :func:`sparse_enough`; the nonzeros are found once, when first needed, for every
    network and pass that multiplies this batch."""

    def __init__(self, x: np.ndarray, mm: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> None:
        """``mm``: the dense product (``fused.mm``)."""
        self.x, self._mm = x, mm
        self._sparse: bool | None = None
        self._rows: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None] | None = None
        self._cols: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None] | None = None

    def _is_sparse(self, width: int) -> bool:
        if width < MIN_WIDTH:
            return False
        if self._sparse is None:  # rows and density: the batch's, found once
            self._sparse = sparse_enough(self.x, width)
        return self._sparse

    def _row_bags(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        if self._rows is None:
            self._rows = _bags(self.x)
        return self._rows

    @staticmethod
    def _sum(bags: tuple[torch.Tensor, ...], table: np.ndarray) -> np.ndarray:
        index, offsets, weights = bags
        t = torch.from_numpy(np.ascontiguousarray(table, dtype=np.float32))
        return F.embedding_bag(index, t, offsets, mode="sum", per_sample_weights=weights).numpy()

    def times(self, w: np.ndarray) -> np.ndarray:
        """``x @ w`` for ``w [c, n]``."""
        if not self._is_sparse(w.shape[1]):
            return self._mm(self.x, w)
        return self._sum(self._row_bags(), w)

    def t_times(self, d: np.ndarray) -> np.ndarray:
        """``x.T @ d`` for ``d [B, n]``."""
        if not self._is_sparse(d.shape[1]):
            return self._mm(self.x.T, d)
        if self._cols is None:
            self._cols = _transposed(self._row_bags(), self.x.shape)
        return self._sum(self._cols, d)
