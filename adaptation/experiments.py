"""The thesis's experiments, rerun: Table 2 (CraftWorld) with its oracle columns, and our
ablations (base reward rule, intra-option off-policy learning). The rows and their training
(:func:`run_rows`) serve Figure 13 too (the Kitchen:
:mod:`optlib.adaptation.kitchen_experiment`)."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from optlib.adaptation.config import for_env
from optlib.adaptation.paired_shortest import paired_steps, search_window, shortest_of_starts
from optlib.adaptation.runner import plot_curves, run_jobs, summarize
from optlib.adaptation.trainer import TrainResult
from optlib.core.errors import InvalidInputError
from optlib.core.metrics import mean_or_none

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
    Row("plank [wood] + base", "plank", ["get_wood"], True, 0.890, "base"),
    Row(
        "plank [wood, iron, rock, grass] + base",
        "plank",
        WOOD_IRON_ROCK_GRASS,
        True,
        0.371,
        "base",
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
        "optimum-0.01",
    ),
    Row(
        "bridge [wood, workshop2] + base",
        "bridge",
        ["get_wood", "use_workshop2"],
        True,
        0.223,
        "base",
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
"""The thesis's Table 2. Targets (the issue's): ``optimum-0.01`` - R_av within 0.01 of the
row's optimum; ``base`` - R_av >= 0.95, success >= 0.97 and solved episodes within 1.15x the
shortest primitive path (:data:`BASE_TARGET`); ``0.0`` - nothing is ever solved."""

BASE_TARGET = {"rav": 0.95, "success": 0.97, "steps_ratio": 1.15}
OPTIMUM_EPISODES = 200
OPTIMUM_SEED = 123_456
"""The fixed worlds (seeds 123456..) on which the optima and the shortest paths are computed:
oracle figures (they read the planner and search the world), never inputs to an agent."""


@functools.cache
def teleport_optima(
    env: str,
    task: str,
    options: tuple[str, ...],
    episodes: int = OPTIMUM_EPISODES,
    seed: int = OPTIMUM_SEED,
    extra: int = 2,
) -> dict[str, float]:
    """Oracle columns of an options-only row in teleport mode, over fresh episodes: every
    sequence of options up to ``extra`` longer than the planner's shortest is searched
    exhaustively per world (a world no sequence solves scores 0: the agent can always let the
    clock run out).

    * ``rav``: the best R_av any agent over ``options`` can get. R_av counts only the last
      option's length, so a longer sequence can beat the planner's: walking to the workshop
      first (``use_workshop0`` with nothing to use), then fetching the wood nearest to it,
      shortens the crafting option that is paid.
    * ``return_rav`` / ``return_rav_low``: the highest / lowest R_av among the sequences with
      the best discounted return (what the SMDP learner maximises: each decision's reward
      discounted over the clock so far; grid paths tie often, and a learner is indifferent
      among ties); ``return``: that return. An agent that learns its objective perfectly
      scores between the two, not ``rav``: the walk that R_av rewards costs steps that the
      return pays for.
    """
    from optlib.envs.catalog import family
    from optlib.envs.smdp import SMDPEnv

    api = family(env)
    opts = [api.make_option(n) for n in options]
    smdp = SMDPEnv(api.make_env(task), opts, mode="teleport", base=False)
    raw = smdp.env.unwrapped
    inf = float("inf")
    worst = (-inf, -inf, -inf, inf)

    def best_from(depth: int) -> tuple[float, float, float, float]:
        """From here in at most ``depth`` options: the best R_av, the best return, and the
        highest and lowest R_av among the sequences with that return."""
        if depth == 0:
            return worst
        best_rav, ret, hi, lo = worst
        snap = raw.snapshot()
        for i in range(len(opts)):  # initiation sets are not enforced without the mask
            _, r, te, tr, info = smdp.step(i)
            r = float(r)
            cand = None
            if te:
                cand = (r, r, r, r)
            elif not tr:
                rest = best_from(depth - 1)
                if rest[0] > -inf:
                    g = r + info["discount"] * rest[1]
                    cand = (r + rest[0], g, r + rest[2], r + rest[3])
            raw.restore(snap)
            if cand is None:
                continue
            best_rav = max(best_rav, cand[0])
            # returns equal up to rounding are ties (the same clock, multiplied in other orders)
            if cand[1] > ret + 1e-12:
                ret, hi, lo = cand[1], cand[2], cand[3]
            elif cand[1] >= ret - 1e-12:
                hi, lo = max(hi, cand[2]), min(lo, cand[3])
        return best_rav, ret, hi, lo

    rav, ret, hi, lo = [], [], [], []
    for ep in range(episodes):
        smdp.reset(seed=seed + ep)
        plans = [p for p in api.plan(task, smdp.state) if all(n in options for n in p)]
        found = best_from(len(plans[0]) + extra) if plans else worst
        solved = found[0] > 0
        for out, x in zip((rav, ret, hi, lo), found, strict=True):
            out.append(x if solved else 0.0)
    return {
        "rav": float(np.mean(rav)),
        "return": float(np.mean(ret)),
        "return_rav": float(np.mean(hi)),
        "return_rav_low": float(np.mean(lo)),
    }


@functools.cache
def primitive_optimum(
    env: str, task: str, episodes: int = OPTIMUM_EPISODES, seed: int = OPTIMUM_SEED
) -> dict[str, float]:
    """The fastest primitive path to the goal (an exhaustive search) on the fresh episodes
    :func:`teleport_optima` uses (an oracle column): ``shortest_steps``, its mean length over
    the solvable worlds, and ``rav``, the most R_av any agent with a base network can get (a
    primitive step is a decision of its own, so the goal's +1 is not discounted: the share of
    solvable worlds)."""
    from optlib.envs.catalog import family

    if not hasattr(family(env), "shortest_steps"):
        raise InvalidInputError(f"the {env} env family has no primitive search")
    worlds = [{"seed": seed + ep} for ep in range(episodes)]
    lengths = [t for t in shortest_of_starts(env, task, worlds) if t is not None]
    return {
        "shortest_steps": float(np.mean(lengths)) if lengths else float("nan"),
        "rav": len(lengths) / episodes,
    }


@functools.cache
def base_return_band(
    env: str,
    task: str,
    options: tuple[str, ...],
    episodes: int = OPTIMUM_EPISODES,
    seed: int = OPTIMUM_SEED,
) -> dict[str, float]:
    """R_av among the best-return policies of a base row, on :func:`primitive_optimum`'s fresh
    episodes (an oracle column). Each walks a fastest primitive path; the SMDP learner is
    indifferent to who takes each step, R_av is not: the last decision's +1 is discounted over
    its length. ``return_rav``: the base network takes the last step (the share of solvable
    worlds); ``return_rav_low``: the latest handover a fastest path allows, to an option
    (the family's ``finishing_legs``: ``gamma**(d - 1)`` for the longest run that ends one, 1
    where none can). An agent that learns its objective perfectly scores between the two."""
    from optlib.envs.catalog import family

    api = family(env)
    if not hasattr(api, "finishing_legs"):
        raise InvalidInputError(f"the {env} env family has no primitive search of option legs")
    raw = api.make_env(task)
    gamma = float(raw.gamma)
    low, high = [], []
    for ep in range(episodes):
        raw.reset(seed=seed + ep)
        found = api.finishing_legs(raw, list(options), raw.max_steps)
        if found is None:
            low.append(0.0)
            high.append(0.0)
            continue
        legs = found[1]
        low.append(gamma ** (max(legs) - 1) if legs else 1.0)
        high.append(1.0)
    return {"return_rav": float(np.mean(high)), "return_rav_low": float(np.mean(low))}


def meets(target: str, ours: dict[str, float], optimum: float | None) -> bool | None:
    """Whether a row's figures (``rav``, ``success``, ``steps_ratio``) meet its target."""
    if target == "optimum-0.01":
        return None if optimum is None else ours["rav"] >= optimum - 0.01
    if target == "base":
        return (
            ours["rav"] >= BASE_TARGET["rav"]
            and ours["success"] >= BASE_TARGET["success"]
            and ours["steps_ratio"] <= BASE_TARGET["steps_ratio"]
        )
    if target == "0.0":
        return abs(ours["rav"]) < 1e-9 and ours["success"] == 0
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
    numbers: list[int] | None = None,
    resume: bool = False,
    then: Callable[[TrainResult, str | None], None] | None = None,
) -> list[tuple[Row, list[TrainResult]]]:
    """Train every row for ``seeds`` seeds (``seed_start`` on), all (row, seed) runs in one pool
    of ``workers``; with ``resume`` a run whose folder holds a checkpoint goes on from it (a
    finished one is only evaluated again), so a killed experiment loses at most the steps since
    each run's last checkpoint. ``then``: post-processing of each run in its worker
    (:func:`~optlib.adaptation.runner.run_jobs`)."""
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
            n = i if numbers is None else numbers[i]
            sub = None if out_dir is None else Path(out_dir) / f"row{n}" / f"seed{seed}"
            jobs.append((cfg.replace(seed=seed), sub))
    order = longest_first(rows, seeds)
    ran = run_jobs([jobs[j] for j in order], workers=workers, desc=env, resume=resume, then=then)
    results: list[TrainResult] = [None] * len(jobs)  # type: ignore[list-item]
    for j, result in zip(order, ran, strict=True):
        results[j] = result
    return [(row, results[i * seeds : (i + 1) * seeds]) for i, row in enumerate(rows)]


def longest_first(rows: list[Row], seeds: int) -> list[int]:
    """The order in which :func:`run_rows` hands its (row, seed) jobs to the pool: the base
    network's rows first (the longest by far), then the others but those that can never reach
    the goal (target ``0.0``, the shortest), rows in order within each. The pool's last
    minutes are then short runs on both cores, not one long run on one."""
    cost = [2 if row.base else 0 if row.target == "0.0" else 1 for row in rows]
    return sorted(range(len(rows) * seeds), key=lambda j: -cost[j // seeds])


def table2(
    *,
    seeds: int = 5,
    steps: int = 200_000,
    workers: int = 2,
    out_dir: str | Path = "experiments/out/table2",
    overrides: dict[str, Any] | None = None,
    oracle_worlds: int = OPTIMUM_EPISODES,
    rows: list[int] | None = None,
    resume: bool = False,
    seed_start: int = 0,
) -> dict[str, Any]:
    """The thesis's Table 2 on CraftWorld, per row: the thesis's figure; ours as R_av (the mean
    over the episodes ended in the last 10k steps of the sum of per-decision discounted rewards,
    then over seeds); the success rate; the solved episodes' mean primitive steps over the
    shortest possible from the same episodes' worlds (:mod:`~optlib.adaptation.paired_shortest`;
    per seed, then the mean); R_av's optimum and the R_av of the policy with the best
    discounted return, what a perfect learner of its objective scores (on
    :func:`primitive_optimum`'s and :func:`teleport_optima`'s fixed worlds; the target is met
    against each, ``met`` and ``met_return_optimal``); per-seed values; and
    a PNG of the curves beside the thesis's level and the optimum. ``overrides`` are config
    fields applied to every row (e.g. a preset); ``oracle_worlds``: how many fixed worlds the
    optima are searched on; ``rows``: the row numbers to run (0-7,
    default all; a run's folders are ``row<N>`` whichever are run); ``resume``: go on from the
    checkpoints in ``out_dir`` (:func:`run_rows`); ``seed_start``: the first seed (tuning runs
    use 100 and up, the reported figures 0-4)."""
    numbers = list(range(len(TABLE2))) if rows is None else sorted(set(rows))
    bad = [n for n in numbers if not 0 <= n < len(TABLE2)]
    if bad:
        raise InvalidInputError(f"Table 2 has rows 0-{len(TABLE2) - 1}, not {bad[0]}")
    done = run_rows(
        "craftworld",
        [TABLE2[n] for n in numbers],
        seeds=seeds,
        steps=steps,
        workers=workers,
        out_dir=out_dir,
        common=overrides,
        seed_start=seed_start,
        numbers=numbers,
        resume=resume,
        then=search_window,
    )
    paired = _paired_steps(done, numbers, out_dir)
    out_rows = []
    levels: dict[str, dict[str, float | None]] = {}
    for number, (row, results), pairs in zip(numbers, done, paired, strict=True):
        prim = primitive_optimum("craftworld", row.task, oracle_worlds)
        optimum: float | None = None
        if row.base:  # the base network can play any path; its shortest is also the best return
            band = base_return_band("craftworld", row.task, tuple(row.options), oracle_worlds)
            optimum = prim["rav"]
        else:
            band = teleport_optima("craftworld", row.task, tuple(row.options), oracle_worlds)
            optimum = band["rav"]
        return_optimal, return_low = band["return_rav"], band["return_rav_low"]
        rav = [_nan0(r.metrics["final_rav"]) for r in results]
        succ = [_nan0(r.metrics["final_success_rate"]) for r in results]
        seed_ratios = [None if p is None else p["ratio"] for p in pairs]
        known = [x for x in seed_ratios if x is not None]
        ratio = float(np.mean(known)) if known else None
        ours = {
            "rav": float(np.mean(rav)),
            "success": float(np.mean(succ)),
            "steps_ratio": float("inf") if ratio is None else ratio,
        }
        out_rows.append(
            {
                "row": number,
                "setting": row.label,
                "thesis": row.thesis,
                "ours": ours["rav"],
                "std": float(np.std(rav)),
                "success": ours["success"],
                "steps_ratio": ratio,
                "optimum": optimum,
                "return_optimal_rav": return_optimal,
                "return_optimal_rav_low": return_low,
                "target": row.target,
                "met": meets(row.target, ours, optimum),
                "met_return_optimal": meets(row.target, ours, return_optimal),
                "steps_to_90pct": mean_or_none(r.metrics["steps_to_90pct"] for r in results),
                "seconds": float(sum(r.metrics["train_seconds"] for r in results)),
                "per_seed": rav,
                "per_seed_success": succ,
                "per_seed_steps_ratio": seed_ratios,
                "per_seed_solved": [None if p is None else p["episodes"] for p in pairs],
                "shortest_same_worlds": mean_or_none(
                    None if p is None else p["shortest"] for p in pairs
                ),
                "shortest_oracle_worlds": prim["shortest_steps"],
            }
        )
        levels[row.label] = {"thesis": row.thesis, "optimum": optimum}
    png = plot_curves(
        {row.label: res for row, res in done},
        Path(out_dir) / "table2.png",
        title=f"CraftWorld Table 2: R_av ({seeds} seeds, mean and min-max)",
        key="mean_rav",
        levels=levels,
    )
    return {
        "seeds": seeds,
        "seed_start": seed_start,
        "steps": steps,
        "rows": out_rows,
        "curve_png": str(png),
        "oracle_worlds": f"{oracle_worlds} worlds, seeds {OPTIMUM_SEED}..",
    }


def _paired_steps(
    done: list[tuple[Row, list[TrainResult]]], numbers: list[int], out_dir: str | Path
) -> list[list[dict[str, Any] | None]]:
    """Per row and seed, the window's solved episodes beside the shortest paths of their own
    worlds (:func:`optlib.adaptation.paired_shortest.paired_steps`): read from each run
    folder's cache, which each training worker filled as it finished
    (:func:`~optlib.adaptation.paired_shortest.search_window`)."""
    calls = [
        (
            "craftworld",
            row.task,
            r.window,
            Path(out_dir) / f"row{n}" / f"seed{r.agent_config().run.seed}",
        )
        for n, (row, results) in zip(numbers, done, strict=True)
        for r in results
    ]
    flat = [paired_steps(*c) for c in calls]
    out, k = [], 0
    for _, results in done:
        out.append(flat[k : k + len(results)])
        k += len(results)
    return out


def _nan0(x: float) -> float:
    """A seed with no episode in the last window counts as 0 (it solved nothing there)."""
    return 0.0 if x is None or not np.isfinite(x) else float(x)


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
                    "steps_to_90pct": mean_or_none(p["steps_to_90pct"] for p in s["seeds"]),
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
