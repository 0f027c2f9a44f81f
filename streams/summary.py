"""What a stream's results say: steps to a success level, forward transfer, the summary table."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np


def success_curve(curve: Sequence[dict[str, float]]) -> list[tuple[int, float]]:
    return [
        (int(r["step"]), float(r.get("success_rate", math.nan)))
        for r in curve
        if np.isfinite(r.get("success_rate", math.nan))
    ]


def steps_to_success(curve: Sequence[dict[str, float]], level: float = 0.9) -> int | None:
    """The first logged step whose windowed success rate reached ``level`` (None: never)."""
    for step, s in success_curve(curve):
        if s >= level:
            return step
    return None


def _mean(xs: Sequence[float | None]) -> float | None:
    v = [float(x) for x in xs if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else None


def _s_at(curve: Sequence[Sequence[float]], level: float, budget: int) -> int:
    """First logged step of a stored (step, success) curve at ``level`` (else the budget)."""
    return next((int(st) for st, v in curve if v is not None and v >= level), budget)


def steps_to_stay(curve: Sequence[Sequence[float]], level: float, budget: int) -> int:
    """First logged step of a stored (step, success) curve from which it stays >= ``level``.

    Where every early window is a success (a task whose failures are timeouts: its first
    windows hold only the quick, successful episodes), first reaching a level says nothing;
    holding it to the end of training does. Never (the last window below): the budget.
    """
    out = budget
    for st, v in reversed(list(curve)):
        if v is None or not v >= level:
            break
        out = int(st)
    return out


def _size(xs: Sequence[int]) -> int | float | None:
    return int(xs[0]) if xs and len(set(xs)) == 1 else _mean(xs)


def _round(x: float | None) -> int | None:
    return None if x is None else int(round(x))


def annex_outcomes(doc: dict[str, Any]) -> list[str]:
    """One line per seed and task: what annexation did (the options, or why not)."""
    lines = []
    for res in doc["results"]:
        for r in res["tasks"]:
            a = r["annex"]
            if a["status"] == "annexed":
                what = ", ".join(
                    f"{o['ref']} ({o['effect']}; success {o['success_training_starts']:.2f} "
                    f"from training starts, {o['success_random_starts']:.2f} from random)"
                    for o in a["options"]
                )
            else:
                what = a.get("reason", "")
            lines.append(f"seed {r['seed']} {r['task']}: {a['status']}: {what}")
    return lines


def summarise(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per task of the stream, averaged over seeds (the table ``optlib stream`` prints)."""
    results = doc["results"]
    n_tasks = len(doc["stream"]["tasks"])
    table = []
    for k in range(n_tasks):
        rows = [r["tasks"][k] for r in results]
        budget = doc["stream"]["tasks"][k]["steps"]
        rl = [r for r in rows if r.get("learner", "rl") == "rl"]
        with_b = [r for r in rows if r.get("baseline")]

        def s90(r: dict, budget: int = budget) -> int:
            return r["steps_to_0.9"] if r["steps_to_0.9"] is not None else budget

        table.append(
            {
                "task": rows[0]["task"],
                "learner": rows[0].get("learner", "rl"),
                "seeds": len(rows),
                "success": _mean([r["eval_success"] for r in rows]),
                "steps_to_0.9": _round(_mean([s90(r) for r in rl])),
                "reached_0.9": sum(r["steps_to_0.9"] is not None for r in rl),
                "baseline_steps_to_0.9": _round(_mean([s90(r["baseline"]) for r in with_b]))
                if with_b
                else None,
                "baseline_reached_0.9": sum(
                    r["baseline"]["steps_to_0.9"] is not None for r in with_b
                )
                if with_b
                else None,
                "transfer_ratio": _mean([r.get("transfer_ratio") for r in with_b])
                if with_b
                else None,
                "steps_to_0.5": _round(_mean([_s_at(r["curve"], 0.5, budget) for r in rl])),
                "baseline_steps_to_0.5": _round(
                    _mean([_s_at(r["baseline"]["curve"], 0.5, budget) for r in with_b])
                )
                if with_b
                else None,
                "stays_0.9": _round(_mean([steps_to_stay(r["curve"], 0.9, budget) for r in rl])),
                "baseline_stays_0.9": _round(
                    _mean([steps_to_stay(r["baseline"]["curve"], 0.9, budget) for r in with_b])
                )
                if with_b
                else None,
                "baseline_success": _mean([r["baseline"]["eval_success"] for r in with_b])
                if with_b
                else None,
                "retention": _mean([r.get("retention") for r in rows]),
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


TABLE_COLUMNS = (
    "task",
    "learner",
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
    "library_size",
    "annexed",
    "annexed_used",
    "options_used",
)
