"""Retrieval quality: recall / precision / set size against the planner's needed options, and the
choice of the default p on validation tasks."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from optlib.retrieval.topp import Selection, select, sigmoid

# p values tried when calibrating the default top-p (fine near 1, where the trade-off lives)
P_GRID: tuple[float, ...] = tuple(
    float(p)
    for p in sorted(
        {round(x, 4) for x in [*np.arange(0.5, 0.95, 0.05), *np.arange(0.95, 1.0, 0.005)]}
        | {0.999, 0.9995, 0.9998}
    )
    if p < 1.0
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
    ``set_ratio`` = mean |R| / mean |N| (the issue's "retrieved set vs needed set"; None where no
    task needs an option: undefined, stored as null).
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
        "set_ratio": size / need if need else None,  # no option needed: undefined (null)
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
    ``target_recall`` (the largest p of the grid if none does: p = 1 retrieves the whole index,
    which a calibration never picks), and its metrics."""
    best = None
    for p in P_GRID:
        m = evaluate(logits, labels, Selection("top_p", p))
        best = (p, m)
        if m["recall"] >= target_recall:
            break
    assert best is not None
    return best


# -- baselines and the varying-set share --------------------------------------------------------
def modal_sets(tasks: Sequence[str], needed: Sequence[set[int]]) -> dict[str, frozenset[int]]:
    """Each task's most common needed set (ties: the smaller set, then the smaller sorted
    tuple): the goal-only lookup table."""
    counts: dict[str, dict[frozenset[int], int]] = {}
    for t, n in zip(tasks, needed, strict=True):
        c = counts.setdefault(t, {})
        c[frozenset(n)] = c.get(frozenset(n), 0) + 1
    return {
        t: min(c, key=lambda s, c=c: (-c[s], len(s), tuple(sorted(s)))) for t, c in counts.items()
    }


def lookup(table: dict[str, frozenset[int]], task: str) -> frozenset[int] | None:
    """The goal-only lookup's set for ``task``: its most common training set; for a composite
    ``a+b`` never trained on, the union of its parts' sets (if every part has one); else None."""
    if task in table:
        return table[task]
    parts = task.split("+")
    if len(parts) > 1 and all(p in table for p in parts):
        return frozenset().union(*(table[p] for p in parts))
    return None


def varying_share(
    tasks: Sequence[str], needed: Sequence[set[int]], table: dict[str, frozenset[int]]
) -> float:
    """Share of instances whose needed set differs from their goal's most common set: the
    training one (``table``) where the goal was trained on, else the goal's most common set
    among these instances."""
    own = modal_sets(tasks, needed)
    diff = [frozenset(n) != table.get(t, own[t]) for t, n in zip(tasks, needed, strict=True)]
    return float(np.mean(diff)) if diff else float("nan")


def top_k_sets(logits: np.ndarray, ks: Sequence[int]) -> list[set[int]]:
    """Per row, the ``ks[i]`` best columns (ties by column order)."""
    out = []
    for row, k in zip(np.asarray(logits, dtype=np.float32), ks, strict=True):
        order = np.argsort(-row, kind="stable")
        out.append(set(order[: int(k)].tolist()))
    return out


def baselines(
    tasks: Sequence[str],
    needed: Sequence[set[int]],
    table: dict[str, frozenset[int]],
    n_options: int,
    family_cols: Sequence[int],
    plans: Sequence[Sequence[set[int]]] | None = None,
) -> dict[str, dict[str, float]]:
    """:func:`set_metrics` of the goal-only lookup (``table``; an unknown goal retrieves
    nothing), of all the family's own options (``family_cols``) and of OI-HRL's full pool (the
    high level over every option of the index), on the same instances."""
    look = [set(lookup(table, t) or ()) for t in tasks]
    out = {
        "goal_lookup": set_metrics(look, needed, plans),
        "all_options": set_metrics([set(family_cols)] * len(needed), needed, plans),
        "full_pool": set_metrics([set(range(n_options))] * len(needed), needed, plans),
    }
    out["goal_lookup"]["unknown_goals"] = float(np.mean([lookup(table, t) is None for t in tasks]))
    return out


def calibration(
    logits: np.ndarray, labels: np.ndarray, *, bins: int = 10
) -> dict[str, float | list]:
    """Expected calibration error of the affinities sigmoid(logit) as probabilities of the
    labels, over every (instance, option) pair, in ``bins`` equal-width bins: ``ece`` (mean
    |mean affinity - share of positives| weighted by bin size), ``mce`` (the worst bin),
    ``ece_positive_bins`` (the same over pairs with affinity >= 0.05: the 0/1 mass of
    never-needed options dominates ``ece``), and the bins (``[lo, hi, n, affinity, share]``)."""
    a = sigmoid(np.asarray(logits, dtype=np.float32)).astype(np.float64).ravel()
    y = np.asarray(labels, dtype=np.float64).ravel()
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.searchsorted(edges, a, side="right") - 1, 0, bins - 1)
    rows, ece, mce = [], 0.0, 0.0
    for b in range(bins):
        m = which == b
        if not m.any():
            continue
        gap = abs(float(a[m].mean()) - float(y[m].mean()))
        ece += gap * m.sum() / len(a)
        mce = max(mce, gap)
        rows.append(
            [
                float(edges[b]),
                float(edges[b + 1]),
                int(m.sum()),
                float(a[m].mean()),
                float(y[m].mean()),
            ]
        )
    hi = a >= 0.05
    ece_hi = 0.0
    for b in range(bins):
        m = (which == b) & hi
        if m.any():
            ece_hi += abs(float(a[m].mean()) - float(y[m].mean())) * m.sum() / max(hi.sum(), 1)
    return {"ece": float(ece), "mce": float(mce), "ece_positive_bins": float(ece_hi), "bins": rows}
