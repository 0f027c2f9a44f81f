"""Choosing the retrieved set from affinities: top-p (nucleus), top-k and a fixed threshold.

Affinities are sigmoid(query . key): the probability that an option appears in a successful
trajectory of the task. Top-p normalises them over the whole index (``a_i / sum(a)``), ranks them
and keeps the smallest prefix whose normalised mass reaches ``p`` (Holtzman et al.'s nucleus,
applied to options as OI-HRL does). Everything here is numpy on float32 scores and works on one
million options in a few milliseconds: the prefix is found among a small candidate set (a cut in
logit space), never by sorting the whole index.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from optlib.core.errors import InvalidInputError


@dataclass(frozen=True)
class Selection:
    """How to pick the retrieved set: exactly one of ``top_p``, ``top_k``, ``threshold``."""

    mode: str
    """``"top_p"``, ``"top_k"`` or ``"threshold"``."""
    value: float

    def __str__(self) -> str:
        return f"{self.mode}={self.value:g}"


def selection(
    *, top_p: float | None = None, top_k: int | None = None, threshold: float | None = None
) -> Selection | None:
    """Validate the three mutually exclusive modes; ``None`` when none is given.

    Raises :class:`InvalidInputError` for two modes at once, p outside (0, 1], k < 1 or a
    threshold outside [0, 1].
    """
    given = [(m, v) for m, v in (("top_p", top_p), ("top_k", top_k), ("threshold", threshold))]
    given = [(m, v) for m, v in given if v is not None]
    if len(given) > 1:
        raise InvalidInputError(
            "give only one of top-p, top-k, threshold (got " + ", ".join(m for m, _ in given) + ")"
        )
    if not given:
        return None
    mode, value = given[0]
    if mode == "top_p":
        value = float(value)
        if not (0.0 < value <= 1.0) or not np.isfinite(value):
            raise InvalidInputError(f"top-p must be in (0, 1], got {value!r}")
    elif mode == "top_k":
        if int(value) != value or int(value) < 1:
            raise InvalidInputError(f"top-k must be a positive integer, got {value}")
        value = int(value)
    else:
        value = float(value)
        if not (0.0 <= value <= 1.0) or not np.isfinite(value):
            raise InvalidInputError(f"threshold must be in [0, 1], got {value:g}")
    return Selection(mode, value)


def sigmoid(logits: np.ndarray) -> np.ndarray:
    """Numerically safe float32 sigmoid (no overflow warnings for large negative logits)."""
    z = np.clip(np.atleast_1d(np.asarray(logits, dtype=np.float32)), -80.0, 80.0)
    out = np.negative(z)
    np.exp(out, out=out)
    out += 1.0
    np.reciprocal(out, out=out)
    return out


def _rank(idx: np.ndarray, logits: np.ndarray) -> np.ndarray:
    """``idx`` sorted by logit, highest first; ties by index so that results are deterministic."""
    order = np.lexsort((idx, -logits[idx]))
    return idx[order]


def _candidates(logits: np.ndarray, k: int) -> np.ndarray:
    """Indices of (at least) the ``k`` highest logits, ranked; cheap on huge arrays."""
    n = logits.shape[0]
    if k >= n:
        return _rank(np.arange(n), logits)
    part = np.argpartition(logits, n - k)[n - k :]
    return _rank(part, logits)


def select(
    logits: np.ndarray,
    sel: Selection,
    *,
    affinity: np.ndarray | None = None,
    total: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The retrieved indices (best first) and their affinities for one query's ``logits``.

    ``affinity`` (sigmoid of the logits) and ``total`` (its sum, the top-p normaliser) may be
    passed when the caller already has them (e.g. from a faster approximate scorer).
    """
    logits = np.asarray(logits, dtype=np.float32)
    n = logits.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32)
    if sel.mode == "top_k":
        idx = _candidates(logits, min(int(sel.value), n))
        return idx, sigmoid(logits[idx])
    if sel.mode == "threshold":
        # sigmoid(x) >= t  <=>  x >= logit(t); compare logits so that no full sigmoid is needed
        t = float(sel.value)
        if t <= 0.0:
            idx = np.arange(n)
        elif t >= 1.0:
            idx = np.flatnonzero(sigmoid(logits) >= 1.0)
        else:
            idx = np.flatnonzero(logits >= np.float32(np.log(t) - np.log1p(-t)))
        idx = _rank(idx, logits)
        return idx, sigmoid(logits[idx])
    # top-p
    if sel.value >= 1.0:  # the whole mass: every option, ranked
        idx = _rank(np.arange(n), logits)
        return idx, sigmoid(logits[idx])
    if affinity is None:
        affinity = sigmoid(logits)
    if total is None:
        total = float(affinity.sum(dtype=np.float64))
    target = float(sel.value) * total
    # Cut in logit space: every option at or above the cut is a candidate; once the candidates
    # hold the target mass, the prefix is among them (they are the top of the ranking).
    cut = float(logits.max())
    if math.isnan(cut):  # no cut would ever hold the mass: the loop below would not end
        raise InvalidInputError("retrieval scores are NaN (a non-finite query input or key)")
    while True:
        cut -= 8.0
        cand = np.flatnonzero(logits >= cut)
        if cand.shape[0] > _MAX_CANDIDATES:
            break
        if cand.shape[0] == n or float(affinity[cand].sum(dtype=np.float64)) >= target:
            return _prefix(_rank(cand, logits), affinity, target)
    k = _MAX_CANDIDATES  # a flat tail: grow a top-k set instead
    while True:
        idx = _candidates(logits, k)
        if k >= n or float(affinity[idx].sum(dtype=np.float64)) >= target:
            return _prefix(idx, affinity, target)
        k = min(n, k * 4)


TRAIN_TOP_P = 0.9
"""The top-p that a training run's retrieval (``optlib train --retrieve``, a stream's tasks)
cuts at unless told: a fixed mass, so that a run's options do not move with each refit's
calibrated p (``optlib retrieve`` alone uses the index's calibrated ``default_top_p``)."""

_MAX_CANDIDATES = 1 << 16


def _prefix(
    ranked: np.ndarray, affinity: np.ndarray, target: float
) -> tuple[np.ndarray, np.ndarray]:
    """The shortest head of ``ranked`` whose affinity mass reaches ``target``."""
    mass = np.cumsum(affinity[ranked], dtype=np.float64)
    m = min(int(np.searchsorted(mass, target, side="left")) + 1, ranked.shape[0])
    idx = ranked[:m]
    return idx, affinity[idx].astype(np.float32)
