"""``optlib stream STREAM.toml``: a task stream that grows the library; ``stream report DIR``."""

from __future__ import annotations

import click

from optlib.cli._common import db_option, emit_json, emit_table, json_option


@click.command("stream")
@click.argument("args", nargs=-1, metavar="STREAM.toml | report DIR")
@click.option("--seeds", type=int, default=1, show_default=True, help="Seeds (0..S-1).")
@click.option(
    "--workers", type=int, default=1, show_default=True, help="Seeds run in parallel processes."
)
@click.option("--out", "out", default=None, help="Output folder (default runs/stream/<name>).")
@click.option("--report", "report_dir", default=None, metavar="DIR", help="Only write the report.")
@db_option
@json_option
def stream_cmd(
    args: tuple[str, ...],
    seeds: int,
    workers: int,
    out: str | None,
    report_dir: str | None,
    db: str | None,
    as_json: bool,
) -> None:
    """Run a task stream (retrieve, train, evaluate, annex, next) and print its table.

    `optlib stream report DIR` (or `--report DIR`) rewrites DIR's table and PNG plots from its
    stream.json. Seed 0 grows the library at --db (default: OUT/seed-0.db); other seeds get
    OUT/seed-<s>.db.
    """
    from optlib.annexation.stream import TABLE_COLUMNS, run_stream, write_report
    from optlib.core.errors import InvalidInputError

    if args and args[0] == "report":
        if len(args) != 2 or report_dir is not None:
            raise InvalidInputError("usage: optlib stream report DIR")
        report_dir = args[1]
    if report_dir is not None:
        if args and args[0] != "report":
            raise InvalidInputError("give a stream file or --report DIR, not both")
        rep = write_report(report_dir)
    else:
        if len(args) != 1:
            raise InvalidInputError("usage: optlib stream STREAM.toml [--seeds S] [--out DIR]")
        doc = run_stream(args[0], db=db, seeds=seeds, out=out, quiet=as_json, workers=workers)
        rep = doc["report"]
        if as_json:
            emit_json({"summary": doc["summary"], "files": rep["files"], "results": doc["results"]})
            return
    if as_json:
        emit_json(rep)
        return
    emit_table(rep["table"], TABLE_COLUMNS)
    for line in rep.get("annex", []):
        click.echo(line)
    click.echo("wrote " + ", ".join(rep["files"].values()))


def register(cli: click.Group) -> None:
    cli.add_command(stream_cmd)
