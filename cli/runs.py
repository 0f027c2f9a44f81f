"""``optlib runs``: the runs a library holds (training, index fits, annexation, streams' steps),
oldest first, with the options whose lineage names each one: where to find the ``RUN_ID`` that
``optlib annex`` takes, and what a run left in the library.

Read-only (the library is opened with ``write=False``).
"""

from __future__ import annotations

from typing import Any

import click

from optlib.cli._common import db_option, emit_json, emit_table, json_option, open_library

SUCCESS_KEYS = ("eval_success_rate", "final_success_rate")
"""A run's success in the table: its evaluation's, else its training window's."""


def _row(run: Any, annexed: list[str]) -> dict[str, Any]:
    m = run.metrics
    success = next((m[k] for k in SUCCESS_KEYS if isinstance(m.get(k), int | float)), None)
    return {
        "id": run.id,
        "kind": run.kind,
        "env": run.env,
        "task": run.task or "-",
        "seed": "-" if run.seed is None else run.seed,
        "status": run.status,
        "steps": m.get("steps") if isinstance(m.get("steps"), int) else "-",
        "success": "-" if success is None else f"{success:.3f}",
        "created_at": run.created_at[:19],
        "options": ", ".join(annexed) or "-",
    }


@click.command("runs")
@click.option("--kind", default=None, help="Only runs of this kind (train, annex, index-fit, ...).")
@click.option("--env", default=None, help="Only runs on this env.")
@click.option("--task", default=None, help="Only runs of this task.")
@db_option
@json_option
def runs_cmd(
    kind: str | None, env: str | None, task: str | None, db: str | None, as_json: bool
) -> None:
    """List the library's runs, oldest first, with the options each one left (their lineage
    names the run). A kind, env or task that no run has is an error listing those there are."""
    from optlib.core.errors import InvalidInputError
    from optlib.core.text import safe_text

    with open_library(db, write=False) as lib:
        runs = lib.runs()
        annexed = lib.annexed_from()
    for flag, value, field in (
        ("--kind", kind, "kind"),
        ("--env", env, "env"),
        ("--task", task, "task"),
    ):
        if value is None:
            continue
        matched = [r for r in runs if getattr(r, field) == value]
        if not matched:
            have = sorted({str(getattr(r, field)) for r in runs if getattr(r, field) is not None})
            known = ", ".join(have[:20]) + (f" and {len(have) - 20} more" if len(have) > 20 else "")
            raise InvalidInputError(
                f"no run has {flag} {safe_text(repr(value)[:80])} (runs have: {known or 'none'})"
            )
        runs = matched
    if as_json:
        emit_json([{**r.to_dict(), "options": annexed.get(r.id, [])} for r in runs])
        return
    emit_table([_row(r, annexed.get(r.id, [])) for r in runs])


def register(cli: click.Group) -> None:
    cli.add_command(runs_cmd)
