"""Scoring one query against many keys: the hot loop of retrieval over a big library.

One float32 pass over 1M x 64 keys (256 MB) is bound by memory bandwidth (~15-23 ms on one core
of our machines), so big indices can use the ``int8`` backend: an int8 copy of the keys (one scale
per key) and an int8 copy of the query (one scale), whose dot products numkong accumulates in
int32 (sign-extended i16 multiply-adds on AVX2, VNNI or AMX where the CPU has them). Integer sums
are exact, so the approximate logits are the same bits on every x86 CPU (and equal a numpy int64
reference); the normaliser and the ranking come from them, and the retrieved prefix is re-scored
exactly in float32. ``float32`` is exact and the default.

Error of the ``int8`` logits (per key, any CPU; see :func:`int8_error_bound`): with keys
``k = s * c + e`` (``|e| <= s/2``) and query ``q = t * r + f`` (``|f| <= t/2``),
``|k.q - s*t*(c.r)| <= (s/2) * (||q||_1 + t * ||c||_1)``, plus the float32 rounding of the two
scale multiplications (relative 2^-22 at most).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError, OptlibError
from optlib.retrieval.topp import Selection, select, sigmoid

BACKENDS = ("float32", "int8")

INT8_MAX_DIM = (2**31 - 1) // (127 * 127)
"""Largest key size whose int32 accumulators cannot overflow (133,143)."""

_QUANT_CHUNK = 1 << 16  # rows quantised at a time: bounded temporaries for big indices

_X86_KERNELS = ("graniteamx", "sapphireamx", "sapphire", "turin", "genoa", "icelake", "skylake")
_X86_KERNELS += ("alder", "sierra", "haswell")  # numkong's x86 levels, best first


def quantize_int8(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric int8 codes of each row of ``x`` (or of a vector) and its float32 scale.

    ``scale = max|row| / 127`` and ``codes = rint(row / scale)`` in [-127, 127], so that
    ``|row - scale * codes| <= scale / 2`` elementwise. An all-zero row gets scale 0 and codes 0.
    """
    x = np.asarray(x, dtype=np.float32)
    if x.ndim == 1:
        codes, scales = quantize_int8(x[None])
        return codes[0], scales[0]
    if not np.isfinite(x).all():
        raise InvalidInputError("int8 scoring needs finite keys and queries")
    codes = np.empty(x.shape, dtype=np.int8)
    scales = np.empty(x.shape[0], dtype=np.float32)
    for lo in range(0, x.shape[0], _QUANT_CHUNK):
        blk = x[lo : lo + _QUANT_CHUNK]
        s = np.abs(blk).max(axis=1, initial=0.0) / np.float32(127.0)
        scales[lo : lo + blk.shape[0]] = s
        safe = np.where(s > 0, s, np.float32(1.0))
        codes[lo : lo + blk.shape[0]] = np.clip(np.rint(blk / safe[:, None]), -127, 127)
    return codes, scales


def int8_error_bound(scales: np.ndarray, code_l1: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Per-key bound on ``|int8 logit - exact logit|`` (float64 [n]); it holds on any CPU.

    ``scales`` and ``code_l1`` are the keys' int8 scales ``s_i`` and code norms ``||c_i||_1``.
    ``k.q - k^.q^ = (k - k^).q + k^.(q - q^)`` with ``k^ = s_i c_i`` and ``q^ = t r`` gives
    ``h * s_i * (||q||_1 + t * ||c_i||_1)``, ``h`` the rounding step: 1/2, plus 2^-16 for the
    float32 division before rounding. The int32 sum is exact; ``(acc * s_i) * t`` adds at most
    three float32 roundings (2^-22 relative, the int32 -> float32 conversion included when
    ``|acc| >= 2^24``), and ``|acc| <= 127 * ||c_i||_1``.
    """
    _, t = quantize_int8(query)
    q1 = float(np.abs(np.asarray(query, dtype=np.float64)).sum())
    s = np.asarray(scales, dtype=np.float64)
    l1 = np.asarray(code_l1, dtype=np.float64)
    h = 0.5 + 2.0**-16
    return h * s * (q1 + float(t) * l1) + 2.0**-22 * 127.0 * s * float(t) * l1


def _numkong() -> Any:
    try:
        import numkong
    except ImportError as e:  # an optional extra until the set-up installs it
        raise OptlibError("the int8 scoring backend needs numkong (pip install numkong)") from e
    return numkong


class KeyScorer:
    """Logits ``keys @ q`` and the retrieved set for one query at a time.

    >>> scorer = KeyScorer(keys)                      # exact float32
    >>> idx, aff = scorer.retrieve(q, Selection("top_p", 0.95))
    """

    def __init__(self, keys: np.ndarray, backend: str = "float32") -> None:
        if backend not in BACKENDS:
            raise InvalidInputError(f"unknown scoring backend {backend!r} ({', '.join(BACKENDS)})")
        keys = np.ascontiguousarray(keys, dtype=np.float32)
        if keys.ndim != 2:
            raise InvalidInputError(f"keys must be a matrix [n, dim], got shape {keys.shape}")
        self.keys = keys
        self.backend = backend
        self.scales: np.ndarray | None = None
        """Per-key int8 scales (float32 [n]) under ``int8``; ``None`` under ``float32``."""
        self._buf = None
        if backend == "int8":
            self._pack()

    def _pack(self) -> None:
        import torch

        nk = _numkong()
        n, dim = self.keys.shape
        if dim > INT8_MAX_DIM:
            raise InvalidInputError(f"int8 scoring supports keys of at most {INT8_MAX_DIM} dims")
        codes, self.scales = quantize_int8(self.keys)
        self._code_l1 = np.abs(codes).sum(axis=1, dtype=np.int32)
        self._nk = nk
        self._packed = nk.dots_pack(codes)
        # reused buffers: a fresh 4 MB array per query would cost a page-in each time
        self._sums = nk.empty((1, n), dtype="int32")
        self._sums_t = torch.from_numpy(np.asarray(self._sums)).view(n)
        self._scales_t = torch.from_numpy(self.scales)
        self._logits_t = torch.empty(n, dtype=torch.float32)

    def _query(self, query: np.ndarray) -> np.ndarray:
        q = np.ascontiguousarray(query, dtype=np.float32).ravel()
        if q.shape[0] != self.keys.shape[1]:
            raise InvalidInputError(f"query has {q.shape[0]} dims, the keys {self.keys.shape[1]}")
        return q

    def _int8_scores(self, q: np.ndarray) -> np.ndarray:
        """int8 logits of every key: a view of a buffer that the next query overwrites."""
        r, t = quantize_int8(q)
        self._nk.dots_packed(r[None], self._packed, out=self._sums)  # exact int32 sums
        # (float32(sum) * s_i) * t: an exact conversion and two IEEE products (no fused
        # multiply-add), hence the same bits on any CPU; three passes over 4 MB that stay in cache
        lg = self._logits_t
        lg.copy_(self._sums_t)
        lg.mul_(self._scales_t)
        lg.mul_(float(t))
        return lg.numpy()

    def logits(self, query: np.ndarray) -> np.ndarray:
        """Logits of every key (float32 [n]); approximate under ``int8`` (see the module doc)."""
        q = self._query(query)
        if self.backend == "float32":
            return self.keys @ q
        return self._int8_scores(q).copy()

    def error_bound(self, query: np.ndarray) -> np.ndarray:
        """Per-key bound on the ``int8`` logits' error for ``query``: :func:`int8_error_bound`."""
        if self.backend != "int8":
            raise InvalidInputError("error_bound is for the int8 backend (float32 is exact)")
        return int8_error_bound(self.scales, self._code_l1, self._query(query))

    @property
    def kernel(self) -> str:
        """What scores the keys: ``numpy float32``, or numkong's version and best CPU level."""
        if self.backend == "float32":
            return "numpy float32"
        caps = [k for k, v in self._nk.get_capabilities().items() if v and k != "serial"]
        best = next((k for k in _X86_KERNELS if k in caps), caps[0] if caps else "serial")
        return f"numkong {self._nk.__version__} i8, CPU level {best}"

    def retrieve(self, query: np.ndarray, sel: Selection) -> tuple[np.ndarray, np.ndarray]:
        """Retrieved indices (best first) and their affinities (exact float32 in both backends)."""
        q = self._query(query)
        s = self.keys @ q if self.backend == "float32" else self._int8_scores(q)
        aff = total = None
        if sel.mode == "top_p" and s.shape[0] > 4096:
            import torch  # torch's sigmoid is one fused pass; numpy's takes four

            if self._buf is None or self._buf.shape[0] != s.shape[0]:
                self._buf = torch.empty(s.shape[0], dtype=torch.float32)
            # a reused buffer spares a fresh 4 MB page-in per query; torch's float32 sum is
            # blocked (pairwise), accurate to ~1e-6 relative at 1M terms
            a = torch.sigmoid(torch.from_numpy(s), out=self._buf)
            total = float(a.sum())
            aff = a.numpy()
        if self.backend == "float32":
            return select(s, sel, affinity=aff, total=total)
        idx, _ = select(s, sel, affinity=aff, total=total)
        # exact affinities for the few retrieved options; ranking from the int8 logits
        exact = self.keys[idx] @ q
        order = np.lexsort((idx, -exact))
        idx = idx[order]
        return idx, sigmoid(exact[order])
