"""A stream's report: ``report.md`` and its PNGs, from ``stream.json``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.streams.summary import TABLE_COLUMNS, annex_outcomes, steps_to_stay, summarise


def write_report(out: str | Path) -> dict[str, Any]:
    """Write ``report.md`` (the table) and PNG plots from ``OUT/stream.json``; return paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    # vs without the annexed options.
    fig, axes = plt.subplots(1, 2, figsize=(2.6 + 2.8 * len(tasks), 3.6))
    for ax, key, ylabel in (
        (axes[0], "steps_to_0.9", "training steps to 0.9 success"),
        (axes[1], "stays_0.9", "steps until success stays >= 0.9"),
    ):
        grown = [_seed_vals(doc, k, key) for k in range(len(tasks))]
        base = [_seed_vals(doc, k, key, baseline=True) for k in range(len(tasks))]
        ax.bar(
            x - 0.2,
            [np.mean(g) if g else 0 for g in grown],
            0.4,
            yerr=[np.std(g) if g else 0 for g in grown],
            label="grown library",
        )
        ax.bar(
            x + 0.2,
            [np.mean(b) if b else 0 for b in base],
            0.4,
            yerr=[np.std(b) if b else 0 for b in base],
            label="without annexed options",
        )
        ax.set_xticks(x, [t if len(t) <= 24 else t[:22] + ".." for t in tasks], fontsize=7)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.set_title(f"{name}: forward transfer", fontsize=9)
    axes[0].legend(fontsize=8)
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
                    curves.append(np.array(c, dtype=float))
            if curves:
                n = min(len(c) for c in curves)
                steps = curves[0][:n, 0]
                ys = np.stack([c[:n, 1] for c in curves])
                ax.plot(steps, ys.mean(0), style, label=label)
                ax.fill_between(steps, ys.min(0), ys.max(0), alpha=0.15)
        ax.axhline(0.9, color="grey", lw=0.6)
        ax.set_title(tasks[k] if len(tasks[k]) <= 30 else tasks[k][:28] + "..", fontsize=8)
        ax.set_xlabel("steps")
        ax.set_ylim(-0.02, 1.02)
        if k == 0:
            ax.set_ylabel("success rate")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    files["curves"] = str(out / "curves.png")
    fig.savefig(files["curves"], dpi=110)
    plt.close(fig)

    # 3. Library size and retention along the stream.
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(7.5, 3.0))
    a1.plot(x, [r["library_size"] or 0 for r in table], "o-")
    a1.yaxis.get_major_locator().set_params(integer=True)
    a1.set_xticks(x, tasks)
    a1.set_ylabel("options in library")
    a1.set_title("library size after each task", fontsize=9)
    a2.bar(x, [r["retention"] if r["retention"] is not None else 0 for r in table])
    a2.axhline(0.95, color="grey", lw=0.6)
    a2.set_xticks(x, tasks)
    a2.set_ylim(0, 1.1)
    a2.set_title("retention with the final library", fontsize=9)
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
    md += ["```", format_table(table, TABLE_COLUMNS), "```", ""]
    md += ["Annexation:", ""] + [f"- {line}" for line in annex_outcomes(doc)] + [""]
    md += [f"![{k}]({Path(v).name})" for k, v in files.items()]
    files["report"] = str(out / "report.md")
    Path(files["report"]).write_text("\n".join(md) + "\n")
    return {"table": table, "files": files, "annex": annex_outcomes(doc)}


def _seed_vals(doc: dict, k: int, key: str, *, baseline: bool = False) -> list[float]:
    vals = []
    for res in doc["results"]:
        r = res["tasks"][k]
        budget = doc["stream"]["tasks"][k]["steps"]
        if baseline:
            r = r.get("baseline")
            if not r:
                continue
        if key == "stays_0.9":  # from the stored curve
            vals.append(float(steps_to_stay(r.get("curve") or [], 0.9, budget)))
            continue
        v = r.get(key)
        vals.append(float(v if v is not None else budget))
    return vals
