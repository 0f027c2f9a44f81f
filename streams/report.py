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
    try:
        doc = json.loads(f.read_text())
    except json.JSONDecodeError as exc:
        raise InvalidInputError(f"{f} is not valid JSON: {exc}") from None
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
