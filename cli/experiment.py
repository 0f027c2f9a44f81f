"""``optlib experiment ...``: the thesis's experiments rerun (Table 2, Figure 13) and ablations."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import click

from optlib.adaptation.config import DEFAULT_PRESET
from optlib.cli._checks import check_out_dir, count, int_list
from optlib.cli._common import emit_json, emit_table, json_option
from optlib.cli.train import config_overrides
from optlib.core.errors import InvalidInputError
from optlib.core.limits import MAX_SEED, MAX_SEEDS, MAX_STEPS, MAX_WORKERS


@click.group("experiment")
def experiment() -> None:
    """Rerun the thesis's experiments (ours beside its figures) and our ablations."""


def _common(f):
    f = click.option(
        "--workers",
        type=count(1, MAX_WORKERS),
        default=None,
        help="Parallel seeds (default: CPUs).",
    )(f)
    f = click.option("--out", "out", default=None, help="Directory for logs and PNG curves.")(f)
    return f


def _seeds(default: int) -> Callable:
    return click.option("--seeds", type=count(1, MAX_SEEDS), default=default, show_default=True)


def _seed_start(f: Callable) -> Callable:
    return click.option(
        "--seed-start",
        type=count(0, MAX_SEED),
        default=0,
        show_default=True,
        help="First seed (tuning runs: 100 and up; reported figures: 0).",
    )(f)


def _check_seed_range(seed_start: int, seeds: int) -> None:
    if seed_start + seeds - 1 > MAX_SEED:
        raise InvalidInputError(f"--seed-start + --seeds - 1 must be <= {MAX_SEED}")


def _check_resumable(resume: bool, out: str) -> None:
    """``--resume`` with no run's checkpoint under ``out`` would start the whole experiment
    afresh: refused, as ``optlib train --resume`` refuses it."""
    from optlib.adaptation.checkpoint import CHECKPOINT, LEGACY_CHECKPOINT

    root = Path(out)
    if resume and not any(any(root.rglob(f)) for f in (CHECKPOINT, LEGACY_CHECKPOINT)):
        raise InvalidInputError(f"nothing to resume in {out}: no run's checkpoint there")


def _steps(default: int, help_text: str | None = None) -> Callable:
    return click.option(
        "--steps", type=count(1, MAX_STEPS), default=default, show_default=True, help=help_text
    )


def _common_overrides(preset: str, pairs: tuple[str, ...], env: str) -> dict:
    """``--preset`` and ``--set`` for every row; a row's own fields (``base``) are not settable."""
    out = config_overrides(preset, pairs, env)
    if "base" in out:
        raise InvalidInputError("--set base: each row sets its own base network")
    return out


def _workers(w: int | None) -> int:
    return w if w is not None else (os.cpu_count() or 1)


def _kitchen_tasks(tasks: str | None) -> list[str] | None:
    """``--tasks A,B``: a subset of the five Figure 13 tasks (an unknown one is refused now)."""
    if tasks is None:
        return None
    from optlib.adaptation.kitchen_experiment import KITCHEN_MISSING

    names = [t.strip() for t in tasks.split(",") if t.strip()]
    unknown = [t for t in names if t not in KITCHEN_MISSING]
    if unknown or not names:
        raise InvalidInputError(f"--tasks {tasks!r}: expected some of {', '.join(KITCHEN_MISSING)}")
    return names


def _config_options(f):
    """``--preset`` and ``--set KEY=VALUE``: config overrides for every row."""
    f = click.option(
        "--set",
        "overrides",
        multiple=True,
        metavar="KEY=VALUE",
        help="A config field for every row (after the preset).",
    )(f)
    return click.option(
        "--preset",
        default=DEFAULT_PRESET,
        show_default=True,
        help="Named config overrides for every row: default (the best agent measured), tuned, "
        "or thesis (the thesis's settings exactly).",
    )(f)


def _row_numbers(text: str | None) -> list[int] | None:
    """``--rows 1,2,6`` as numbers (a one-line error for anything else; the range is checked
    against the table itself)."""
    return None if text is None else int_list("--rows", text, 0, MAX_SEED)


@experiment.command("table2")
@_seeds(5)
@_steps(200_000)
@_config_options
@_common
@click.option(
    "--oracle-worlds",
    type=click.IntRange(1, 10_000),
    default=200,
    show_default=True,
    help="Fixed worlds the optima are searched on (oracle columns; the steps column uses the "
    "worlds the agent played).",
)
@click.option(
    "--rows",
    "row_numbers",
    default=None,
    metavar="N,N,...",
    help="Only these rows (0-7, as the table numbers them; default: all).",
)
@click.option(
    "--resume",
    is_flag=True,
    help="Go on from the runs' checkpoints in --out (a finished run is only evaluated again).",
)
@_seed_start
@json_option
def table2_cmd(
    seeds: int,
    steps: int,
    preset: str,
    overrides: tuple[str, ...],
    workers: int | None,
    out: str | None,
    oracle_worlds: int,
    row_numbers: str | None,
    resume: bool,
    seed_start: int,
    as_json: bool,
) -> None:
    """The thesis's Table 2 (CraftWorld, 8 settings): our R_av over the last 10k steps (the
    thesis's accounting; mean over seeds) beside the thesis's, with the success rate, the solved
    episodes' steps over the shortest from the same worlds, the optimum and per-seed values, and
    the curves as a PNG."""
    from optlib.adaptation.experiments import table2

    check_out_dir(out)
    _check_seed_range(seed_start, seeds)
    _check_resumable(resume, out or "experiments/out/table2")
    common = _common_overrides(preset, overrides, "craftworld")
    res = table2(
        seeds=seeds,
        seed_start=seed_start,
        steps=steps,
        workers=_workers(workers),
        out_dir=out or "experiments/out/table2",
        overrides=common,
        oracle_worlds=oracle_worlds,
        rows=_row_numbers(row_numbers),
        resume=resume,
    )
    res["preset"] = preset
    if as_json:
        emit_json(res)
        return
    emit_table(
        res["rows"],
        [
            "row",
            "setting",
            "thesis",
            "ours",
            "std",
            "success",
            "steps_ratio",
            "optimum",
            "return_optimal_rav_low",
            "return_optimal_rav",
            "target",
            "met",
            "met_return_optimal",
            "steps_to_90pct",
        ],
    )
    click.echo(f"curves: {res['curve_png']}")


def _ablation_cmd(name: str, variants_attr: str, help_text: str) -> click.Command:
    @click.option(
        "--env",
        "env",
        type=click.Choice(["craftworld", "kitchen"]),  # the thesis's rows exist for these only
        default="craftworld",
        show_default=True,
        help="craftworld: Table 2's adaptation rows; kitchen: Figure 13's ADAPT settings.",
    )
    @click.option("--tasks", default=None, help="Kitchen: comma-separated subset of tasks.")
    @_seeds(3)
    @_steps(200_000)
    @_common
    @json_option
    def cmd(
        env: str,
        tasks: str | None,
        seeds: int,
        steps: int,
        workers: int | None,
        out: str | None,
        as_json: bool,
    ) -> None:
        from optlib.adaptation import experiments as ex
        from optlib.adaptation.kitchen_experiment import kitchen_rows

        check_out_dir(out)
        if env == "kitchen":
            rows = [r for r in kitchen_rows(_kitchen_tasks(tasks)) if r.base]
        elif tasks is not None:
            raise InvalidInputError("--tasks is for --env kitchen")
        else:
            rows = ex.ADAPT_ROWS
        res = ex.ablation(
            f"{name}-{env}",
            rows,
            getattr(ex, variants_attr),
            env=env,
            seeds=seeds,
            steps=steps,
            workers=_workers(workers),
            out_dir=out or "experiments/out",
        )
        if as_json:
            emit_json(res)
            return
        emit_table(res["rows"], ["setting", "variant", "ours", "std", "steps_to_90pct"])
        click.echo(f"curves: {res['curve_png']}")

    cmd.__doc__ = help_text
    return click.command(name)(cmd)


experiment.add_command(
    _ablation_cmd(
        "base-reward",
        "BASE_REWARD_VARIANTS",
        "Base reward rules on the adaptation rows: potential-based shaping vs the thesis's cases.",
    )
)
experiment.add_command(
    _ablation_cmd(
        "offpolicy",
        "OFFPOLICY_VARIANTS",
        "Primitive-mode options with and without intra-option off-policy base learning.",
    )
)


@experiment.command("kitchen")
@_seeds(1)
@_steps(1_500_000, "The thesis: 1.5M.")
@click.option("--tasks", default=None, help="Comma-separated subset of the five Table 6 tasks.")
@click.option("--adapt-only", is_flag=True, help="Only the HRL-ADAPT settings (with the base).")
@click.option(
    "--settings",
    default=None,
    metavar="S,S,...",
    help="Only these settings: HRL-Full, HRL-N, HRL-ADAPT_N-1, HRL-ADAPT_N-2 (default: all).",
)
@click.option(
    "--resume",
    is_flag=True,
    help="Go on from the runs' checkpoints in --out (a finished run is only evaluated again).",
)
@_seed_start
@_config_options
@_common
@json_option
def kitchen_cmd(
    seeds: int,
    steps: int,
    tasks: str | None,
    adapt_only: bool,
    settings: str | None,
    resume: bool,
    seed_start: int,
    preset: str,
    overrides: tuple[str, ...],
    workers: int | None,
    out: str | None,
    as_json: bool,
) -> None:
    """The thesis's Figure 13 on the Kitchen: HRL-Full, HRL-N, HRL-ADAPT_N-1 / N-2 per task;
    success rate and steps to 0.9 success, and the success curves as a PNG."""
    from optlib.adaptation.kitchen_experiment import kitchen

    check_out_dir(out)
    _check_seed_range(seed_start, seeds)
    _check_resumable(resume, out or "experiments/out/kitchen")
    res = kitchen(
        seeds=seeds,
        steps=steps,
        workers=_workers(workers),
        tasks=_kitchen_tasks(tasks),
        out_dir=out or "experiments/out/kitchen",
        overrides=_common_overrides(preset, overrides, "kitchen"),
        adapt_only=adapt_only,
        seed_start=seed_start,
        settings=None if settings is None else [x.strip() for x in settings.split(",")],
        resume=resume,
    )
    res["preset"] = preset
    if as_json:
        emit_json(res)
        return
    emit_table(
        res["rows"],
        [
            "setting",
            "options",
            "base",
            "success_rate",
            "mean_reward",
            "optimum",
            "random_reward",
            "random_success",
            "steps_to_0.9_success",
            "steps_to_stay_0.9",
            "met",
        ],
    )
    click.echo(f"curves: {res['curve_png']}")


def register(cli: click.Group) -> None:
    cli.add_command(experiment)
