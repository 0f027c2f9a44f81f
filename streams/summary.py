"""What a stream's results say: steps to a success level (core.metrics' rule: windows of >= 30
episodes; never = censored), forward transfer with a bootstrap interval, the summary table."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from optlib.core.metrics import MIN_EPISODES, first_step_at, first_step_staying_at

RETRIEVAL_TEXT = {
    "index": "index",
    "planner": "planner (oracle)",
    "explicit": "explicit",
}
"""How a task's retrieval mode is named in a stream's table and report (``planner`` is the
oracle: the planner's recipe, for ablations only)."""


def retrieval_text(rows: Sequence[dict[str, Any]]) -> str:
    """Which retrieval ran for a task over its seeds (``index``, ``planner (oracle)``...)."""
    modes = dict.fromkeys((r.get("retrieval") or {}).get("mode", "?") for r in rows)
    return ", ".join(RETRIEVAL_TEXT.get(m, m) for m in modes)


def success_curve(curve: Sequence[dict[str, float]]) -> list[tuple[int, float, int]]:
    """A run's logged rows as stored in ``stream.json``: (step, windowed success, episodes)."""
    return [
        (int(r["step"]), float(r.get("success_rate", math.nan)), int(r.get("episodes", 0) or 0))
        for r in curve
        if r.get("success_rate") is not None and np.isfinite(r.get("success_rate", math.nan))
    ]


def curve_rows(curve: Sequence[Sequence[float]]) -> list[dict[str, float]]:
    """A stored curve as core.metrics' rows (a pre-episodes (step, success) pair counts)."""
    out = []
    for c in curve:
        eps = c[2] if len(c) > 2 else MIN_EPISODES
        out.append({"step": c[0], "success_rate": math.nan if c[1] is None else c[1],
                    "episodes": eps})  # fmt: skip
    return out


def steps_to_success(curve: Sequence[dict[str, float]], level: float = 0.9) -> int | None:
    """The first logged step whose window (>= 30 episodes, core.metrics) reached ``level``
    (None: never within the run)."""
    return first_step_at(list(curve), "success_rate", level)


def _mean(xs: Sequence[float | None]) -> float | None:
    v = [float(x) for x in xs if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else None


def _rate(v: float | None) -> str:
    """A success rate as the report prints it; None (no start the option could begin from)
    as n/a, never 0."""
    return "n/a" if v is None else f"{v:.2f}"


def first_stay(curve: Sequence[Sequence[float]], level: float) -> int | None:
    """First logged step of a stored curve from which every counted window stays >= ``level``
    (core.metrics' rule; None: never)."""
    return first_step_staying_at(curve_rows(curve), "success_rate", level)


def first_at(curve: Sequence[Sequence[float]], level: float) -> int | None:
    """First logged step of a stored curve whose counted window reached ``level`` (None:
    never)."""
    return first_step_at(curve_rows(curve), "success_rate", level)


def censored(values: Sequence[int | None], budget: int) -> dict[str, Any]:
    """Steps-to-X over seeds, where ``None`` is *never within the budget* (right-censored).

    ``mean`` is over the seeds that got there (None if none did); ``reached`` / ``n`` count
    them; ``budget`` is where the censored ones stopped. Never averaged in as a measurement.
    """
    got = [int(v) for v in values if v is not None]
    return {
        "mean": float(np.mean(got)) if got else None,
        "reached": len(got),
        "n": len(values),
        "budget": int(budget),
    }


def censored_text(c: dict[str, Any] | None) -> str:
    """``8800``; ``never (>100000)``; ``8800 in 3/5, never (>100000) in 2``."""
    if not c or not c["n"]:
        return ""
    never = f"never (>{c['budget']})"
    if not c["reached"]:
        return never if c["n"] == 1 else f"{never} in {c['n']}/{c['n']}"
    mean = f"{int(round(c['mean']))}"
    if c["reached"] == c["n"]:
        return mean
    return f"{mean} in {c['reached']}/{c['n']}, {never} in {c['n'] - c['reached']}"


def transfer(
    grown: Sequence[int | None],
    base: Sequence[int | None],
    budget: int,
    *,
    n_boot: int = 2000,
    seed: int = 0,
) -> dict[str, Any] | None:
    """Forward transfer: mean steps-to-X with the grown library over mean steps without it,
    with a bootstrap interval over seeds (95 %, percentile).

    A censored seed counts at the budget, so the ratio becomes a bound: ``<=`` when some
    baseline never got there (the true ratio is smaller), ``>=`` when only grown seeds did not,
    ``None`` where both arms are censored in every seed (nothing measured).
    """
    pairs = [(g, b) for g, b in zip(grown, base, strict=True) if g is not None or b is not None]
    if not pairs:
        return None
    g = np.array([budget if x is None else x for x, _ in pairs], float)
    b = np.array([budget if y is None else y for _, y in pairs], float)
    base_cens = any(y is None for _, y in pairs)
    grown_cens = any(x is None for x, _ in pairs)
    bound = "<=" if base_cens and not grown_cens else (">=" if grown_cens and not base_cens else "")
    if base_cens and grown_cens:
        bound = "~"  # censored on both sides: neither bound holds
    ratio = float(g.mean() / b.mean())
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(g), size=(n_boot, len(g)))
    boots = g[idx].mean(1) / b[idx].mean(1)
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return {"ratio": ratio, "ci": [float(lo), float(hi)], "bound": bound, "seeds": len(pairs)}


def transfer_text(t: dict[str, Any] | None) -> str:
    if not t:
        return ""
    return f"{t['bound']}{t['ratio']:.3f} [{t['ci'][0]:.3f}, {t['ci'][1]:.3f}]"


def _size(xs: Sequence[int]) -> int | float | None:
    return int(xs[0]) if xs and len(set(xs)) == 1 else _mean(xs)


def annex_outcomes(doc: dict[str, Any]) -> list[str]:
    """One line per seed and task: what annexation did (the options, or why not)."""
    lines = []
    for res in doc["results"]:
        for r in res["tasks"]:
            a = r["annex"]
            if a["status"] == "annexed":
                what = ", ".join(
                    f"{o['ref']} ({o['effect']}; success {_rate(o['success_training_starts'])} "
                    f"from training starts, {_rate(o['success_random_starts'])} from random)"
                    for o in a["options"]
                )
            else:
                what = a.get("reason", "")
            lines.append(f"seed {r['seed']} {r['task']}: {a['status']}: {what}")
    return lines


def retrieval_outcomes(doc: dict[str, Any]) -> list[str]:
    """One line per seed and task: how its options were found and what came back (with the
    index's affinities; the annexed options offered beside them, and which retrieval returned)."""
    remove = (doc.get("stream") or {}).get("remove") or []
    lines = [f"removed by the stream: {', '.join(remove)} (never offered)"] if remove else []
    for res in doc["results"]:
        held = (res.get("index") or {}).get("indexes_removed") or []
        if held:  # the library's own index knows them: withheld all the same
            lines.append(
                f"seed {res['seed']}: the library's index holds the removed {', '.join(held)}; "
                "withheld, their roles answered by other options"
            )
        for r in res["tasks"]:
            info = r.get("retrieval") or {}
            mode = info.get("mode", "?")
            probs = info.get("probabilities") or {}
            offered = r.get("annexed_offered", [])
            retrieved = r.get("annexed_retrieved", [])
            got = [
                f"{n} {probs[n]:.2f}" if n in probs else n
                for n in r.get("options", [])
                if n not in offered or n in retrieved
            ]
            what = RETRIEVAL_TEXT.get(mode, mode)
            if mode == "index":
                what += f" (top-p {info.get('top_p')})"
            line = f"seed {r['seed']} {r['task']}: {what}: {', '.join(got) or 'nothing'}"
            for n, role in (info.get("roles") or {}).items():
                line += f"; {n} answers role {role}"
            extra = [a for a in offered if a not in retrieved]
            if extra:
                line += f"; annexed, offered without being retrieved: {', '.join(extra)}"
            lines.append(line)
    return lines


def summarise(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per task of the stream over its seeds (the table ``optlib stream`` prints).

    Steps-to-X figures are :func:`censored` records (a seed that never got there within the
    budget is counted as censored, never as the budget); ``transfer`` is :func:`transfer`'s
    ratio with its bootstrap interval. :func:`table_rows` turns them into the printed text.
    """
    results = doc["results"]
    n_tasks = len(doc["stream"]["tasks"])
    table = []
    for k in range(n_tasks):
        rows = [r["tasks"][k] for r in results]
        budget = doc["stream"]["tasks"][k]["steps"]
        rl = [r for r in rows if r.get("learner", "rl") == "rl"]
        with_b = [r for r in rows if r.get("baseline")]

        def cens(rs, fn, budget=budget):
            return censored([fn(r) for r in rs], budget) if rs else None

        def s90(r):
            return r["steps_to_0.9"]

        table.append(
            {
                "task": rows[0]["task"],
                "learner": rows[0].get("learner", "rl"),
                "retrieval": retrieval_text(rows),
                "seeds": len(rows),
                "success": _mean([r["eval_success"] for r in rows]),
                "steps_to_0.9": cens(rl, s90),
                "baseline_steps_to_0.9": cens(with_b, lambda r: s90(r["baseline"])),
                "transfer": transfer(
                    [s90(r) for r in with_b], [s90(r["baseline"]) for r in with_b], budget
                )
                if with_b
                else None,
                "steps_to_0.5": cens(rl, lambda r: first_at(r["curve"], 0.5)),
                "baseline_steps_to_0.5": cens(
                    with_b, lambda r: first_at(r["baseline"]["curve"], 0.5)
                ),
                "stays_0.9": cens(rl, lambda r: first_stay(r["curve"], 0.9)),
                "baseline_stays_0.9": cens(
                    with_b, lambda r: first_stay(r["baseline"]["curve"], 0.9)
                ),
                "baseline_success": _mean([r["baseline"]["eval_success"] for r in with_b])
                if with_b
                else None,
                "retention": _mean([r.get("retention") for r in rows]),
                "retrieval_changed": sum(
                    bool((r.get("retrieval_final") or {}).get("lost")) for r in rows
                ),
                # a count: printed as one where every seed's library has the same size
                "library_size": _size([r["library_size"] for r in rows]),
                "annexed": sum(r["annex"]["status"] == "annexed" for r in rows),
                "annexed_used": sum(
                    any(a in r["options_used"] for a in r["annexed_offered"]) for r in rows
                ),
                "options_used": sorted({o for r in rows for o in r["options_used"]}),
            }
        )
    return table


_CENSORED = (
    "steps_to_0.9",
    "baseline_steps_to_0.9",
    "steps_to_0.5",
    "baseline_steps_to_0.5",
    "stays_0.9",
    "baseline_stays_0.9",
)


def table_rows(table: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The summary as printed: censored steps as ``never (>N)`` text, transfer with its CI."""
    out = []
    for row in table:
        r = dict(row)
        for key in _CENSORED:
            r[key] = censored_text(row.get(key))
        r["transfer_ratio"] = transfer_text(row.get("transfer"))
        out.append(r)
    return out


TABLE_COLUMNS = (
    "task",
    "learner",
    "retrieval",
    "seeds",
    "success",
    "baseline_success",
    "steps_to_0.9",
    "baseline_steps_to_0.9",
    "transfer_ratio",
    "steps_to_0.5",
    "baseline_steps_to_0.5",
    "stays_0.9",
    "baseline_stays_0.9",
    "retention",
    "retrieval_changed",
    "library_size",
    "annexed",
    "annexed_used",
    "options_used",
)
