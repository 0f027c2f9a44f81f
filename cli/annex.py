"""``optlib annex RUN``: package a training run's base network as new neural option(s)."""

from __future__ import annotations

import click

from optlib.cli._checks import count
from optlib.cli._common import db_option, emit_json, emit_table, json_option
from optlib.core.limits import MAX_RUN_ID, MAX_SEED, MAX_WORLDS
from optlib.envs.abstraction import abstraction_names


@click.command("annex")
@click.argument("run_id", metavar="RUN", type=count(1, MAX_RUN_ID))
@click.option("--name", default=None, help="Name of the new option (default: from its effect).")
@click.option(
    "--abstraction",
    type=click.Choice(list(abstraction_names())),
    default="none",
    show_default=True,
    help="Observation abstraction the option carries (Kitchen: held-object).",
)
@click.option(
    "--force",
    is_flag=True,
    help="Annex a near-duplicate: a new version of it, or with --name a new option.",
)
@click.option(
    "--worlds",
    type=count(1, MAX_WORLDS),
    default=30,
    show_default=True,
    help="Fresh worlds for evaluation.",
)
@click.option(
    "--seed", type=count(0, MAX_SEED), default=0, show_default=True, help="Seed of the evaluation."
)
@click.option("--greedy", is_flag=True, help="Package the policy greedy instead of sampling.")
@db_option
@json_option
def annex_cmd(
    run_id: int,
    name: str | None,
    abstraction: str,
    force: bool,
    worlds: int,
    seed: int,
    greedy: bool,
    db: str | None,
    as_json: bool,
) -> None:
    """Annex RUN's base network: learn initiation/termination from its segments, evaluate,
    check for duplicates, add the option(s) and fit the key - all in one transaction."""
    import optlib
    from optlib.cli._common import open_library
    from optlib.library.store import check_name

    if name is not None:
        check_name(name)  # a bad name fails before the evaluation, not at the final write
    with open_library(db, write=True) as lib:
        report = optlib.annex(
            lib,
            run_id,
            name=name,
            abstraction=abstraction,
            force=force,
            worlds=worlds,
            seed=seed,
            greedy=greedy,
        )
    if as_json:
        emit_json(report)
        return
    rows = [
        {
            "ref": o["ref"],
            "effect": o["effect"],
            "segments": o["support"],
            "success_train": o["success_training_starts"],
            "success_random": o["success_random_starts"],
            "closest": (o["closest"][0]["ref"] if o["closest"] else ""),
            "key": "fitted" if o["key"].get("fitted") else "-",
        }
        for o in report["options"]
    ]
    click.echo(f"annexed run {run_id} ({report['env']}/{report['task']}):")
    emit_table(rows)
    for o in report["options"]:
        click.echo(f"  {o['ref']}: start when {o['initiation']}; stop when {o['termination']}")
    for line in report.get("skipped", []):
        click.echo(f"  skipped: {line}")


def register(cli: click.Group) -> None:
    cli.add_command(annex_cmd)
