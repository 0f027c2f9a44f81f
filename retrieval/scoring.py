"""Scoring one query against many keys: the hot loop of retrieval over a big library.

On these machines one float32 pass over 1M x 64 keys (256 MB) is bound by memory bandwidth
(~15 ms on one core), so big indices can use an int8 copy of the keys (64 MB, per-key scales)
scored by fbgemm's int8 GEMM: the normaliser and the ranking come from the int8 logits, and the
options of the retrieved prefix are re-scored exactly in float32. ``float32`` is exact and the
default; ``int8`` trades ~1e-2 absolute logit error on the tail for speed.
"""

from __future__ import annotations

import warnings

import numpy as np

from optlib.core.errors import InvalidInputError
from optlib.retrieval.topp import Selection, select, sigmoid

BACKENDS = ("float32", "int8")


def int8_available() -> bool:
    """True when this torch build has fbgemm's dynamic int8 linear (x86 builds do)."""
    try:
        import torch

        return hasattr(torch.ops.quantized, "linear_dynamic") and "fbgemm" in (
            torch.backends.quantized.supported_engines
        )
    except Exception:  # noqa: BLE001
        return False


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
        self._packed = None
        self._buf = None
        if backend == "int8":
            if not int8_available():
                raise InvalidInputError("int8 scoring needs a torch build with fbgemm")
            self._pack()

    def _pack(self) -> None:
        import torch

        kt = torch.from_numpy(self.keys)
        scale = (kt.abs().amax(dim=1) / 127.0).clamp_min(1e-12).double()
        with warnings.catch_warnings():
            # quantized tensors are deprecated upstream; the op is still in the pinned torch
            warnings.simplefilter("ignore")
            w = torch.quantize_per_channel(
                kt, scale, torch.zeros(kt.shape[0], dtype=torch.long), 0, torch.qint8
            )
            self._packed = torch.ops.quantized.linear_prepack(w, None)

    def _query(self, query: np.ndarray) -> np.ndarray:
        q = np.ascontiguousarray(query, dtype=np.float32).ravel()
        if q.shape[0] != self.keys.shape[1]:
            raise InvalidInputError(f"query has {q.shape[0]} dims, the keys {self.keys.shape[1]}")
        return q

    def logits(self, query: np.ndarray) -> np.ndarray:
        """Logits of every key (float32 [n]); approximate under ``int8``."""
        q = self._query(query)
        if self._packed is None:
            return self.keys @ q
        import torch

        with torch.inference_mode():
            y = torch.ops.quantized.linear_dynamic(torch.from_numpy(q)[None], self._packed, False)
        return y[0].numpy()

    def retrieve(self, query: np.ndarray, sel: Selection) -> tuple[np.ndarray, np.ndarray]:
        """Retrieved indices (best first) and their affinities (exact float32 in both backends)."""
        s = self.logits(query)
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
        if self._packed is None:
            return select(s, sel, affinity=aff, total=total)
        idx, _ = select(s, sel, affinity=aff, total=total)
        # exact affinities for the few retrieved options; ranking from the int8 logits
        q = np.asarray(query, dtype=np.float32).ravel()
        exact = self.keys[idx] @ q
        order = np.lexsort((idx, -exact))
        idx = idx[order]
        return idx, sigmoid(exact[order])
