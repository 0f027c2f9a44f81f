"""A stream's report: ``report.md`` and its PNGs, from ``stream.json``."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.core.metrics import MIN_EPISODES
from optlib.streams.summary import (
    TABLE_COLUMNS,
    annex_outcomes,
    curve_rows,
    first_at,
    first_stay,
    retrieval_outcomes,
    summarise,
    table_rows,
)


def write_report(out: str | Path) -> dict[str, Any]:
    """Write ``report.md`` (the table) and PNG plots from ``OUT/stream.json``; return paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from optlib.core.text import format_table

    out = Path(out)
    f = out / "stream.json"
    if not f.is_file():
        raise NotFoundError(f"no stream results at {f} (run `optlib stream FILE --out {out}`)")

    def no_constant(name: str) -> None:  # optlib writes a missing figure as null, never NaN
        raise InvalidInputError(f"{f} holds {name}, which no stream result does (null is none)")

    try:
        doc = json.loads(f.read_text(), parse_constant=no_constant)
    except json.JSONDecodeError as exc:
        raise InvalidInputError(f"{f} is not valid JSON: {exc}") from None
    except UnicodeDecodeError:
        raise InvalidInputError(f"{f} is not valid JSON: not UTF-8 text") from None
    check_result(doc, f)
    table = summarise(doc)
    name = doc["stream"]["name"]
    tasks = [r["task"] for r in table]
    x = np.arange(len(tasks))
    files = {}

    # 1. Forward transfer: steps to 0.9 success (first reached; held to the end), grown library
    # vs without the annexed options. A seed that never got there within its budget is
    # censored: drawn as a hatched, unfilled bar up to the budget with an arrow, never as a
    # measured bar.
    fig, axes = plt.subplots(1, 2, figsize=(2.6 + 2.8 * len(tasks), 3.8))
    for ax, key, ylabel in (
        (axes[0], "steps_to_0.9", "training steps to 0.9 success"),
        (axes[1], "stays_0.9", "steps until success stays >= 0.9"),
    ):
        censored_drawn = False
        for off, base, color in ((-0.2, False, "C0"), (0.2, True, "C1")):
            for k in range(len(tasks)):
                vals, budget = _seed_vals(doc, k, key, baseline=base)
                got = [v for v in vals if v is not None]
                never = len(vals) - len(got)
                if never:
                    ax.bar(x[k] + off, budget, 0.4, fill=False, hatch="///", edgecolor=color,
                           lw=0.8)  # fmt: skip
                    ax.annotate("", (x[k] + off, budget * 1.08), (x[k] + off, budget * 0.9),
                                arrowprops={"arrowstyle": "->", "color": color})  # fmt: skip
                    ax.text(x[k] + off, budget * 1.1, f"censored\n{never}/{len(vals)}",
                            ha="center", va="bottom", fontsize=6, color=color)  # fmt: skip
                    censored_drawn = True
                if got:
                    ax.bar(x[k] + off, np.mean(got), 0.4, yerr=np.std(got) if len(got) > 1 else 0,
                           color=color)  # fmt: skip
                    if never:
                        ax.text(x[k] + off, np.mean(got), f"{len(got)}/{len(vals)}",
                                ha="center", va="bottom", fontsize=6)  # fmt: skip
        handles = [
            Patch(color="C0", label="grown library (mean of seeds that got there)"),
            Patch(color="C1", label="without annexed options"),
        ]
        if censored_drawn:
            handles.append(
                Patch(fill=False, hatch="///", label="censored: never within the budget")
            )
        ax.set_ylim(0, ax.get_ylim()[1] * 1.15)
        ax.set_xticks(x, [t if len(t) <= 24 else t[:22] + ".." for t in tasks], fontsize=7)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.set_title(f"{name}: forward transfer", fontsize=9)
    axes[0].legend(handles=handles, fontsize=6)
    fig.tight_layout()
    files["transfer"] = str(out / "transfer.png")
    fig.savefig(files["transfer"], dpi=110)
    plt.close(fig)

    # 2. Success curves per task (mean over seeds; dashed: without annexed options).
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.2 * len(tasks), 3.0), squeeze=False)
    for k, ax in enumerate(axes[0]):
        for key, style, label in (("curve", "-", "grown"), ("baseline", "--", "without annexed")):
            curves = []
            for res in doc["results"]:
                r = res["tasks"][k]
                c = r["curve"] if key == "curve" else (r.get("baseline") or {}).get("curve")
                if c:
                    curves.append(c)
            if curves:
                steps, counted, every = success_band(curves)
                with warnings.catch_warnings():  # all-NaN columns (no counted window) are gaps
                    warnings.simplefilter("ignore", RuntimeWarning)
                    mean, lo, hi = (f(counted, axis=0) for f in (np.nanmean, np.nanmin, np.nanmax))
                (line,) = ax.plot(steps, mean, style, label=label)
                ax.plot(steps, every.mean(0), style, lw=0.7, alpha=0.4, color=line.get_color())
                ax.fill_between(steps, lo, hi, alpha=0.15, color=line.get_color(), lw=0)
        ax.axhline(0.9, color="grey", lw=0.6)
        ax.set_title(tasks[k] if len(tasks[k]) <= 30 else tasks[k][:28] + "..", fontsize=8)
        ax.set_xlabel("steps")
        ax.set_ylim(-0.02, 1.02)
        if k == 0:
            ax.set_ylabel("success rate")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.suptitle(
        f"{name}: success, mean and min-max over seeds (thin, faint: windows of fewer than "
        f"{MIN_EPISODES} episodes, not counted)",
        fontsize=8,
    )
    fig.tight_layout()
    files["curves"] = str(out / "curves.png")
    fig.savefig(files["curves"], dpi=110)
    plt.close(fig)

    # 3. Library size, each annexed option's use along the stream, and retention.
    uses = annexed_uses(doc)
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(4.0 + 2.4 * len(tasks), 3.2))
    short = [t if len(t) <= 14 else t[:12] + ".." for t in tasks]
    a1.plot(x, [r["library_size"] or 0 for r in table], "o-")
    a1.yaxis.get_major_locator().set_params(integer=True)
    a1.set_xticks(x, short, fontsize=7)
    a1.set_ylabel("options in library")
    a1.set_title("library size after each task", fontsize=9)
    for opt, per_task in uses.items():
        a2.plot(x, per_task, "o-", label=opt)
    a2.set_xticks(x, short, fontsize=7)
    a2.set_ylabel("decisions (mean over seeds)", fontsize=8)
    a2.set_title("annexed options' use per task", fontsize=9)
    if uses:
        a2.legend(fontsize=6)
    a3.bar(x, [r["retention"] if r["retention"] is not None else 0 for r in table])
    a3.axhline(0.95, color="grey", lw=0.6)
    a3.set_xticks(x, short, fontsize=7)
    a3.set_ylim(0, 1.1)
    a3.set_title("retention, final library re-retrieved", fontsize=9)
    fig.tight_layout()
    files["library"] = str(out / "library.png")
    fig.savefig(files["library"], dpi=110)
    plt.close(fig)

    md = [
        f"# Stream {name}",
        "",
        f"Seeds: {doc['seeds']}; stream file `{doc['stream']['path']}`.",
        "",
    ]
    for o in doc.get("failed", []):  # the seeds that raised: not in any figure below
        md += [f"Seed {o['seed']} failed (not in the figures): {o['failed']}", ""]
    shown = table_rows(table)
    md += ["```", format_table(shown, TABLE_COLUMNS), "```", ""]
    md += [
        "`never (>N)`: not reached within the budget of N steps (censored, not a measurement);",
        "transfer_ratio: mean steps to 0.9 with the grown library / without, 95 % bootstrap",
        "interval over seeds (`<=`: a baseline seed never got there, the ratio is a bound).",
        "",
    ]
    md += [
        "Retrieval (`index`: the library's retrieval index, top-p over what the agent sees of",
        "the task's world, with each option's affinity; `planner (oracle)`: the planner's",
        "recipe, an ablation; `explicit`: named in the stream file):",
        "",
    ]
    md += [f"- {line}" for line in retrieval_outcomes(doc)] + [""]
    md += ["Annexed options' use (decisions per task, mean over seeds):", ""]
    md += [f"- {o}: {', '.join(f'{v:.0f}' for v in per)}" for o, per in uses.items()] + [""]
    md += ["Annexation:", ""] + [f"- {line}" for line in annex_outcomes(doc)] + [""]
    md += [f"![{k}]({Path(v).name})" for k, v in files.items()]
    files["report"] = str(out / "report.md")
    Path(files["report"]).write_text("\n".join(md) + "\n")
    return {
        "table": shown,
        "summary": table,
        "files": files,
        "annex": annex_outcomes(doc),
        "retrieval": retrieval_outcomes(doc),
    }


_NUM = (int, float)


def _need(ok: bool, f: Path, where: str, what: str) -> None:
    if not ok:
        raise InvalidInputError(f"{f} is not a stream result ({where}: expected {what})")


def _is(v: Any, typ: Any, *, none: bool = False) -> bool:
    """``v`` is a ``typ`` (a bool is no number here), or None where ``none``."""
    if v is None:
        return none
    return isinstance(v, typ) and not (isinstance(v, bool) and typ in (_NUM, int))


def _check_curve(c: Any, f: Path, where: str) -> None:
    _need(isinstance(c, list), f, where, "a list of [step, success, episodes] rows")
    for i, row in enumerate(c):
        ok = isinstance(row, list) and 2 <= len(row) <= 3 and _is(row[0], _NUM)
        ok = ok and _is(row[1], _NUM, none=True) and all(_is(v, _NUM) for v in row[2:])
        _need(ok, f, f"{where}[{i}]", "a [step, success, episodes] row")
        ok = (row[1] is None or 0 <= row[1] <= 1) and all(v >= 0 for v in row[2:])
        _need(ok, f, f"{where}[{i}]", "a success in [0, 1] and a count of episodes >= 0")
    steps = [row[0] for row in c]
    _need(steps == sorted(set(steps)), f, where, "steps that increase")


def _check_task_row(r: Any, f: Path, where: str) -> None:
    """One seed's row of one task: the fields that the summary, report and plots read."""
    _need(isinstance(r, dict), f, where, "an object")
    for k, typ, what in (
        ("task", str, "a task name"),
        ("seed", int, "an integer"),
        ("eval_success", _NUM, "a number or null"),
        ("steps_to_0.9", _NUM, "a number or null"),
        ("library_size", _NUM, "a number"),
    ):
        ok = k in r and _is(r[k], typ, none=what.endswith("null"))
        _need(ok, f, f"{where}.{k}", what)
    _need(_is(r.get("retention"), _NUM, none=True), f, f"{where}.retention", "a number or null")
    _need(_is(r.get("learner", "rl"), str), f, f"{where}.learner", "a string")
    for k, required in (
        ("options_used", True),
        ("annexed_offered", True),
        ("annexed_retrieved", False),
        ("options", False),
    ):
        v = r.get(k, None if required else [])
        ok = isinstance(v, list) and all(isinstance(o, str) for o in v)
        _need(ok, f, f"{where}.{k}", "a list of option names")
    _check_curve(r.get("curve"), f, f"{where}.curve")
    last = r["curve"][-1][0] if r["curve"] else 0
    reached = r["steps_to_0.9"]  # a figure of the curve: never past its end
    _need(reached is None or 0 <= reached <= last, f, f"{where}.steps_to_0.9", f"<= {last}")
    for k in ("retrieval", "retrieval_final"):
        _need(_is(r.get(k), dict, none=True), f, f"{where}.{k}", "an object")
    _need(_is(r.get("choice_counts", {}), dict), f, f"{where}.choice_counts", "an object")
    counts = r.get("choice_counts") or {}
    _need(all(_is(v, _NUM) for v in counts.values()), f, f"{where}.choice_counts", "numbers")
    info = r.get("retrieval") or {}
    _need(_is(info.get("mode", "?"), str), f, f"{where}.retrieval.mode", "a string")
    for k in ("probabilities", "roles"):
        _need(_is(info.get(k), dict, none=True), f, f"{where}.retrieval.{k}", "an object")
    probs = info.get("probabilities") or {}
    _need(all(_is(v, _NUM) for v in probs.values()), f, f"{where}.retrieval", "numbers")
    base = r.get("baseline")
    if base:
        _need(isinstance(base, dict), f, f"{where}.baseline", "an object")
        for k in ("steps_to_0.9", "eval_success"):
            ok = k in base and _is(base[k], _NUM, none=True)
            _need(ok, f, f"{where}.baseline.{k}", "a number or null")
        _check_curve(base.get("curve"), f, f"{where}.baseline.curve")
        last = base["curve"][-1][0] if base["curve"] else 0
        reached = base["steps_to_0.9"]
        ok = reached is None or 0 <= reached <= last
        _need(ok, f, f"{where}.baseline.steps_to_0.9", f"<= {last}")
    a = r.get("annex")
    ok = isinstance(a, dict) and isinstance(a.get("status"), str)
    _need(ok, f, f"{where}.annex", "an object with a status")
    if a["status"] == "annexed":
        opts = a.get("options")
        _need(isinstance(opts, list), f, f"{where}.annex.options", "a list")
        for i, o in enumerate(opts):
            ok = isinstance(o, dict) and all(isinstance(o.get(k), str) for k in ("ref", "name"))
            ok = ok and "effect" in o
            ok = ok and _is(o.get("success_training_starts"), _NUM)
            # null where no random start was one the option could begin from
            ok = ok and _is(o.get("success_random_starts"), _NUM, none=True)
            _need(ok, f, f"{where}.annex.options[{i}]", "an annexed option")


def check_result(doc: Any, f: Path) -> None:
    """Refuse ``doc`` (read from ``f``) unless it has what a stream's report reads, before
    anything is written: :class:`InvalidInputError` naming the first entry that is wrong."""
    _need(isinstance(doc, dict), f, "top level", "an object")
    st = doc.get("stream")
    _need(isinstance(st, dict), f, "stream", "an object")
    _need(isinstance(st.get("name"), str), f, "stream.name", "a string")
    _need(isinstance(st.get("path"), str), f, "stream.path", "a string")
    _need(_is(doc.get("seeds"), int), f, "seeds", "an integer")
    tasks = st.get("tasks")
    _need(isinstance(tasks, list) and bool(tasks), f, "stream.tasks", "a non-empty list")
    for k, t in enumerate(tasks):
        ok = isinstance(t, dict) and _is(t.get("steps"), int) and t["steps"] > 0
        ok = ok and isinstance(t.get("task"), str)
        _need(ok, f, f"stream.tasks[{k}]", "an object with its task and steps")
    results = doc.get("results")
    _need(isinstance(results, list) and bool(results), f, "results", "a non-empty list")
    for s, res in enumerate(results):
        rows = res.get("tasks") if isinstance(res, dict) else None
        ok = isinstance(rows, list) and len(rows) == len(tasks)
        _need(ok, f, f"results[{s}].tasks", f"the stream's {len(tasks)} task(s)")
        for k, r in enumerate(rows):
            _check_task_row(r, f, f"results[{s}].tasks[{k}]")
            where = f"results[{s}].tasks[{k}]"
            _need(
                r["task"] == tasks[k].get("task"), f, f"{where}.task", f"{tasks[k].get('task')!r}"
            )
            _need(r["seed"] == rows[0]["seed"], f, f"{where}.seed", f"seed {rows[0]['seed']}")
    seeds = [res["tasks"][0]["seed"] for res in results]
    _need(len(set(seeds)) == len(seeds), f, "results", "one result per seed (a seed repeats)")
    failed = doc.get("failed", [])
    ok = isinstance(failed, list)
    ok = ok and all(
        isinstance(o, dict) and {"seed", "failed"} <= set(o) and _is(o["seed"], int) for o in failed
    )
    _need(ok, f, "failed", "a list of {seed, failed} objects")
    ok = not {o["seed"] for o in failed} & set(seeds)
    _need(ok, f, "failed", "seeds that have no result (a seed both finished and failed)")


def success_band(curves: list[list[list[float]]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stored success curves of seeds on their common steps: ``(steps [n], counted [S, n],
    every [S, n])``; ``counted`` is NaN where a window holds fewer than ``MIN_EPISODES``
    episodes (the windows that steps-to-X does not count: :func:`curve_rows`, core.metrics),
    ``every`` keeps them."""
    n = min(len(c) for c in curves)
    rows = [curve_rows(c[:n]) for c in curves]
    steps = np.array([r["step"] for r in rows[0]], dtype=float)
    every = np.array([[r["success_rate"] for r in seed] for seed in rows], dtype=float)
    eps = np.array([[r["episodes"] for r in seed] for seed in rows], dtype=float)
    return steps, np.where(eps >= MIN_EPISODES, every, np.nan), every


def _seed_vals(
    doc: dict, k: int, key: str, *, baseline: bool = False
) -> tuple[list[int | None], int]:
    """Task ``k``'s per-seed steps (None: never within the budget) and its budget."""
    vals: list[int | None] = []
    budget = int(doc["stream"]["tasks"][k]["steps"])
    for res in doc["results"]:
        r = res["tasks"][k]
        if r.get("learner", "rl") != "rl":
            continue
        if baseline:
            r = r.get("baseline")
            if not r:
                continue
        curve = r.get("curve") or []
        vals.append(first_stay(curve, 0.9) if key == "stays_0.9" else first_at(curve, 0.9))
    return vals, budget


def annexed_uses(doc: dict) -> dict[str, list[float]]:
    """Each annexed option's decisions in each task of the stream (mean over seeds)."""
    names: list[str] = []
    for res in doc["results"]:
        for r in res["tasks"]:
            if r["annex"]["status"] == "annexed":
                names += [o["name"] for o in r["annex"]["options"] if o["name"] not in names]
    n_tasks = len(doc["stream"]["tasks"])
    out = {}
    for nm in names:
        per = []
        for k in range(n_tasks):
            per.append(
                float(
                    np.mean(
                        [
                            res["tasks"][k].get("choice_counts", {}).get(nm, 0)
                            for res in doc["results"]
                        ]
                    )
                )  # fmt: skip
            )
        out[nm] = per
    return out
