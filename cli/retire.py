"""``optlib retire``: take an option version out of service, or bring it back (``--undo``).

The version stays in the file (record, weights, lineage, runs); listings, index fits,
retrieval and streams skip it, and the name's ``latest`` moves to its newest version in service
(``optlib.library.retirement``).
"""

from __future__ import annotations

import click

from optlib.cli._common import db_option, echo_safe, emit_json, json_option, open_library


@click.command("retire")
@click.argument("ref")
@click.option("--reason", default="", help="Why (recorded beside it; `optlib ls --retired`).")
@click.option("--undo", is_flag=True, help="Bring REF back into service instead.")
@db_option
@json_option
def retire_cmd(ref: str, reason: str, undo: bool, db: str | None, as_json: bool) -> None:
    """Take the option version REF names out of service (kept in the file; `--undo` brings it
    back). Listings, index fits, retrieval and streams skip it from then on; `latest` of its
    name moves to the newest version still in service."""
    from optlib.core.errors import InvalidInputError
    from optlib.library.retirement import check_reason

    if undo and reason:
        raise InvalidInputError("--reason is for retiring; --undo takes none")
    check_reason(reason)  # a bad reason fails before the file is opened
    with open_library(db, write=True) as lib:
        out = lib.unretire(ref) if undo else lib.retire(ref, reason)
    if as_json:
        emit_json(out)
        return
    verb = "back in service" if undo else "retired"
    name = out["ref"].rpartition("@")[0]
    if out["latest"] == out["ref"] and not undo:
        echo_safe(f"{out['ref']} {verb}; {name} has no version left in service")
    else:
        echo_safe(f"{out['ref']} {verb}; {name}@latest -> {out['latest']}")


def register(cli: click.Group) -> None:
    cli.add_command(retire_cmd)
