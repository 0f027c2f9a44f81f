"""Retrieval quality: recall / precision / set size against the planner's needed options, and the
choice of the default p on validation tasks."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from optlib.retrieval.topp import Selection, select, sigmoid

# p values tried when calibrating the default top-p (fine near 1, where the trade-off lives)
P_GRID: tuple[float, ...] = tuple(
    sorted(
        {round(x, 4) for x in [*np.arange(0.5, 0.95, 0.05), *np.arange(0.95, 1.0, 0.005), 0.999]}
    )
)


def retrieved_sets(logits: np.ndarray, sel: Selection) -> list[set[int]]:
    """The retrieved option columns for every row of ``logits`` [n_tasks, n_options]."""
    return [set(select(row, sel)[0].tolist()) for row in np.asarray(logits, dtype=np.float32)]


def set_metrics(
    retrieved: Sequence[set[int]],
    needed: Sequence[set[int]],
    plans: Sequence[Sequence[set[int]]] | None = None,
) -> dict[str, float]:
    """Mean recall and precision per task, set sizes, and how often a whole plan was retrieved.

    ``recall``: |R & N| / |N| (N = the options of the shortest plan); ``full``: fraction of tasks
    with N inside R; ``solvable``: fraction where some valid plan's options are all inside R;
    ``set_ratio`` = mean |R| / mean |N| (the issue's "retrieved set vs needed set").
    """
    if len(retrieved) != len(needed) or not needed:
        raise ValueError("need one retrieved set per needed set, and at least one task")
    rec, prec, full, solv = [], [], [], []
    for i, (r, n) in enumerate(zip(retrieved, needed, strict=True)):
        hit = len(r & n)
        rec.append(hit / len(n) if n else 1.0)
        prec.append(hit / len(r) if r else (1.0 if not n else 0.0))
        full.append(float(n <= r))
        if plans is not None:
            solv.append(float(any(p <= r for p in plans[i])))
    size = float(np.mean([len(r) for r in retrieved]))
    need = float(np.mean([len(n) for n in needed]))
    out = {
        "tasks": len(needed),
        "recall": float(np.mean(rec)),
        "precision": float(np.mean(prec)),
        "full_recall": float(np.mean(full)),
        "mean_set": size,
        "mean_needed": need,
        "set_ratio": size / need if need else float("nan"),
    }
    if plans is not None:
        out["solvable"] = float(np.mean(solv))
    return out


def evaluate(
    logits: np.ndarray,
    labels: np.ndarray,
    sel: Selection,
    plans: Sequence[Sequence[set[int]]] | None = None,
) -> dict[str, float]:
    """:func:`set_metrics` of the sets that ``sel`` picks from ``logits``, plus the mean BCE."""
    needed = [set(np.flatnonzero(row > 0.5).tolist()) for row in labels]
    out = set_metrics(retrieved_sets(logits, sel), needed, plans)
    a = np.clip(sigmoid(logits).astype(np.float64), 1e-7, 1 - 1e-7)
    out["bce"] = float(-np.mean(labels * np.log(a) + (1 - labels) * np.log1p(-a)))
    return out


def calibrate_top_p(
    logits: np.ndarray, labels: np.ndarray, *, target_recall: float = 0.995
) -> tuple[float, dict[str, float]]:
    """The smallest p on :data:`P_GRID` whose recall on these (validation) tasks reaches
    ``target_recall`` (the largest p if none does), and its metrics."""
    best = None
    for p in P_GRID:
        m = evaluate(logits, labels, Selection("top_p", p))
        best = (p, m)
        if m["recall"] >= target_recall:
            break
    assert best is not None
    return best
