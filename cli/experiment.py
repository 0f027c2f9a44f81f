"""``optlib experiment ...``: the thesis's experiments rerun (Table 2, Figure 13) and ablations."""

from __future__ import annotations

import os

import click

from optlib.cli._common import emit_json, emit_table, json_option
from optlib.cli.train import config_overrides


@click.group("experiment")
def experiment() -> None:
    """Rerun the thesis's experiments (ours beside its figures) and our ablations."""


def _common(f):
    f = click.option("--workers", type=int, default=None, help="Parallel seeds (default: CPUs).")(f)
    f = click.option("--out", "out", default=None, help="Directory for logs and PNG curves.")(f)
    return f


def _workers(w: int | None) -> int:
    return w if w is not None else (os.cpu_count() or 1)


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
        default="thesis",
        show_default=True,
        help="Named config overrides for every row: thesis (the defaults) or tuned.",
    )(f)


@experiment.command("table2")
@click.option("--seeds", type=int, default=5, show_default=True)
@click.option("--steps", type=int, default=200_000, show_default=True)
@_config_options
@_common
@json_option
def table2_cmd(
    seeds: int,
    steps: int,
    preset: str,
    overrides: tuple[str, ...],
    workers: int | None,
    out: str | None,
    as_json: bool,
) -> None:
    """The thesis's Table 2 (CraftWorld, 8 settings): our mean episode reward over the last 10k
    steps (mean over seeds) beside the thesis's, and the curves as a PNG."""
    from optlib.adaptation.experiments import table2

    common = config_overrides(preset, overrides, "craftworld")
    res = table2(
        seeds=seeds,
        steps=steps,
        workers=_workers(workers),
        out_dir=out or "experiments/out/table2",
        overrides=common,
    )
    res["preset"] = preset
    if as_json:
        emit_json(res)
        return
    emit_table(
        res["rows"],
        [
            "setting",
            "thesis",
            "ours",
            "std",
            "target",
            "optimum",
            "reachable",
            "met",
            "steps_to_90pct",
        ],
    )
    click.echo(f"curves: {res['curve_png']}")


def _ablation_cmd(name: str, variants_attr: str, help_text: str) -> click.Command:
    @click.option(
        "--env",
        "env",
        type=click.Choice(["craftworld", "kitchen"]),
        default="craftworld",
        show_default=True,
        help="craftworld: Table 2's adaptation rows; kitchen: Figure 13's ADAPT settings.",
    )
    @click.option("--tasks", default=None, help="Kitchen: comma-separated subset of tasks.")
    @click.option("--seeds", type=int, default=3, show_default=True)
    @click.option("--steps", type=int, default=200_000, show_default=True)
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

        if env == "kitchen":
            subset = tasks.split(",") if tasks else None
            rows = [r for r in ex.kitchen_rows(subset) if r.base]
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
@click.option("--seeds", type=int, default=1, show_default=True)
@click.option("--steps", type=int, default=1_500_000, show_default=True, help="The thesis: 1.5M.")
@click.option("--tasks", default=None, help="Comma-separated subset of the five Table 6 tasks.")
@click.option("--adapt-only", is_flag=True, help="Only the HRL-ADAPT settings (with the base).")
@click.option("--seed-start", type=int, default=0, show_default=True, help="First seed.")
@_config_options
@_common
@json_option
def kitchen_cmd(
    seeds: int,
    steps: int,
    tasks: str | None,
    adapt_only: bool,
    seed_start: int,
    preset: str,
    overrides: tuple[str, ...],
    workers: int | None,
    out: str | None,
    as_json: bool,
) -> None:
    """The thesis's Figure 13 on the Kitchen: HRL-Full, HRL-N, HRL-ADAPT_N-1 / N-2 per task;
    success rate and steps to 0.9 success, and the success curves as a PNG."""
    from optlib.adaptation.experiments import kitchen

    res = kitchen(
        seeds=seeds,
        steps=steps,
        workers=_workers(workers),
        tasks=tasks.split(",") if tasks else None,
        out_dir=out or "experiments/out/kitchen",
        overrides=config_overrides(preset, overrides, "kitchen"),
        adapt_only=adapt_only,
        seed_start=seed_start,
    )
    res["preset"] = preset
    if as_json:
        emit_json(res)
        return
    emit_table(
        res["rows"], ["setting", "options", "base", "success_rate", "steps_to_0.9_success", "met"]
    )
    click.echo(f"curves: {res['curve_png']}")


def register(cli: click.Group) -> None:
    cli.add_command(experiment)
