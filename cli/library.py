"""Inspection commands of the option store: ``init``, ``migrate``, ``ls``, ``show``, ``alias``,
``export``, ``import``, ``query``, ``check``, and the benchmark ``bench library`` (``lineage``
and ``retire`` have modules of their own).

Every command takes ``--db PATH`` (env ``OPTLIB_DB``, default ``./optlib.db``) and opens it
through :func:`optlib.cli._common.open_library`: only ``init`` creates a file, the others refuse
a missing one; the commands that only read (``ls``, ``show``, ``export``,
``query``, ``check``) open it read-only and never write; the others refuse a damaged file.
"""

from __future__ import annotations

import json
import math
import os
import re
import sqlite3
import time
from typing import Any

import click

from optlib.cli._common import (
    db_option,
    echo_safe,
    emit_json,
    emit_table,
    json_option,
    open_library,
    retired_text,
    safe_text,
)
from optlib.core.errors import IntegrityError, InvalidInputError
from optlib.core.names import fold
from optlib.envs.builtins import builtin_specs
from optlib.envs.catalog import families
from optlib.library import OptionLibrary

QUERY_TIMEOUT_S = 10.0
"""Default time limit of ``optlib query`` (``--timeout``)."""
QUERY_MAX_TIMEOUT_S = 24 * 3600.0
QUERY_MAX_ROWS = 10_000
"""Default row cap of ``optlib query`` (``--max-rows``)."""
QUERY_MAX_ROWS_LIMIT = 10_000_000
QUERY_MAX_VALUE_BYTES = 256 * 2**20
"""Largest single value (string or blob) ``optlib query`` builds (SQLite's LIMIT_LENGTH)."""


def _open(db: str | None, *, readonly: bool = False) -> OptionLibrary:
    return open_library(db, write=not readonly)


def _row(rec: Any, lib: OptionLibrary) -> dict[str, Any]:
    info = lib.weights_info(rec.ref)
    return {
        "ref": rec.ref,
        "env": rec.env,
        "kind": rec.kind,
        "abstraction": rec.abstraction,
        "weights": "-" if info is None else f"{info['nbytes']}B",
        "tags": list(rec.tags),
        "description": rec.description,
    }


def _env_filter(env: str | None, lib: OptionLibrary) -> str | None:
    """``--env`` as an env family (catalog spelling, any case), or an env the library holds;
    anything else is an error listing the known ones."""
    if env is None:
        return None
    known_families = families()
    key = fold(env)
    if key in known_families:
        return key
    held = sorted(
        {r[0] for r in lib.conn.execute("SELECT DISTINCT env FROM options")} - set(known_families)
    )
    if env in held:
        return env
    known = ", ".join([*known_families, *held])
    raise InvalidInputError(f"unknown env {safe_text(repr(env)[:80])} (known: {known})")


@click.command("init")
@db_option(create=True)
@json_option
def init_cmd(db: str | None, as_json: bool) -> None:
    """Create the library file (if needed) and register the pre-encoded options."""
    from optlib import init_record, register_builtins

    specs = builtin_specs()  # first: a family that cannot list its options leaves no file
    with open_library(db, write=True, create=True) as lib:
        out = init_record(lib, register_builtins(lib, specs))
        created, added, counts = out["created"], out["added"], out["options_by_env"]
    if as_json:
        emit_json(out)
        return
    verb = "created" if created else "opened"
    envs = ", ".join(f"{e}: {n}" for e, n in counts.items()) or "none"
    echo_safe(
        f"{verb} {out['db']} (schema {out['schema_version']}); added {added} pre-encoded options"
    )
    echo_safe(f"options by env: {envs}")


@click.command("migrate")
@db_option
@json_option
def migrate_cmd(db: str | None, as_json: bool) -> None:
    """Bring a library of an older schema up to this optlib's (commands that write do it too)."""
    from optlib.library import SCHEMA_VERSION

    with open_library(db, write=True, announce=False) as lib:
        out = {"db": str(lib.path), "from": lib.migrated_from, "schema_version": SCHEMA_VERSION}
    if as_json:
        emit_json(out)
    elif out["from"] is None:
        echo_safe(f"{out['db']} is at schema v{SCHEMA_VERSION}: nothing to migrate")
    else:
        echo_safe(f"migrated {out['db']} from schema v{out['from']} to v{SCHEMA_VERSION}")


@click.command("ls")
@click.option(
    "--env",
    default=None,
    help=f"Only options of this env family ({', '.join(families())}, or one the library holds).",
)
@click.option("--kind", default=None, help="Only teleport, scripted or neural options.")
@click.option("--tag", default=None, help="Only options carrying this tag.")
@click.option("--all", "all_versions", is_flag=True, help="Every version, retired ones too.")
@click.option("--retired", "only_retired", is_flag=True, help="Only retired versions (why, when).")
@db_option
@json_option
def ls_cmd(
    env: str | None,
    kind: str | None,
    tag: str | None,
    all_versions: bool,
    only_retired: bool,
    db: str | None,
    as_json: bool,
) -> None:
    """List options in service (the latest version of each name by default)."""
    every = all_versions or only_retired
    with _open(db, readonly=True) as lib:
        env = _env_filter(env, lib)
        recs = lib.find(env=env, kind=kind, tag=tag, all_versions=every, include_retired=every)
        retired = lib.retirements()
        recs = [r for r in recs if r.ref in retired] if only_retired else recs
        if as_json:
            info = lib.weights_info
            emit_json(
                [
                    {**r.to_dict(), "weights": info(r.ref), "retired": retired.get(r.ref)}
                    for r in recs
                ]
            )
            return
        rows = [_row(r, lib) for r in recs]
        if any(r.ref in retired for r in recs):  # why and when, beside each retired version
            for row, r in zip(rows, recs, strict=True):
                row["retired"] = retired_text(retired.get(r.ref))
        emit_table(rows)


@click.command("show")
@click.argument("ref")
@db_option
@json_option
def show_cmd(ref: str, db: str | None, as_json: bool) -> None:
    """Show one option: its record, aliases, role, recorded success, weights, lineage and
    whether it is retired."""
    with _open(db, readonly=True) as lib:
        rec = lib.get(ref)
        out = rec.to_dict()
        out["aliases"] = [a["alias"] for a in lib.aliases(rec.ref)]
        out["weights"] = lib.weights_info(rec.ref)
        out["lineage"] = lib.lineage_record(rec.ref)  # its own: the tree is `optlib lineage`
        out["retired"] = lib.retirements([rec.ref]).get(rec.ref)
        # what retrieval reads: one option per role, the most reliable one (retrieval.md)
        out["role"] = lib.role_records([rec.ref])[rec.ref]
        out["success"] = lib.success([rec.ref])[rec.ref]
    if as_json:
        emit_json(out)
        return
    for key in ("ref", "env", "kind", "description", "abstraction", "created_at"):
        echo_safe(f"{key:<19} {out[key]}")
    echo_safe(f"{'aliases':<19} {', '.join(out['aliases']) or '-'}")
    role, success = out["role"], out["success"]
    whence = (
        role["source"]
        if role["from"] in (None, rec.ref)
        else f"{role['source']}, of {role['from']}"
    )
    echo_safe(f"{'role':<19} {role['role']} ({whence})")
    echo_safe(f"{'success':<19} {'-' if success is None else f'{success:.3f}'}")
    echo_safe(f"{'tags':<19} {', '.join(out['tags']) or '-'}")
    # json.dumps escapes control characters itself (as \u001b)
    for key in ("abstraction_params", "action_space", "initiation", "termination", "metadata"):
        echo_safe(f"{key:<19} {json.dumps(out[key], sort_keys=True)}")
    w = out["weights"]
    if w is None:
        echo_safe(f"{'weights':<19} -")
    else:
        shapes = ", ".join(
            f"{n}: {t.get('dtype')}{t.get('shape')}"
            for n, t in w["tensors"].items()
            if isinstance(t, dict)
        )
        echo_safe(
            f"{'weights':<19} {w['nbytes']} bytes, sha256 {str(w['sha256'])[:16]}  ({shapes})"
        )
    echo_safe(f"{'lineage':<19} {json.dumps(out['lineage'], sort_keys=True)}")
    echo_safe(f"{'retired':<19} {retired_text(out['retired'])}")


@click.command("alias")
@click.argument("ref")
@click.argument("name")
@db_option
@json_option
def alias_cmd(ref: str, name: str, db: str | None, as_json: bool) -> None:
    """Point alias NAME of the option at the version REF names.

    The alias latest is optlib's own (each new version moves it) and cannot be set by hand."""
    from optlib.library.store import check_settable_alias

    check_settable_alias(name)  # a bad or managed alias fails before the file is opened
    with _open(db) as lib:
        target = lib.get(ref)
        lib.set_alias(target.ref, name)
    if as_json:
        emit_json({"alias": f"{target.name}@{name}", "ref": target.ref})
        return
    echo_safe(f"{target.name}@{name} -> {target.ref}")


@click.command("export")
@click.argument("ref")
@click.argument("file")
@click.option("--force", is_flag=True, help="Replace FILE if it exists (a regular file only).")
@db_option
@json_option
def export_cmd(ref: str, file: str, force: bool, db: str | None, as_json: bool) -> None:
    """Write one option (record, lineage, weights) to a portable, checksummed FILE.

    FILE must be a new name or, with --force, a regular file: it is written to a temporary
    file next to it, synced to disk and renamed over it (a device, FIFO or link is refused).
    """
    from optlib.library.transfer import check_export_target

    check_export_target(file, force=force)
    with _open(db, readonly=True) as lib:
        rec = lib.get(ref)
        lib.export(rec.ref, file)
    size = os.stat(file).st_size
    if as_json:
        emit_json({"ref": rec.ref, "file": file, "bytes": size})
        return
    echo_safe(f"exported {rec.ref} to {file} ({size} bytes)")


@click.command("import")
@click.argument("file")
@db_option
@json_option
def import_cmd(file: str, db: str | None, as_json: bool) -> None:
    """Add the option in an export FILE (verified first) as a new version."""
    import optlib

    optlib.check_export(file)  # a bad file fails before the library is opened (and migrated)
    with _open(db) as lib:
        rec = lib.import_(file).to_dict()
    if as_json:
        emit_json(rec)
        return
    echo_safe(f"imported {file} as {rec['ref']}")


def _cell(value: Any) -> Any:
    if isinstance(value, (bytes, bytearray, memoryview)):
        return f"<blob {len(value)} bytes>"
    return value


def _timeout(ctx: click.Context, param: click.Parameter, value: float) -> float:
    if not (math.isfinite(value) and 0 < value <= QUERY_MAX_TIMEOUT_S):
        raise click.BadParameter(
            f"{value!r} is not a number of seconds in (0, {QUERY_MAX_TIMEOUT_S:g}]", ctx, param
        )
    return value


@click.command("query")
@click.argument("sql")
@click.option(
    "--timeout",
    type=float,
    default=QUERY_TIMEOUT_S,
    show_default=True,
    metavar="SECONDS",
    callback=_timeout,
    help="Stop the query after this long (one-line error).",
)
@click.option(
    "--max-rows",
    "max_rows",
    type=click.IntRange(1, QUERY_MAX_ROWS_LIMIT),
    default=QUERY_MAX_ROWS,
    show_default=True,
    help="Refuse a result of more rows (add LIMIT, or raise this).",
)
@db_option
@json_option
def query_cmd(sql: str, timeout: float, max_rows: int, db: str | None, as_json: bool) -> None:
    """Run one read-only SQL statement on the library (any write fails), within a time limit
    and a row cap. A column name given twice is shown as NAME, NAME:2, ..."""
    if not re.sub(r"--[^\n]*|/\*.*?(\*/|$)", " ", sql, flags=re.S).strip(" \t\r\n;"):
        # nothing but blanks, comments and semicolons (";" ran as nothing and said "no rows")
        raise InvalidInputError("the query is empty (give one SQL statement)")
    from optlib.library.connection import _read_only_authorizer, query_authorizer

    with _open(db, readonly=True) as lib:
        conn = lib.conn
        refused: list[str] = []
        conn.set_authorizer(query_authorizer(refused))
        deadline = time.monotonic() + timeout
        conn.set_progress_handler(lambda: int(time.monotonic() > deadline), 10_000)
        if hasattr(conn, "setlimit"):
            conn.setlimit(sqlite3.SQLITE_LIMIT_LENGTH, QUERY_MAX_VALUE_BYTES)
        try:
            cur = conn.execute(sql)
            cols = _unique([d[0] for d in cur.description] if cur.description else [])
            fetched = cur.fetchmany(max_rows + 1)
        except (sqlite3.Error, sqlite3.Warning) as exc:
            msg = str(exc).replace("\n", " ")
            if refused:
                raise InvalidInputError(
                    f"query refused: {safe_text(sql.split()[0].upper()[:20])} is transaction control (optlib query runs "
                    "one read-only statement)"
                ) from None
            if "interrupted" in msg and time.monotonic() > deadline:
                raise InvalidInputError(
                    f"query stopped at the time limit of {timeout:g} s "
                    "(raise it with --timeout SECONDS)"
                ) from None
            if any(w in msg for w in ("readonly", "query_only", "not authorized", "authorization")):
                msg += " (optlib query is read-only)"
            if any(w in msg for w in ("malformed", "not a database", "disk I/O")):  # damage
                from optlib.library.store import database_error

                raise database_error(lib.path, exc) from None
            raise InvalidInputError(f"query failed: {msg}") from None
        finally:
            conn.set_progress_handler(None, 0)
            conn.set_authorizer(_read_only_authorizer)
        if len(fetched) > max_rows:
            raise InvalidInputError(
                f"query returns more than {max_rows} rows (add LIMIT, or raise --max-rows)"
            )
        rows = [dict(zip(cols, (_cell(v) for v in r), strict=True)) for r in fetched]
    if as_json:
        emit_json(rows)
        return
    emit_table(rows, cols or None)


def _unique(cols: list[str]) -> list[str]:
    """Column names a row can be keyed by: a name given twice (``SELECT 1 AS a, 2 AS a``, or
    ``*`` over a join) gets ``:2``, ``:3``... (before: one value shown twice, one lost)."""
    out: list[str] = []
    for c in cols:
        name, k = c, 1
        while name in out:
            k += 1
            name = f"{c}:{k}"
        out.append(name)
    return out


@click.command("check")
@db_option
@json_option
def check_cmd(db: str | None, as_json: bool) -> None:
    """Verify the file (read-only): SQLite integrity, foreign keys, every option row, every
    blob's checksum, shapes and values and every key vector (no NaN or inf); exit 2 naming the
    first problem."""
    from optlib.adaptation.option_metadata import check_record_metadata
    from optlib.library.errors import LibraryFileError

    try:
        lib = _open(db, readonly=True)
    except LibraryFileError as exc:
        if "damaged" not in str(exc):
            raise
        # the damage is the report (without the hint to run this very command)
        raise IntegrityError(str(exc).split(": run `optlib check")[0]) from None
    with lib:
        problems = lib.verify()
        if not problems:  # the rows are sound: what a load of each neural option reads
            for rec in lib.find(kind="neural", all_versions=True, include_retired=True):
                try:
                    check_record_metadata(rec.to_dict(), rec.ref)
                except IntegrityError as exc:
                    problems.append(str(exc))
        try:
            counts = lib.table_counts()
        except sqlite3.DatabaseError as exc:
            counts = {}
            if not problems:
                problems.append(f"table counts: {exc} (the file is damaged)")
    if as_json:
        emit_json({"ok": not problems, "problems": problems, "rows": counts})
    elif not problems:
        click.echo(
            f"ok: {counts.get('options', 0)} options, {counts.get('weights', 0)} weight blobs verified"
        )
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise IntegrityError(f"{lib.path}: {problems[0]}{more}")


@click.command("library")
@click.option(
    "--options", "n_options", default=100_000, show_default=True, type=click.IntRange(1, 10**7)
)
@click.option("--dim", default=64, show_default=True, type=click.IntRange(1, 4096))
@click.option(
    "--batch",
    default=1000,
    show_default=True,
    type=click.IntRange(1, 10**7),
    help="Adds per transaction.",
)
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, 2**32 - 1))
@json_option
def bench_library_cmd(n_options: int, dim: int, batch: int, seed: int, as_json: bool) -> None:
    """Store speed: insert rate, open time, load-all-keys time, get latency (p50/p99)."""
    from optlib.library.bench import bench_library

    out = bench_library(n_options, dim, batch=batch, seed=seed)
    if as_json:
        emit_json(out)
        return
    emit_table([{"metric": k, "value": v} for k, v in out.items() if not isinstance(v, dict)])


def register(cli: click.Group) -> None:
    from optlib.cli.bench import bench

    commands = (init_cmd, migrate_cmd, ls_cmd, show_cmd, alias_cmd, export_cmd)
    for cmd in (*commands, import_cmd, query_cmd, check_cmd):
        cli.add_command(cmd)
    bench.add_command(bench_library_cmd)
