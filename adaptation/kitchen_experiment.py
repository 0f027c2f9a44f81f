"""The thesis's Figure 13 on the Kitchen, rerun: HRL-Full, HRL-N and HRL-ADAPT_N-1 / N-2 per
task of its Table 6 (:func:`kitchen`), beside chance and the optimum (:func:`kitchen_reference`).

The rows are trained as the other experiments' are
(:func:`optlib.adaptation.experiments.run_rows`).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from optlib.adaptation.experiments import OPTIMUM_SEED, Row, _nan0, run_rows
from optlib.adaptation.runner import plot_panels
from optlib.core.errors import InvalidInputError
from optlib.core.metrics import first_step_at, first_step_staying_at, is_success, mean_or_none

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


SETTINGS = ("HRL-Full", "HRL-N", "HRL-ADAPT_N-1", "HRL-ADAPT_N-2")
"""Figure 13's settings: every option, the exact ones, and the exact ones less one or two
(with the base network)."""


def setting_of(row: Row) -> str:
    """A Kitchen row's setting (its label is ``"<task> <setting>"``)."""
    return row.label.split(" ", 1)[1]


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


@functools.cache
def kitchen_reference(
    task: str,
    options: tuple[str, ...],
    base: bool,
    mask: bool,
    mode: str = "teleport",
    episodes: int = 50,
    seed: int = OPTIMUM_SEED,
) -> dict[str, float]:
    """What chance and the optimum give on a Kitchen setting, on fresh episodes:
    ``random_reward`` / ``random_success``, a uniformly random agent with the same choices and
    masks (the high level uniform over the available options and the base network, the base
    uniform over its primitive actions); ``optimum``, the reward of the planner's shortest
    sequence (``1 - step_penalty x`` its steps) with the setting's options in its mode and the
    missing ones played step by step, as a perfect base network would (an oracle column: it
    reads the planner)."""
    from optlib.envs.catalog import family
    from optlib.envs.smdp import SMDPEnv

    api = family("kitchen")
    rng = np.random.default_rng(seed)
    opts = [api.make_option(n) for n in options]
    rand = SMDPEnv(api.make_env(task), opts, mode=mode, base=base)
    n_prim = rand.n_primitive
    rewards, wins = [], []
    for ep in range(episodes):
        rand.reset(seed=seed + ep)
        total, done = 0.0, False
        while not done:
            avail = np.flatnonzero(rand.option_mask()).tolist() if mask else list(range(len(opts)))
            choices = avail + (["base"] if base else [])
            if not choices:  # nothing can start: the clock runs out
                choices = list(range(len(opts)))
            c = choices[int(rng.integers(len(choices)))]
            action = len(opts) + int(rng.integers(n_prim)) if c == "base" else int(c)
            _, _, te, tr, info = rand.step(action)
            total += float(info["env_reward"])
            done = bool(te or tr)
        rewards.append(total)
        wins.append(is_success(te, total, info))
    # The planner's sequence: the setting's options in its mode, the missing ones step by step
    # (what a perfect base network would play), on one env.
    names = api.option_names()
    raw = api.make_env(task)
    kept = SMDPEnv(raw, [api.make_option(n) for n in names], mode=mode, base=False)
    stepwise = SMDPEnv(raw, [api.make_option(n) for n in names], mode="primitive", base=False)
    optima = []
    for ep in range(episodes):
        kept.reset(seed=seed + ep)
        plans = api.plan(task, kept.state)
        total = 0.0
        for name in plans[0] if plans else []:
            smdp = kept if name in options else stepwise
            _, _, te, tr, info = smdp.step(names.index(name))
            total += float(info["env_reward"])
            if te or tr:
                break
        optima.append(total)
    return {
        "random_reward": float(np.mean(rewards)),
        "random_success": float(np.mean(wins)),
        "optimum": float(np.mean(optima)),
    }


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
    settings: list[str] | None = None,
    resume: bool = False,
) -> dict[str, Any]:
    """The thesis's Figure 13 on the Kitchen, per setting and seed: success rate (last window),
    mean reward beside the optimum and a random agent's (:func:`kitchen_reference`), steps to
    first reach and to stay at 0.9 success (``optlib.core.metrics``; None = never, counted in
    ``censored_0.9``), for HRL-Full, HRL-N and HRL-ADAPT_N-1/N-2, and a PNG of the curves. ``overrides``:
    config fields for every row; ``adapt_only``: only the settings with the base network;
    ``settings``: only these (``HRL-Full``, ``HRL-N``, ``HRL-ADAPT_N-1``, ``HRL-ADAPT_N-2``);
    ``resume``: go on from the runs' checkpoints in ``out_dir``."""
    if settings is not None:
        unknown = sorted(set(settings) - set(SETTINGS))
        if unknown:
            raise InvalidInputError(
                f"unknown Kitchen setting(s) {', '.join(unknown)} (one of {', '.join(SETTINGS)})"
            )
    rows = [
        r
        for r in kitchen_rows(tasks)
        if (r.base or not adapt_only) and (settings is None or setting_of(r) in settings)
    ]
    if not rows:
        raise InvalidInputError("no Kitchen setting left: --settings names no HRL-ADAPT setting")
    done = run_rows(
        "kitchen",
        rows,
        seeds=seeds,
        steps=steps,
        workers=workers,
        out_dir=out_dir,
        common=overrides,
        seed_start=seed_start,
        resume=resume,
    )
    table = []
    levels: dict[str, dict[str, dict[str, dict[str, float | None]]]] = {}
    for row, results in done:
        cfg = results[0].agent_config()
        # the random agent chooses under the masks that the trained agent chose under
        ref = kitchen_reference(row.task, tuple(row.options), row.base, cfg.masks_options, cfg.mode)
        setting = setting_of(row)
        # The planner's sequence always reaches the goal: the optimum's success is 1.
        panel = levels.setdefault(row.task, {"success_rate": {}, "mean_reward": {}})
        panel["success_rate"][setting] = {"optimum": 1.0, "random": ref["random_success"]}
        panel["mean_reward"][setting] = {"optimum": ref["optimum"], "random": ref["random_reward"]}
        succ = [_nan0(r.metrics["final_success_rate"]) for r in results]
        reward = [_nan0(r.metrics["final_mean_reward"]) for r in results]
        first90 = [first_step_at(r.curve, "success_rate", 0.9) for r in results]
        stay90 = [first_step_staying_at(r.curve, "success_rate", 0.9) for r in results]
        ok, mean_r = float(np.mean(succ)), float(np.mean(reward))
        table.append(
            {
                "setting": row.label,
                "options": len(row.options),
                "base": row.base,
                "success_rate": ok,
                "mean_reward": mean_r,
                "optimum": ref["optimum"],
                "of_optimum": mean_r / ref["optimum"] if ref["optimum"] > 0 else None,
                "random_reward": ref["random_reward"],
                "random_success": ref["random_success"],
                "steps_to_0.9_success": mean_or_none(first90),
                "steps_to_stay_0.9": mean_or_none(stay90),
                "censored_0.9": sum(x is None for x in first90),
                "met": (ok >= 0.95 and mean_r >= 0.9 * ref["optimum"]) if row.base else None,
                "per_seed": [
                    {
                        "seed": r.config["run"]["seed"],
                        "success": s,
                        "mean_reward": m,
                        "steps_to_0.9": f,
                        "steps_to_stay_0.9": st,
                    }
                    for r, s, m, f, st in zip(results, succ, reward, first90, stay90, strict=True)
                ],
            }
        )
    png = plot_panels(
        {
            task: {setting_of(row): res for row, res in done if row.task == task}
            for task in dict.fromkeys(row.task for row, _ in done)
        },
        Path(out_dir) / "kitchen.png",
        keys=("success_rate", "mean_reward"),
        levels=levels,
        title=f"Kitchen, Figure 13 settings ({seeds} seed(s)): mean and min-max over seeds",
    )
    return {"seeds": seeds, "steps": steps, "rows": table, "curve_png": str(png)}
