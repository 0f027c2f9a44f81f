"""The thesis's experiments, rerun: Table 2 (CraftWorld), Figure 13 (Kitchen), and our ablations
(base reward rule, intra-option off-policy learning)."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from optlib.adaptation.config import for_env
from optlib.adaptation.runner import plot_curves, run_jobs, summarize
from optlib.adaptation.trainer import TrainResult
from optlib.core.errors import InvalidInputError
from optlib.core.metrics import first_step_at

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
        # the issue sets no target; 0.941 is above what this world's teleport options allow
        "optimum-0.01",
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


def primitive_optimum(env: str, task: str, episodes: int = 200, seed: int = 123_456) -> float:
    """Mean episode reward of the fastest primitive path to the goal (an exhaustive search) on
    the fresh episodes :func:`teleport_optimum` uses: the most any policy can get, options or
    not (a base network may pick a better-placed ingredient than ``get_X``'s nearest one)."""
    from optlib.envs.catalog import family

    api = family(env)
    if not hasattr(api, "shortest_steps"):
        raise InvalidInputError(f"the {env} env family has no primitive search")
    e = api.make_env(task)
    totals = []
    for ep in range(episodes):
        e.reset(seed=seed + ep)
        t = api.shortest_steps(e, e.max_steps)
        totals.append(0.0 if t is None else e.gamma**t)
    return float(np.mean(totals))


def reachable(target: str, optimum: float | None) -> bool | None:
    """Whether a ``>=X`` target is at most the optimum (None: no such target or no optimum)."""
    if optimum is None or not target.startswith(">="):
        return None
    return float(target[2:]) <= optimum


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
    seed_start: int = 0,
) -> list[tuple[Row, list[TrainResult]]]:
    """Train every row for ``seeds`` seeds (``seed_start`` on), all (row, seed) runs in one pool
    of ``workers``."""
    jobs = []
    for i, row in enumerate(rows):
        kw: dict[str, Any] = dict(
            task=row.task, options=row.options, base=row.base, **(common or {})
        )
        kw.update(row.overrides)
        if steps is not None:
            kw["total_steps"] = steps
        cfg = for_env(env, **kw)
        for seed in range(seed_start, seed_start + seeds):
            sub = None if out_dir is None else Path(out_dir) / f"row{i}" / f"seed{seed}"
            jobs.append((cfg.replace(seed=seed), sub))
    results = run_jobs(jobs, workers=workers, desc=env)
    return [(row, results[i * seeds : (i + 1) * seeds]) for i, row in enumerate(rows)]


def table2(
    *,
    seeds: int = 5,
    steps: int = 200_000,
    workers: int = 2,
    out_dir: str | Path = "experiments/out/table2",
    overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The thesis's Table 2 on CraftWorld: ours (mean over seeds of the last-10k-steps mean
    episode reward) beside the thesis's figure, and a PNG of the curves. ``overrides`` are
    config fields applied to every row (e.g. ``{"mask_unavailable": True}``)."""
    done = run_rows(
        "craftworld",
        TABLE2,
        seeds=seeds,
        steps=steps,
        workers=workers,
        out_dir=out_dir,
        common=overrides,
    )
    rows = []
    for row, results in done:
        s = summarize(results)
        # the most an agent with this row's choices can get: the options' best sequence, or,
        # with the base network (which can play any path), the fastest primitive path
        optimum = None
        if row.base:
            optimum = primitive_optimum("craftworld", row.task)
        elif row.target.startswith("optimum"):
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
                "reachable": reachable(row.target, optimum),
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


# -- Kitchen: the thesis's Figure 13 settings --------------------------------------------------

KITCHEN_MISSING: dict[str, list[list[str]]] = {
    # Table 6 of the thesis: the options missing in HRL-ADAPT_N-1 (and N-2).
    "put_crockery_bottle_on_table_countertop-v000": [["pickup_bottle"]],
    "put_egg_on_countertop-v000": [["puton_countertop"]],
    "serve_beverage_coffee_on_table_countertop-v002": [["puton_countertop"]],
    # The thesis's Table 6 text is garbled for the first of the two; break_egg is legible.
    "serve_coffee_egg_on_table_countertop-v000": [
        ["break_egg"],
        ["pickup_eggcracked", "break_egg"],
    ],
    "serve_microwaved_egg_on_table_countertop-v000": [["cookon_microwave"]],
}


def recipe_options(env: str, task: str, seed: int = 0) -> list[str]:
    """The distinct options of the task's shortest plan, in order (HRL-N's option set)."""
    from optlib.envs.catalog import family

    api = family(env)
    e = api.make_env(task)
    e.reset(seed=seed)
    plans = api.plan(task, e.unwrapped.state)
    if not plans:
        raise RuntimeError(f"the {env} planner finds no plan for {task!r}")
    return list(dict.fromkeys(plans[0]))


def kitchen_rows(tasks: list[str] | None = None) -> list[Row]:
    """HRL-Full (all 42 options), HRL-N (the exact ones) and HRL-ADAPT_N-k (+ base) per task."""
    from optlib.envs.catalog import family

    all_opts = family("kitchen").option_names()
    rows = []
    for task, missing_sets in KITCHEN_MISSING.items():
        if tasks and task not in tasks:
            continue
        exact = recipe_options("kitchen", task)
        rows.append(Row(f"{task} HRL-Full", task, list(all_opts), False, None, ""))
        rows.append(Row(f"{task} HRL-N", task, exact, False, None, ""))
        for missing in missing_sets:
            kept = [o for o in exact if o not in missing]
            rows.append(
                Row(f"{task} HRL-ADAPT_N-{len(missing)}", task, kept, True, None, "success>=0.9")
            )
    return rows


def kitchen(
    *,
    seeds: int = 1,
    steps: int = 1_500_000,
    workers: int = 2,
    tasks: list[str] | None = None,
    out_dir: str | Path = "experiments/out/kitchen",
    overrides: dict[str, Any] | None = None,
    adapt_only: bool = False,
    seed_start: int = 0,
) -> dict[str, Any]:
    """The thesis's Figure 13 on the Kitchen: success rate (last window) and steps to 0.9 success
    for HRL-Full, HRL-N and HRL-ADAPT_N-1/N-2, and a PNG of the success curves. ``overrides``:
    config fields for every row; ``adapt_only``: only the settings with the base network."""
    rows = [r for r in kitchen_rows(tasks) if r.base or not adapt_only]
    done = run_rows(
        "kitchen",
        rows,
        seeds=seeds,
        steps=steps,
        workers=workers,
        out_dir=out_dir,
        common=overrides,
        seed_start=seed_start,
    )
    table = []
    for row, results in done:
        succ = [r.metrics["final_success_rate"] for r in results]
        first90 = [first_step_at(r.curve, "success_rate", 0.9) for r in results]
        ok = float(np.nanmean(succ)) if succ else float("nan")
        table.append(
            {
                "setting": row.label,
                "options": len(row.options),
                "base": row.base,
                "success_rate": ok,
                "mean_reward": float(np.mean([r.metrics["final_mean_reward"] for r in results])),
                "steps_to_0.9_success": _mean_or_none(first90),
                "met": (ok >= 0.9) if row.base else None,
            }
        )
    png = plot_curves(
        {row.label: res for row, res in done},
        Path(out_dir) / "kitchen.png",
        title=f"Kitchen, Figure 13 settings ({seeds} seed(s))",
        key="success_rate",
    )
    return {"seeds": seeds, "steps": steps, "rows": table, "curve_png": str(png)}
