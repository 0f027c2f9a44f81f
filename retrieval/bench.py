"""``optlib bench retrieval``: top-p latency over a big key matrix, on one core.

The keys are shaped like a trained index's: a handful of options score high for the query
(logit ~ +6) and the rest sit in a low tail (logits ~ N(-20, 2)), so the top-p set is small, as
after training. (Top-p normalises over the whole index, so the tail's mass n * E[sigmoid] must stay
well below the needed options' mass: at 1M options a tail around -12 would hold ~45 units of mass
and top-p would return a third of the index; ``tail_mass`` in the output reports it.) Random keys would make top-p return most of the index, which measures sorting,
not retrieval. Run as ``python -m optlib.retrieval.bench`` with the BLAS pinned to one thread
(the CLI does this for you).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import time

import numpy as np

ONE_CORE_ENV = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}


def synthetic_index(
    n: int, dim: int, *, needed: int = 5, tail: float = -20.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(keys [n, dim] float32, query [dim], indices of the high-affinity keys)."""
    rng = np.random.default_rng(seed)
    q = rng.standard_normal(dim).astype(np.float32)
    q *= 4.0 / np.linalg.norm(q)
    u = q / np.dot(q, q)
    # noise orthogonal to q keeps the logits' spread exact: logit = offset + N(0, 2)
    keys = rng.standard_normal((n, dim), dtype=np.float32)
    keys -= np.outer(keys @ q, q) / np.dot(q, q)
    keys *= 0.25
    offset = rng.normal(tail, 2.0, n).astype(np.float32)
    hot = rng.choice(n, size=min(needed, n), replace=False)
    offset[hot] = 6.0
    keys += np.outer(offset, u).astype(np.float32)
    return np.ascontiguousarray(keys, np.float32), q, np.sort(hot)


def run_bench(
    options: int = 1_000_000,
    dim: int = 64,
    *,
    top_p: float = 0.95,
    repeats: int = 30,
    seed: int = 0,
) -> dict:
    """Latency (ms, median / p90 over ``repeats`` queries) of one top-p retrieval per backend."""
    import torch

    from optlib.core.errors import OptlibError
    from optlib.retrieval.scoring import KeyScorer
    from optlib.retrieval.topp import Selection, sigmoid

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    keys, q, hot = synthetic_index(options, dim, seed=seed)
    build_s = time.perf_counter() - t0
    sel = Selection("top_p", top_p)
    rng = np.random.default_rng(seed + 1)
    queries = [q + rng.standard_normal(dim).astype(np.float32) * 0.01 for _ in range(repeats)]
    out: dict = {
        "options": options,
        "dim": dim,
        "top_p": top_p,
        "repeats": repeats,
        "threads": {
            "torch": torch.get_num_threads(),
            **{k: os.environ.get(k) for k in ONE_CORE_ENV},
        },
        "build_keys_s": round(build_s, 3),
        "tail_mass": float(
            sigmoid(keys @ q).sum(dtype=np.float64) - len(hot) * float(sigmoid(np.float32(6.0))[0])
        ),
        "target_ms": 10.0,
        "backends": {},
    }
    reference = None
    exact = keys @ queries[0]
    for backend in ("float32", "int8"):
        t0 = time.perf_counter()
        try:
            scorer = KeyScorer(keys, backend=backend)
        except OptlibError as e:  # int8 without numkong installed
            out["backends"][backend] = {"available": False, "reason": str(e)}
            continue
        prep = time.perf_counter() - t0
        scorer.retrieve(queries[0], sel)  # warm-up (allocations, first-touch of the buffers)
        times, sets = [], []
        for qq in queries:
            t = time.perf_counter()
            idx, _ = scorer.retrieve(qq, sel)
            times.append(time.perf_counter() - t)
            sets.append(set(idx.tolist()))
        if reference is None:
            reference = sets
        ms = np.array(times) * 1e3
        row = {
            "kernel": scorer.kernel,
            "median_ms": round(float(np.median(ms)), 3),
            "p90_ms": round(float(np.percentile(ms, 90)), 3),
            "min_ms": round(float(ms.min()), 3),
            "prepare_s": round(prep, 3),
            "mean_set": float(np.mean([len(s) for s in sets])),
            "recall_of_hot": float(np.mean([len(s & set(hot.tolist())) / len(hot) for s in sets])),
            "same_set_as_float32": float(
                np.mean([a == b for a, b in zip(sets, reference, strict=True)])
            ),
            "meets_target": bool(np.median(ms) <= 10.0),
        }
        if backend == "int8":
            approx = scorer.logits(queries[0])
            # the same digest on two machines shows the same logits, bit for bit
            row["logits_sha256"] = hashlib.sha256(approx.tobytes()).hexdigest()
            row["logit_error_max"] = round(float(np.abs(approx - exact).max()), 5)
            row["logit_error_bound_max"] = round(float(scorer.error_bound(queries[0]).max()), 5)
        out["backends"][backend] = row
        del scorer
    best = min((v["median_ms"], k) for k, v in out["backends"].items() if "median_ms" in v)
    out["best_backend"], out["best_median_ms"] = best[1], best[0]
    out["meets_target"] = bool(best[0] <= 10.0)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--options", type=int, default=1_000_000)
    ap.add_argument("--dim", type=int, default=64)
    ap.add_argument("--top-p", type=float, default=0.95)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    res = run_bench(a.options, a.dim, top_p=a.top_p, repeats=a.repeats, seed=a.seed)
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
