"""``optlib stream STREAM.toml``: a task stream that grows the library; ``stream report DIR``."""

from __future__ import annotations

import os

import click

from optlib.cli._checks import check_out_dir, count
from optlib.cli._common import emit_json, emit_table, json_option, library_file
from optlib.core.errors import RunFailed
from optlib.core.limits import MAX_SEED, MAX_SEEDS, MAX_STEPS, MAX_WORKERS


def stream_db(value: str | None) -> str | None:
    """Seed 0's library: ``--db``, then ``optlib --db``, then ``$OPTLIB_DB``; None (the stream's
    own ``OUT/seed-0.db``) when none is given - a stream does not grow ./optlib.db unasked."""
    if value is not None:  # as db_path: an empty --db '' is kept, and refused when opened
        return value
    ctx = click.get_current_context(silent=True)
    root = ctx.find_root().obj if ctx is not None else None
    if isinstance(root, dict) and root.get("db") is not None:
        return str(root["db"])
    return os.environ.get("OPTLIB_DB") or None


@click.command("stream")
@click.argument("args", nargs=-1, metavar="STREAM.toml | NAME | report DIR")
@click.option("--seeds", type=count(1, MAX_SEEDS), default=1, show_default=True, help="Seeds.")
@click.option(
    "--workers",
    type=count(1, MAX_WORKERS),
    default=1,
    show_default=True,
    help="Seeds run in parallel processes.",
)
@click.option("--out", "out", default=None, help="Output folder (default runs/stream/<name>).")
@click.option("--report", "report_dir", default=None, metavar="DIR", help="Only write the report.")
@click.option(
    "--db",
    "db",
    default=None,
    metavar="PATH",
    help="The first seed's library, grown, never replaced (it must exist: `optlib init` makes "
    "one); default: optlib --db, $OPTLIB_DB, else OUT/seed-<s>.db.",
)
@click.option(
    "--seed-start",
    type=count(0, MAX_SEED),
    default=0,
    show_default=True,
    help="First seed (tuning runs: 100 and up; reported figures: 0-4).",
)
@click.option(
    "--max-steps",
    type=count(1, MAX_STEPS),
    default=None,
    help="Cap every task's steps (a quick look at the loop; its figures are not the stream's).",
)
@click.option(
    "--resume",
    is_flag=True,
    help="Keep the seeds that OUT holds finished results of (OUT/seed-<s>.json, from the same "
    "stream) and run only the others again, e.g. after one seed failed.",
)
@json_option
def stream_cmd(
    args: tuple[str, ...],
    seeds: int,
    workers: int,
    out: str | None,
    report_dir: str | None,
    db: str | None,
    seed_start: int,
    max_steps: int | None,
    resume: bool,
    as_json: bool,
) -> None:
    """Run a task stream (retrieve, train, evaluate, annex, next) and print its table.

    STREAM.toml is a stream file, or NAME a shipped one (craftworld-stream, demo-stream, ...;
    experiments/NAME.toml also finds it outside the checkout). `optlib stream report DIR` (or
    `--report DIR`) rewrites DIR's table and PNG plots from its stream.json. Seeds other than the
    first get OUT/seed-<s>.db; a rerun replaces those only if this stream made them.
    """
    from optlib.core.errors import InvalidInputError
    from optlib.streams import load_stream, run_stream, write_report

    if args and args[0] == "report":
        if len(args) != 2 or report_dir is not None:
            raise InvalidInputError("usage: optlib stream report DIR")
        report_dir = args[1]
    if report_dir is not None:
        if args and args[0] != "report":
            raise InvalidInputError("give a stream file or --report DIR, not both")
        rep = write_report(report_dir)
        if as_json:
            emit_json(rep)
            return
        echo_report(rep)
        return
    if len(args) != 1:
        raise InvalidInputError("usage: optlib stream STREAM.toml [--seeds S] [--out DIR]")
    load_stream(args[0])  # a bad stream file is named first, before its library
    check_out_dir(out)
    lib = stream_db(db)
    if lib is not None:  # the user's library: it must exist and be sound (only init makes one)
        library_file(lib, write=True)
    try:
        doc = run_stream(
            args[0],
            db=lib,
            seeds=seeds,
            out=out,
            quiet=as_json,
            workers=workers,
            max_steps=max_steps,
            seed_start=seed_start,
            resume=resume,
        )
    except RunFailed as exc:
        if as_json and getattr(exc, "doc", None) is not None:
            echo_stream(exc.doc, as_json)  # what finished, and the failures, then exit 1
        raise
    echo_stream(doc, as_json)


def echo_stream(doc: dict, as_json: bool) -> None:
    """A stream: ``{summary, files, results}`` as JSON (and ``failed`` where seeds failed; no
    summary or files where none finished), or its table and files."""
    rep = doc.get("report", {})
    if as_json:
        out = {
            "summary": doc.get("summary"),
            "files": rep.get("files", {}),
            "results": doc["results"],
        }
        if doc.get("failed"):
            out["failed"] = [{"seed": o["seed"], "failed": o["failed"]} for o in doc["failed"]]
        emit_json(out)
    else:
        echo_report(rep)


def echo_report(rep: dict) -> None:
    """A stream report as a table, its retrieval and annexation lines and the files written."""
    from optlib.streams import TABLE_COLUMNS

    emit_table(rep["table"], TABLE_COLUMNS)
    for line in rep.get("retrieval", []):
        click.echo(f"retrieval: {line}")
    for line in rep.get("annex", []):
        click.echo(line)
    click.echo("wrote " + ", ".join(rep["files"].values()))


def register(cli: click.Group) -> None:
    cli.add_command(stream_cmd)
