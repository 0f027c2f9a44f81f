"""Diagnostic: the figures behind ``adaptation/sparse.py`` and the fused networks' caches, on the
default hierarchical agent's own batches (docs/adaptation.md, "Sparse sums for the wide first
layers").

Trains [get_wood] + base on plank with the default preset (``optlib bench train``'s
hierarchical agent) for STEPS steps, then on the last rollout's base-network batch:

* ``batch``: its rows, touched columns and nonzeros per row;
* ``products``: microseconds (best of 200) of the first layer's two products, dense
  (``fused.mm``) against the sums over the nonzeros (``sparse.FirstLayerBatch``, finding the
  nonzeros counted apart as ``find_nonzeros_us``), at 64 and at 512 wide, on that batch and on
  its first 10 rows (an acting step's size), and the largest difference between the two;
* ``distinct_rows``: the symmetric gradient's sum onto the distinct weight rows, ``index_add_``
  against ``embedding_bag`` over each row's copies (microseconds, and whether the bits agree);
* ``calls_per_rollout``: Python calls per rollout over STEPS more training steps under
  cProfile, and those into C (numpy, torch);
* ``digest``: a hash of every network's weights after the 2 x STEPS steps: run it in two
  checkouts to see whether a change kept every float.

Usage: python experiments/first_layer_sums.py STEPS
Prints JSON.
"""

from __future__ import annotations

import cProfile
import hashlib
import json
import pstats
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

from optlib.adaptation.bench_agents import EXTENSIONS, HIERARCHICAL_OPTIONS, make_trainer
from optlib.adaptation.fused import mm
from optlib.adaptation.sparse import FirstLayerBatch, _bags, _transposed


def _us(f, n: int = 200) -> float:
    best = float("inf")
    for _ in range(n):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return round(1e6 * best, 1)


def products(x: np.ndarray) -> dict[str, float]:
    """Dense against sparse, forward and gradient, at 64 and 512 wide, on batch ``x [B, c]``
    (the sums whatever ``sparse.sparse_enough`` would pick)."""
    rng = np.random.default_rng(0)
    row_bags = _bags(x)
    col_bags = _transposed(row_bags, x.shape)
    out: dict[str, float] = {"rows": len(x), "find_nonzeros_us": _us(lambda: _bags(x))}
    out["transpose_bags_us"] = _us(lambda: _transposed(row_bags, x.shape))
    total = FirstLayerBatch._sum
    diff = 0.0
    for width in (64, 512):
        w = rng.standard_normal((x.shape[1], width)).astype(np.float32)
        d = rng.standard_normal((len(x), width)).astype(np.float32)
        fwd, grad = total(row_bags, w), total(col_bags, d)
        diff = max(diff, float(np.abs(fwd - x @ w).max()), float(np.abs(grad - x.T @ d).max()))
        out[f"dense_forward_{width}_us"] = _us(lambda w=w: mm(x, w))
        out[f"sparse_forward_{width}_us"] = _us(lambda w=w: total(row_bags, w))
        out[f"dense_gradient_{width}_us"] = _us(lambda d=d: mm(x.T, d))
        out[f"sparse_gradient_{width}_us"] = _us(lambda d=d: total(col_bags, d))
    out["max_abs_difference"] = diff
    return out


def distinct_rows(columns, rows: np.ndarray, hidden: int = 64) -> dict[str, float]:
    """``index_add_`` against ``embedding_bag`` for the sum onto the distinct rows."""
    mark = np.zeros(columns.inv_perms.shape[1], dtype=bool)
    mark[rows] = True
    uniq, inverse = np.flatnonzero(mark), torch.from_numpy((np.cumsum(mark) - 1)[rows])
    _, (copies, offsets) = columns.distinct(rows)
    per_row = torch.randn(len(rows), hidden, generator=torch.Generator().manual_seed(0))
    added = torch.zeros(len(uniq), hidden).index_add_(0, inverse, per_row)
    bagged = F.embedding_bag(copies, per_row, offsets, mode="sum")
    return {
        "rows": len(rows),
        "distinct": len(uniq),
        "index_add_us": _us(lambda: torch.zeros(len(uniq), hidden).index_add_(0, inverse, per_row)),
        "embedding_bag_us": _us(lambda: F.embedding_bag(copies, per_row, offsets, mode="sum")),
        "same_bits": bool(torch.equal(added, bagged)),
    }


def main() -> None:
    steps = int(sys.argv[1])
    torch.set_num_threads(1)
    trainer = make_trainer("plank", 2 * steps, HIERARCHICAL_OPTIONS, "shaping", extra=EXTENSIONS)
    trainer.run(until=steps)
    base = trainer.agent.fused_base
    buf = trainer.buf
    on = (buf.choices == trainer.agent.base_index).reshape(-1)
    x_all = buf.obs.reshape(buf.T * buf.N, -1)
    x_all = x_all[on] if on.sum() >= 32 else x_all  # the base's batch, as its update sees it
    cols = np.flatnonzero(x_all.any(axis=0))
    x = np.ascontiguousarray(x_all[:, cols])
    columns = base.actor.columns
    rows = columns.inv_perms[:, cols].T.reshape(-1)

    profiler = cProfile.Profile()
    start = trainer.step
    profiler.enable()
    trainer.run()
    profiler.disable()
    rollouts = (trainer.step - start) / (trainer.config.num_envs * trainer.config.rollout)
    stats = pstats.Stats(profiler).stats
    calls = sum(s[1] for s in stats.values())
    into_c = sum(s[1] for key, s in stats.items() if key[0] == "~")

    digest = hashlib.sha256()
    for net in trainer.agent.state_dict().values():
        if isinstance(net, dict):
            for _, value in sorted(net.items()):
                if torch.is_tensor(value):
                    digest.update(value.numpy().tobytes())
    print(
        json.dumps(
            {
                "steps": trainer.step,
                "batch": {
                    "rows": len(x),
                    "touched_columns": len(cols),
                    "nonzeros_per_row": float((x != 0).sum(1).mean()),
                },
                "products": products(x),
                "products_acting": products(np.ascontiguousarray(x[:10][:, x[:10].any(axis=0)])),
                "distinct_rows": distinct_rows(columns, rows),
                "calls_per_rollout": {
                    "python": round(calls / rollouts),
                    "into_c": round(into_c / rollouts),
                },
                "digest": digest.hexdigest()[:16],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
