"""The thesis's experiments, rerun: Table 2 (CraftWorld), Figure 13 (Kitchen), and our ablations
(base reward rule, intra-option off-policy learning)."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from optlib.adaptation.config import for_env
from optlib.adaptation.runner import plot_curves, run_seeds, summarize
from optlib.adaptation.trainer import TrainResult

WOOD_IRON_ROCK_GRASS = ["get_wood", "get_iron", "get_rock", "get_grass"]


@dataclass
class Row:
    """One experiment setting: a task, the options available, base on/off, and what to compare."""

    label: str
    task: str
    options: list[str]
    base: bool
    thesis: float | None = None
    """The thesis's figure (Table 2's R_av)."""
    target: str = ""
    """What ours must reach, in words (``optimum-0.01``, ``>=0.92``, ``0.0``, ``~0.94``)."""
    overrides: dict[str, Any] = field(default_factory=dict)


TABLE2: list[Row] = [
    Row(
        "plank [wood, workshop0]",
        "plank",
        ["get_wood", "use_workshop0"],
        False,
        0.947,
        "optimum-0.01",
    ),
    Row("plank [wood] + base", "plank", ["get_wood"], True, 0.890, ">=0.92"),
    Row(
        "plank [wood, iron, rock, grass] + base",
        "plank",
        WOOD_IRON_ROCK_GRASS,
        True,
        0.371,
        ">=0.85",
    ),
    Row("plank [wood] no base", "plank", ["get_wood"], False, 0.0, "0.0"),
    Row(
        "plank [wood, iron, rock, grass] no base", "plank", WOOD_IRON_ROCK_GRASS, False, 0.0, "0.0"
    ),
    Row(
        "bridge [wood, iron, workshop2]",
        "bridge",
        ["get_wood", "get_iron", "use_workshop2"],
        False,
        0.941,
        "~0.94",
    ),
    Row(
        "bridge [wood, workshop2] + base",
        "bridge",
        ["get_wood", "use_workshop2"],
        True,
        0.223,
        ">=0.85",
    ),
    Row(
        "bridge [wood, workshop2] no base",
        "bridge",
        ["get_wood", "use_workshop2"],
        False,
        0.0,
        "0.0",
    ),
]


def teleport_optimum(
    env: str, task: str, options: list[str], episodes: int = 200, seed: int = 123_456
) -> float:
    """Mean episode reward of the best option sequence (from the planner) that uses only
    ``options``, run in teleport mode on fresh episodes: the most any agent over them can get."""
    from optlib.envs.catalog import family
    from optlib.envs.smdp import SMDPEnv

    api = family(env)
    opts = [api.make_option(n) for n in options]
    index = {o.name: i for i, o in enumerate(opts)}
    smdp = SMDPEnv(api.make_env(task), opts, mode="teleport", base=False)
    totals = []
    for ep in range(episodes):
        smdp.reset(seed=seed + ep)
        plans = [p for p in api.plan(task, smdp.state) if all(n in index for n in p)]
        best = 0.0
        for plan in plans:
            trial = copy.deepcopy(smdp)
            total = 0.0
            for name in plan:
                _, _, te, tr, info = trial.step(index[name])
                total += float(info["env_reward"])
                if te or tr:
                    break
            best = max(best, total)
        totals.append(best)
    return float(np.mean(totals))


def meets(target: str, ours: float, optimum: float | None) -> bool | None:
    """Whether ``ours`` meets a Row's target (None where the target is only descriptive)."""
    if target == "optimum-0.01":
        return None if optimum is None else ours >= optimum - 0.01
    if target.startswith(">="):
        return ours >= float(target[2:])
    if target == "0.0":
        return abs(ours) < 1e-9
    if target.startswith("~"):
        return abs(ours - float(target[1:])) <= 0.03
    return None


def run_rows(
    env: str,
    rows: list[Row],
    *,
    seeds: int,
    steps: int | None,
    workers: int,
    out_dir: str | Path | None,
    common: dict[str, Any] | None = None,
) -> list[tuple[Row, list[TrainResult]]]:
    """Train every row for ``seeds`` seeds (rows one after another, seeds in parallel)."""
    done = []
    for i, row in enumerate(rows):
        kw: dict[str, Any] = dict(
            task=row.task, options=row.options, base=row.base, **(common or {})
        )
        kw.update(row.overrides)
        if steps is not None:
            kw["total_steps"] = steps
        cfg = for_env(env, **kw)
        sub = None if out_dir is None else Path(out_dir) / f"row{i}"
        results = run_seeds(cfg, list(range(seeds)), workers=workers, out_dir=sub)
        done.append((row, results))
    return done


def table2(
    *,
    seeds: int = 5,
    steps: int = 200_000,
    workers: int = 2,
    out_dir: str | Path = "experiments/out/table2",
) -> dict[str, Any]:
    """The thesis's Table 2 on CraftWorld: ours (mean over seeds of the last-10k-steps mean
    episode reward) beside the thesis's figure, and a PNG of the curves."""
    done = run_rows(
        "craftworld", TABLE2, seeds=seeds, steps=steps, workers=workers, out_dir=out_dir
    )
    rows = []
    for row, results in done:
        s = summarize(results)
        optimum = None
        if not row.base and row.target.startswith("optimum"):
            optimum = teleport_optimum("craftworld", row.task, row.options)
        rows.append(
            {
                "setting": row.label,
                "thesis": row.thesis,
                "ours": s["mean_final_reward"],
                "std": s["std_final_reward"],
                "target": row.target,
                "optimum": optimum,
                "met": meets(row.target, s["mean_final_reward"], optimum),
                "steps_to_90pct": _mean_or_none([p["steps_to_90pct"] for p in s["seeds"]]),
                "seconds": float(sum(p["train_seconds"] for p in s["seeds"])),
                "per_seed": [p["final_mean_reward"] for p in s["seeds"]],
            }
        )
    png = plot_curves(
        {row.label: res for row, res in done},
        Path(out_dir) / "table2.png",
        title=f"CraftWorld Table 2 ({seeds} seeds, mean and min-max)",
    )
    return {"seeds": seeds, "steps": steps, "rows": rows, "curve_png": str(png)}


def _mean_or_none(xs: list[int | None]) -> float | None:
    vals = [x for x in xs if x is not None]
    return float(np.mean(vals)) if vals else None


def ablation(
    name: str,
    rows: list[Row],
    variants: dict[str, dict[str, Any]],
    *,
    env: str = "craftworld",
    seeds: int = 3,
    steps: int = 200_000,
    workers: int = 2,
    out_dir: str | Path = "experiments/out",
) -> dict[str, Any]:
    """Every row under every variant (config overrides): final reward and steps to 0.9 of it."""
    table = []
    groups: dict[str, list[TrainResult]] = {}
    for vname, over in variants.items():
        done = run_rows(
            env,
            rows,
            seeds=seeds,
            steps=steps,
            workers=workers,
            out_dir=Path(out_dir) / name / vname,
            common=over,
        )
        for row, results in done:
            s = summarize(results)
            table.append(
                {
                    "setting": row.label,
                    "variant": vname,
                    "ours": s["mean_final_reward"],
                    "std": s["std_final_reward"],
                    "steps_to_90pct": _mean_or_none([p["steps_to_90pct"] for p in s["seeds"]]),
                    "per_seed": [p["final_mean_reward"] for p in s["seeds"]],
                }
            )
            groups[f"{row.label} / {vname}"] = results
    png = plot_curves(groups, Path(out_dir) / name / f"{name}.png", title=f"{name} ({seeds} seeds)")
    return {
        "experiment": name,
        "seeds": seeds,
        "steps": steps,
        "rows": table,
        "curve_png": str(png),
    }


ADAPT_ROWS = [r for r in TABLE2 if r.base]

BASE_REWARD_VARIANTS = {
    "shaping": {"base_reward": "shaping"},
    "thesis": {"base_reward": "thesis"},
}

OFFPOLICY_VARIANTS = {
    "primitive": {"mode": "primitive", "offpolicy": False},
    "primitive+offpolicy": {"mode": "primitive", "offpolicy": True},
}
