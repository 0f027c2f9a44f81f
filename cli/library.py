"""Inspection commands of the option store: ``init``, ``ls``, ``show``, ``lineage``, ``alias``,
``export``, ``import``, ``query``, ``check``, and the benchmark ``bench library``.

Every command takes ``--db PATH`` (env ``OPTLIB_DB``, default ``./optlib.db``). Only ``init``
creates a file; the others refuse a missing one. ``query`` opens the file read-only.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

import click

from optlib.cli._common import db_option, db_path, emit_json, emit_table, json_option
from optlib.core.errors import IntegrityError, InvalidInputError
from optlib.envs.builtins import builtin_specs
from optlib.library import OptionLibrary, register_options


def _open(db: str | None, *, readonly: bool = False) -> OptionLibrary:
    return OptionLibrary.open(db_path(db), readonly=readonly, create=False)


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


@click.command("init")
@db_option
@json_option
def init_cmd(db: str | None, as_json: bool) -> None:
    """Create the library file (if needed) and register the pre-encoded options."""
    path = Path(db_path(db))
    created = not path.exists()
    with OptionLibrary.open(path) as lib:
        added = register_options(lib, builtin_specs())
        counts = {e: len(lib.find(env=e)) for e in sorted({r.env for r in lib.find()})}
        out = {
            "db": str(path),
            "created": created,
            "schema_version": lib.schema_version,
            "added": added,
            "options_by_env": counts,
        }
    if as_json:
        emit_json(out)
        return
    verb = "created" if created else "opened"
    envs = ", ".join(f"{e}: {n}" for e, n in counts.items()) or "none"
    click.echo(f"{verb} {path} (schema {out['schema_version']}); added {added} pre-encoded options")
    click.echo(f"options by env: {envs}")


@click.command("ls")
@click.option("--env", default=None, help="Only options of this env family.")
@click.option("--kind", default=None, help="Only teleport, scripted or neural options.")
@click.option("--tag", default=None, help="Only options carrying this tag.")
@click.option("--all", "all_versions", is_flag=True, help="Every version, not just latest.")
@db_option
@json_option
def ls_cmd(
    env: str | None,
    kind: str | None,
    tag: str | None,
    all_versions: bool,
    db: str | None,
    as_json: bool,
) -> None:
    """List options (the latest version of each name by default)."""
    with _open(db) as lib:
        recs = lib.find(env=env, kind=kind, tag=tag, all_versions=all_versions)
        if as_json:
            out = []
            for r in recs:
                d = r.to_dict()
                d["weights"] = lib.weights_info(r.ref)
                out.append(d)
            emit_json(out)
            return
        emit_table([_row(r, lib) for r in recs])


@click.command("show")
@click.argument("ref")
@db_option
@json_option
def show_cmd(ref: str, db: str | None, as_json: bool) -> None:
    """Show one option: its record, aliases, weights and lineage."""
    with _open(db) as lib:
        rec = lib.get(ref)
        out = rec.to_dict()
        out["aliases"] = [a["alias"] for a in lib.aliases(rec.ref)]
        out["weights"] = lib.weights_info(rec.ref)
        out["lineage"] = lib.lineage(rec.ref)["lineage"]
    if as_json:
        emit_json(out)
        return
    for key in ("ref", "env", "kind", "description", "abstraction", "created_at"):
        click.echo(f"{key:<19} {out[key]}")
    click.echo(f"{'aliases':<19} {', '.join(out['aliases']) or '-'}")
    click.echo(f"{'tags':<19} {', '.join(out['tags']) or '-'}")
    for key in ("abstraction_params", "action_space", "initiation", "termination", "metadata"):
        click.echo(f"{key:<19} {json.dumps(out[key], sort_keys=True)}")
    w = out["weights"]
    if w is None:
        click.echo(f"{'weights':<19} -")
    else:
        shapes = ", ".join(f"{n}: {t['dtype']}{t['shape']}" for n, t in w["tensors"].items())
        click.echo(f"{'weights':<19} {w['nbytes']} bytes, sha256 {w['sha256'][:16]}  ({shapes})")
    click.echo(f"{'lineage':<19} {json.dumps(out['lineage'], sort_keys=True)}")


def _lineage_lines(node: dict, depth: int = 0) -> list[str]:
    """Parents first: a node's ancestors are printed above it, one indent deeper."""
    lines: list[str] = []
    for parent in node["parents"]:
        lines.extend(_lineage_lines(parent, depth + 1))
    lin = node.get("lineage", {})
    bits = [f"{k}={lin[k]}" for k in ("task", "run_id", "seed", "steps") if lin.get(k) is not None]
    if node.get("missing"):
        bits.append("(not in this library)")
    if lin.get("code_version"):
        bits.append(f"code={lin['code_version']}")
    # ┌─ : the line connects down to the option this parent led to.
    prefix = "   " * (depth - 1) + "┌─ " if depth else ""
    lines.append(f"{prefix}{node['ref']}  {' '.join(bits)}".rstrip())
    return lines


@click.command("lineage")
@click.argument("ref")
@db_option
@json_option
def lineage_cmd(ref: str, db: str | None, as_json: bool) -> None:
    """Show an option's ancestry as a tree, parents first (each above the option it led to)."""
    with _open(db) as lib:
        tree = lib.lineage(ref)
    if as_json:
        emit_json(tree)
        return
    click.echo("\n".join(_lineage_lines(tree)))


@click.command("alias")
@click.argument("ref")
@click.argument("name")
@db_option
@json_option
def alias_cmd(ref: str, name: str, db: str | None, as_json: bool) -> None:
    """Point alias NAME of the option at the version REF names."""
    with _open(db) as lib:
        target = lib.get(ref)
        lib.set_alias(target.ref, name)
    if as_json:
        emit_json({"alias": f"{target.name}@{name}", "ref": target.ref})
        return
    click.echo(f"{target.name}@{name} -> {target.ref}")


@click.command("export")
@click.argument("ref")
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--force", is_flag=True, help="Replace FILE if it exists.")
@db_option
@json_option
def export_cmd(ref: str, file: str, force: bool, db: str | None, as_json: bool) -> None:
    """Write one option (record, lineage, weights) to a portable, checksummed FILE."""
    if Path(file).exists() and not force:
        raise InvalidInputError(f"{file} exists (use --force to replace it)")
    with _open(db) as lib:
        rec = lib.get(ref)
        lib.export(rec.ref, file)
    if as_json:
        emit_json({"ref": rec.ref, "file": file, "bytes": Path(file).stat().st_size})
        return
    click.echo(f"exported {rec.ref} to {file} ({Path(file).stat().st_size} bytes)")


@click.command("import")
@click.argument("file", type=click.Path(dir_okay=False))
@db_option
@json_option
def import_cmd(file: str, db: str | None, as_json: bool) -> None:
    """Add the option in an export FILE (verified first) as a new version."""
    with _open(db) as lib:
        rec = lib.import_(file)
    if as_json:
        emit_json(rec.to_dict())
        return
    click.echo(f"imported {file} as {rec.ref}")


def _cell(value: Any) -> Any:
    if isinstance(value, (bytes, bytearray, memoryview)):
        return f"<blob {len(value)} bytes>"
    return value


@click.command("query")
@click.argument("sql")
@db_option
@json_option
def query_cmd(sql: str, db: str | None, as_json: bool) -> None:
    """Run one read-only SQL statement on the library (any write fails)."""
    with _open(db, readonly=True) as lib:
        try:
            cur = lib.conn.execute(sql)
            cols = [d[0] for d in cur.description] if cur.description else []
            rows = [dict(zip(cols, (_cell(v) for v in r), strict=True)) for r in cur.fetchall()]
        except (sqlite3.Error, sqlite3.Warning) as exc:
            msg = str(exc).replace("\n", " ")
            if any(w in msg for w in ("readonly", "query_only", "not authorized", "authorization")):
                msg += " (optlib query is read-only)"
            raise InvalidInputError(f"query failed: {msg}") from None
    if as_json:
        emit_json(rows)
        return
    emit_table(rows, cols or None)


@click.command("check")
@db_option
@json_option
def check_cmd(db: str | None, as_json: bool) -> None:
    """Verify the file: SQLite integrity, foreign keys, and every blob's checksum and shapes."""
    with _open(db, readonly=True) as lib:
        problems = lib.verify()
        counts = lib.table_counts()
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
@click.option("--options", "n_options", default=100_000, show_default=True, type=click.IntRange(1))
@click.option("--dim", default=64, show_default=True, type=click.IntRange(1))
@click.option(
    "--batch", default=1000, show_default=True, type=click.IntRange(1), help="Adds per transaction."
)
@click.option("--seed", default=0, show_default=True, type=int)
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

    for cmd in (
        init_cmd,
        ls_cmd,
        show_cmd,
        lineage_cmd,
        alias_cmd,
        export_cmd,
        import_cmd,
        query_cmd,
        check_cmd,
    ):
        cli.add_command(cmd)
    bench.add_command(bench_library_cmd)
