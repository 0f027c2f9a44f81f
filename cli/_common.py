"""Options and output helpers shared by the command modules, and the one way a command opens
its library: :func:`open_library`."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import click

from optlib.core.jsonable import to_jsonable
from optlib.core.text import format_table, safe_text

if TYPE_CHECKING:
    from optlib.library import OptionLibrary

DEFAULT_DB = "optlib.db"


def db_path(value: str | None) -> str:
    """The library file: the subcommand's ``--db``, then ``optlib --db``, then ``OPTLIB_DB``,
    then ``./optlib.db``. An empty ``--db ''`` is kept (and refused when opened); an empty
    ``OPTLIB_DB`` counts as unset."""
    if value is not None:
        return value
    ctx = click.get_current_context(silent=True)
    root = ctx.find_root().obj if ctx is not None else None
    if isinstance(root, dict) and root.get("db") is not None:
        return str(root["db"])
    return os.environ.get("OPTLIB_DB") or DEFAULT_DB


def check_db_path(path: str, *, create: bool = False) -> None:
    """Refuse a library path before anything opens it: empty, ``:memory:`` (it would vanish
    with the command), not a regular file (a FIFO would hang the open), too long, a symlink
    loop, or missing (unless ``create``: ``optlib init``)."""
    from optlib.library.errors import LibraryFileError
    from optlib.library.store import check_library_path

    if path == "":
        raise LibraryFileError("the library path is empty (--db '')")
    if path == ":memory:":
        raise LibraryFileError(
            "--db :memory: would be a library that vanishes when the command ends; give a file"
        )
    check_library_path(path, create=create)


def open_library(
    db: str | None, *, write: bool, create: bool = False, announce: bool = True
) -> OptionLibrary:
    """The library of a command (``--db``, ``optlib --db``, ``$OPTLIB_DB``, ``./optlib.db``).

    ``write=False`` opens it read-only (SQLite ``mode=ro``): nothing is ever written, and a
    read-only file works. ``write=True`` refuses a read-only file and a damaged one (``PRAGMA
    quick_check``) before anything is written, and migrates an older schema (saying so on
    stderr unless ``announce=False``). Only ``create=True`` (``optlib init``) makes a new library; otherwise a missing or
    empty file is refused with a hint to run ``optlib init``. Every problem is an
    :class:`~optlib.core.errors.OptlibError` (one line, exit 2).
    """
    from optlib.library import SCHEMA_VERSION, OptionLibrary

    path = db_path(db)
    check_db_path(path, create=create)
    lib = OptionLibrary.open(path, readonly=not write, create=create, quick_check=write)
    if announce and lib.migrated_from is not None:
        click.echo(
            f"optlib: migrated {safe_text(path)} from schema v{lib.migrated_from} "
            f"to v{SCHEMA_VERSION}",
            err=True,
        )
    return lib


def library_file(db: str | None, *, write: bool = True) -> str:
    """The checked path of a command's library, for code that opens it later itself (a
    training run stores its results at the end): opened once now as :func:`open_library`
    would, so a missing, foreign, damaged or read-only file fails before the work starts."""
    open_library(db, write=write).close()
    return db_path(db)


def _db_callback(create: bool) -> Callable:
    def check(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
        # An explicit --db is checked as soon as it is parsed, before a command does any work.
        if value is not None and not ctx.resilient_parsing:
            check_db_path(value, create=create)
        return value

    return check


def db_option(f: Callable | None = None, *, create: bool = False) -> Callable:
    """``--db PATH`` (env ``OPTLIB_DB``, default ``./optlib.db``); ``@db_option(create=True)``
    for the one command that may create the file (``optlib init``)."""

    def deco(fn: Callable) -> Callable:
        return click.option(
            "--db",
            "db",
            default=None,
            metavar="PATH",
            callback=_db_callback(create),
            help="Library file (default: $OPTLIB_DB or ./optlib.db).",
        )(fn)

    return deco if f is None else deco(f)


def json_option(f: Callable) -> Callable:
    """``--json``: machine-readable JSON on stdout and nothing else."""
    return click.option("--json", "as_json", is_flag=True, help="Print JSON only.")(f)


def emit_json(obj: Any, *, indent: int | None = 2) -> None:
    # ensure_ascii (the default): control characters and escapes reach the terminal as \u001b
    click.echo(json.dumps(to_jsonable(obj), indent=indent, sort_keys=False, default=str))


# Characters that change what a terminal shows: C0/C1 controls (ESC starts a terminal escape
# sequence), lone surrogates (undecodable file names), line separators and bidi overrides.
def echo_safe(text: Any) -> None:
    """``click.echo`` of :func:`safe_text` (for lines holding library or user text)."""
    click.echo(safe_text(text))


def emit_table(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None) -> None:
    click.echo(format_table(rows, columns))


def retired_text(retired: dict[str, str] | None) -> str:
    """A retirement (``OptionLibrary.retirements``' value) as a table cell: when, then why."""
    if retired is None:
        return "-"
    return f"{retired['retired_at'][:19]}Z {retired['reason']}".strip()
