"""Options and output helpers shared by the command modules."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from typing import Any

import click

from optlib.core.jsonable import to_jsonable

DEFAULT_DB = "optlib.db"


def db_path(value: str | None) -> str:
    """The library file: the subcommand's ``--db``, then ``optlib --db``, then ``OPTLIB_DB``,
    then ``./optlib.db``."""
    if value:
        return value
    ctx = click.get_current_context(silent=True)
    root = ctx.find_root().obj if ctx is not None else None
    if isinstance(root, dict) and root.get("db"):
        return str(root["db"])
    return os.environ.get("OPTLIB_DB") or DEFAULT_DB


def db_option(f: Callable) -> Callable:
    """``--db PATH`` (env ``OPTLIB_DB``, default ``./optlib.db``)."""
    return click.option(
        "--db",
        "db",
        default=None,
        metavar="PATH",
        help="Library file (default: $OPTLIB_DB or ./optlib.db).",
    )(f)


def json_option(f: Callable) -> Callable:
    """``--json``: machine-readable JSON on stdout and nothing else."""
    return click.option("--json", "as_json", is_flag=True, help="Print JSON only.")(f)


def emit_json(obj: Any) -> None:
    click.echo(json.dumps(to_jsonable(obj), indent=2, sort_keys=False, default=str))


def format_table(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None) -> str:
    """Rows as an aligned text table (numbers right-aligned, floats to 3 decimals)."""
    if not rows:
        return "(no rows)"
    columns = list(columns or rows[0].keys())

    def cell(v: Any) -> str:
        if v is None:
            return ""
        if isinstance(v, float):
            return f"{v:.3f}"
        if isinstance(v, (list, tuple)):
            return ",".join(str(x) for x in v)
        return str(v)

    cells = [[cell(r.get(c)) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    numeric = [
        all(isinstance(r.get(c), (int, float)) or r.get(c) is None for r in rows) for c in columns
    ]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)).rstrip()]
    lines.append("  ".join("-" * w for w in widths))
    for row in cells:
        lines.append(
            "  ".join(
                (v.rjust(w) if num else v.ljust(w))
                for v, w, num in zip(row, widths, numeric, strict=True)
            ).rstrip()
        )
    return "\n".join(lines)


def emit_table(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None) -> None:
    click.echo(format_table(rows, columns))
