"""The option store: one SQLite file holding options, their weights, keys, lineage and runs.

In the style of sqlite-utils: ``OptionLibrary.open(path)`` and plain methods that read and write
rows a person can inspect with any SQLite tool (see ``docs/library.md``). Options are addressed
by a *ref*: ``name`` (the version that alias ``latest`` points at), ``name@3`` or ``name@alias``.

Every public write is one transaction (``BEGIN IMMEDIATE``, so two writers queue on the busy
timeout instead of failing), and everything is validated before the first row is written: a
process killed mid-write, or a bad argument, leaves either the whole change or none of it.

:class:`OptionLibrary` is the facade. This module holds opening, the schema and its migration,
transactions, export/import and ``verify``; each other concern is a mixin in its own module:
options, versions, aliases, refs (``options``), weights (``weights``), keys, indexes (``keys``),
runs, artifacts (``runs``), lineage (``lineage``), roles, evaluations (``roles``), retired
versions (``retirement``); records and validation in ``records``, file checks in ``connection``.
"""

from __future__ import annotations

import os
import sqlite3
import urllib.parse
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlite_utils import Database

from optlib.core.errors import InvalidInputError, OptlibError
from optlib.library import tensors as _tensors
from optlib.library.connection import (
    _check_writable,
    _connect,
    _read_only_authorizer,
    _switch_to_wal,
    check_library_path,
    check_lines,
    damage_summary,
    database_error,
    named_rows,
)
from optlib.library.errors import LibraryFileError, ReadOnlyError, SchemaVersionError
from optlib.library.keys import KeysMixin
from optlib.library.lineage import LineageMixin
from optlib.library.options import _FIELD_DEFAULTS, OptionsMixin
from optlib.library.paths import check_text
from optlib.library.records import (
    _OPTION_COLS,
    OptionRecord,
    RunRecord,
    _check_int,
    _loads,
    _record,
    check_name,
    parse_ref,
)

# Re-exported (``X as X``): cli and tests import these from here.
from optlib.library.records import INT64_MAX as INT64_MAX
from optlib.library.records import _check_alias as _check_alias
from optlib.library.records import check_settable_alias as check_settable_alias
from optlib.library.retirement import RetirementMixin
from optlib.library.roles import RolesMixin
from optlib.library.runs import RunsMixin
from optlib.library.schema import APPLICATION_ID, MIGRATION_NAMES, SCHEMA_VERSION, migrations
from optlib.library.weights import WeightsMixin


class OptionLibrary(
    OptionsMixin, WeightsMixin, KeysMixin, RunsMixin, LineageMixin, RolesMixin, RetirementMixin
):
    """A library file. Open it with :meth:`open` (a context manager); close it with :meth:`close`."""

    def __init__(self, conn: sqlite3.Connection, path: Path, *, readonly: bool) -> None:
        self._conn = conn
        self.path = path
        self.readonly = readonly
        self._depth = 0
        self._savepoints = 0
        self.migrated_from: int | None = None
        """The schema version this open migrated the file from (None: no migration ran)."""
        self.created = False
        """Whether this open made the library (a new file, or an empty one initialised)."""
        # sqlite-utils over the same connection (migrations, ad-hoc queries); plugins off, so
        # opening stays fast and nothing outside optlib changes the connection.
        self.db = Database(conn, execute_plugins=False)

    # -- opening ----------------------------------------------------------------------------
    @classmethod
    def open(
        cls,
        path: str | os.PathLike,
        *,
        readonly: bool = False,
        create: bool = True,
        busy_timeout: float = 30.0,
        quick_check: bool = False,
    ) -> OptionLibrary:
        """Open (and with ``create`` create) the library at ``path``, migrating it if older.

        ``readonly=True`` opens the file with SQLite's ``mode=ro`` and ``query_only``, so every
        write fails and nothing is ever written to the file (on a read-only file or folder it
        falls back to ``immutable=1`` when no write-ahead log is pending); ``":memory:"``
        opens a throw-away in-memory library. Without ``create``, a missing or empty file (0
        bytes, or an SQLite file without tables) is refused. ``quick_check=True`` runs
        ``PRAGMA quick_check`` first and refuses a damaged file (write commands use it, so they
        never write into one). Raises :class:`LibraryFileError` for a path that is not a
        regular file, a missing, empty, damaged, non-SQLite or foreign file, and
        :class:`SchemaVersionError` for a file written by a newer optlib (or an older one
        opened read-only).
        """
        if not isinstance(path, (str, os.PathLike)):
            raise LibraryFileError(f"library path must be a path, got {type(path).__name__}")
        raw = check_text(path, "library path", LibraryFileError)
        if raw == ":memory:":  # a throw-away library (tests, dry runs)
            if readonly:
                raise LibraryFileError("an in-memory library cannot be opened read-only")
            lib = cls(
                sqlite3.connect(":memory:", isolation_level=None), Path(":memory:"), readonly=False
            )
            lib._setup(busy_timeout, create=True)
            return lib
        p = Path(raw)
        st = check_library_path(raw, create=create and not readonly)
        if st is not None and not readonly:
            _check_writable(raw)
        uri = f"file:{urllib.parse.quote(os.fsencode(os.path.abspath(raw)))}"
        conn = _connect(raw, uri, readonly=readonly, busy_timeout=busy_timeout)
        try:
            lib = cls(conn, p, readonly=readonly)
            lib._setup(busy_timeout, create=create, quick_check=quick_check)
        except OptlibError:
            conn.close()
            raise
        except sqlite3.Error as exc:
            conn.close()
            raise database_error(p, exc) from None
        return lib

    @classmethod
    def check_openable(cls, path: str | os.PathLike) -> None:
        """Refuse a library path that a later write would fail on, without creating anything.

        An existing file is opened once (so a directory, random bytes, a foreign SQLite file or
        one from a newer optlib fail now, not after training); a missing one needs an existing
        folder; ``":memory:"`` always opens.
        """
        if os.fspath(path) == ":memory:":
            return
        p = Path(path)
        if p.exists():
            # Read-only first: a read-write open would switch a foreign SQLite file to WAL
            # before finding it is not a library. A version error means it is one (older: the
            # write migrates it; newer: the read-write open refuses it too).
            try:
                cls.open(p, readonly=True).close()
            except SchemaVersionError:
                cls.open(p, create=False).close()
        elif not p.parent.is_dir():
            raise LibraryFileError(f"cannot create library {p}: folder {p.parent} does not exist")

    def _setup(self, busy_timeout: float, *, create: bool, quick_check: bool = False) -> None:
        c = self._conn
        c.execute(f"PRAGMA busy_timeout = {int(busy_timeout * 1000)}")
        if quick_check:
            bad = self.quick_check()
            if bad:
                raise LibraryFileError(
                    f"{self.path} is damaged (quick_check: {damage_summary(bad)}); nothing was "
                    f"written: see `optlib check --db {self.path}`"
                )
        c.execute("PRAGMA foreign_keys = ON")
        # A foreign, newer or (without create) empty file is refused before anything is
        # written to it: switching to WAL below already rewrites its header.
        state = self._refuse_unusable(create=create)
        if self.readonly:
            c.execute("PRAGMA query_only = ON")
            # A read-only query must not create or write other files, nor undo query_only.
            c.set_authorizer(_read_only_authorizer)
        elif str(self.path) != ":memory:":
            mode = _switch_to_wal(c, busy_timeout)
            if mode.lower() != "wal":
                raise LibraryFileError(f"cannot switch {self.path} to WAL mode (got {mode})")
            # NORMAL is safe in WAL: a killed process never corrupts; only power loss may drop
            # the last commits.
            c.execute("PRAGMA synchronous = NORMAL")
        self._migrate(state)

    def _schema_state(self) -> tuple[int, int, int, list[str]]:
        c = self._conn
        app_id = c.execute("PRAGMA application_id").fetchone()[0]
        user_version = c.execute("PRAGMA user_version").fetchone()[0]
        tables = {r[0] for r in c.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        applied: list[str] = []
        if "migrations" in tables:
            try:
                applied = [
                    r[0]
                    for r in c.execute(
                        "SELECT name FROM migrations WHERE migration_set = ? ORDER BY rowid",
                        (migrations.name,),
                    )
                ]
            except sqlite3.OperationalError:  # a foreign file's own "migrations" table
                applied = []
        return app_id, user_version, len(tables), applied

    def _check_schema(
        self, app_id: int, user_version: int, n_tables: int, applied: list[str]
    ) -> None:
        p = self.path
        if app_id not in (0, APPLICATION_ID) or (app_id == 0 and n_tables and not applied):
            raise LibraryFileError(f"{p} is an SQLite file but not an optlib library")
        unknown = [m for m in applied if m not in MIGRATION_NAMES]
        if user_version > SCHEMA_VERSION or unknown:
            what = (
                f"schema version {user_version}, newer than this optlib supports ({SCHEMA_VERSION})"
                if user_version > SCHEMA_VERSION
                else f"migration {unknown[0]!r}, which this optlib does not know"
            )
            raise SchemaVersionError(f"{p} has {what}; upgrade optlib to open it")
        if n_tables and applied != list(MIGRATION_NAMES[: len(applied)]):
            raise LibraryFileError(
                f"{p} records migrations {applied}, not a prefix of this optlib's "
                f"{list(MIGRATION_NAMES)} (the file was edited outside optlib)"
            )

    @staticmethod
    def _current(state: tuple[int, int, int, list[str]]) -> bool:
        return state[1] == SCHEMA_VERSION and len(state[3]) == SCHEMA_VERSION

    def _refuse_unusable(self, *, create: bool) -> tuple[int, int, int, list[str]]:
        state = self._schema_state()
        self._check_schema(*state)
        if self._current(state):
            return state
        fresh = state[2] == 0
        if fresh and (self.readonly or not create):
            raise LibraryFileError(
                f"{self.path} is an SQLite file without tables, not an optlib library "
                "(create one with `optlib init`)"
            )
        if self.readonly:
            raise SchemaVersionError(
                f"library schema v{state[1] or len(state[3])} of {self.path} is older than this optlib's "
                f"v{SCHEMA_VERSION}: run `optlib migrate --db {self.path}` (commands that write "
                "migrate it too)"
            )
        return state

    def _migrate(self, state: tuple[int, int, int, list[str]]) -> None:
        if self._current(state):
            return
        # IMMEDIATE: two processes opening a fresh file at once migrate it exactly once.
        with self.transaction():
            state = self._schema_state()
            self._check_schema(*state)
            if state[2] and len(state[3]) < SCHEMA_VERSION:
                self.migrated_from = state[1] or len(state[3])
            self.created = state[2] == 0
            migrations.apply(self.db)
            self._conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            self._conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")

    def quick_check(self) -> list[str]:
        """``PRAGMA quick_check``: one line per problem (empty for a sound file).

        A file too damaged for the check to run gives the SQLite error as its one problem.
        """
        try:
            return check_lines([r[0] for r in self.conn.execute("PRAGMA quick_check")])
        except sqlite3.DatabaseError as exc:
            return [" ".join(str(exc).split())]

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None  # type: ignore[assignment]

    def __enter__(self) -> OptionLibrary:
        return self

    def __exit__(self, exc_type: type | None, exc: BaseException | None, tb: object) -> None:
        self.close()
        # A damaged page, a read-only or full disk, a lock held too long: one OptlibError line
        # naming the file, not an sqlite3 traceback.
        if type(exc) in (sqlite3.DatabaseError, sqlite3.OperationalError):
            raise database_error(self.path, exc) from exc  # type: ignore[arg-type]

    def __repr__(self) -> str:
        return f"<OptionLibrary {self.path}{' (read-only)' if self.readonly else ''}>"

    @property
    def conn(self) -> sqlite3.Connection:
        """The underlying sqlite3 connection (for reading; write through the methods)."""
        if self._conn is None:
            raise InvalidInputError(f"library {self.path} is closed")
        return self._conn

    @property
    def schema_version(self) -> int:
        return self.conn.execute("PRAGMA user_version").fetchone()[0]

    def applied_migrations(self) -> list[dict[str, str]]:
        """The migrations recorded in the file, in the order they ran."""
        return [{"name": m.name, "applied_at": m.applied_at} for m in migrations.applied(self.db)]

    def integrity_check(self) -> str:
        """``PRAGMA integrity_check`` (``"ok"`` for a sound file)."""
        return "\n".join(r[0] for r in self.conn.execute("PRAGMA integrity_check"))

    # -- transactions -----------------------------------------------------------------------
    @contextmanager
    def transaction(self) -> Iterator[OptionLibrary]:
        """Group writes into one transaction; nested calls join the outer one (as savepoints).

        The outermost call takes the write lock at once (``BEGIN IMMEDIATE``) and waits up to
        the busy timeout for another writer; on any exception everything inside is rolled back.
        """
        conn = self.conn
        if self.readonly:
            raise ReadOnlyError(f"library {self.path} is open read-only; writes are not allowed")
        if self._depth == 0:
            try:
                conn.execute("BEGIN IMMEDIATE")
            except sqlite3.OperationalError as exc:
                raise LibraryFileError(f"cannot write to library {self.path}: {exc}") from None
            self._depth = 1
            try:
                yield self
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise
            else:
                try:
                    conn.execute("COMMIT")
                except sqlite3.Error as exc:
                    if conn.in_transaction:
                        conn.execute("ROLLBACK")
                    raise LibraryFileError(f"cannot commit to library {self.path}: {exc}") from None
            finally:
                self._depth = 0
        else:
            self._savepoints += 1
            sp = f"optlib_sp_{self._savepoints}"
            conn.execute(f"SAVEPOINT {sp}")
            self._depth += 1
            try:
                yield self
            except BaseException:
                if conn.in_transaction:
                    conn.execute(f"ROLLBACK TO {sp}")
                    conn.execute(f"RELEASE {sp}")
                raise
            else:
                conn.execute(f"RELEASE {sp}")
            finally:
                self._depth -= 1

    # -- export / import ------------------------------------------------------------------------
    def export(self, ref: str, file: str | os.PathLike | Any) -> None:
        """Write the option ``ref`` names (record, lineage, verified weights) as one zip file."""
        from optlib.library.transfer import write_export

        rec = self.get(ref)
        weights = None
        info = self.weights_info(rec.ref)
        if info is not None:
            data = self.conn.execute(
                "SELECT CAST(data AS BLOB) FROM weights WHERE option_id = ?", (rec.id,)
            ).fetchone()[0]
            # Verify before exporting: never spread a corrupt blob.
            _tensors.decode(data, info["sha256"], info["tensors"], what=f"weights of {rec.ref}")
            weights = (bytes(data), info["sha256"], info["tensors"])
        lin = self._lineage_row(rec.id)
        write_export(file, rec, lin, weights)

    def import_(self, file: str | os.PathLike | Any) -> OptionRecord:
        """Add the option of an export file (verified first) in one transaction.

        It keeps its version number if that is newer than every version here (e.g. the name is
        new); otherwise it becomes the next version. Lineage parents are kept as written.
        """
        from optlib.library.transfer import read_export

        exp = read_export(file)
        opt, lin = exp["option"], dict(exp["lineage"])
        source_run = lin.pop("run_id", None)
        if source_run is not None:
            lin["source_run_id"] = source_run  # run ids belong to the exporting library
        lin["imported_from"] = {
            "ref": f"{opt['name']}@{opt['version']}",
            "created_at": opt.get("created_at"),
            "sha256": exp["sha256"],
        }
        fields = {k: opt[k] for k in ("env", "kind", *_FIELD_DEFAULTS) if k in opt}
        return self._insert_option(
            opt["name"],
            fields,
            encoded_weights=exp["weights"],
            lineage=lin,
            version=_check_int("version in export", opt.get("version"), minimum=1),
            resolve_parents=False,
        )

    # -- tables -----------------------------------------------------------------------------
    def table_counts(self) -> dict[str, int]:
        """Rows per table (for ``optlib ls``/status)."""
        tables = "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'"
        names = [r[0] for r in self.conn.execute(tables + " ORDER BY name")]
        return {n: self.conn.execute(f'SELECT COUNT(*) FROM "{n}"').fetchone()[0] for n in names}

    def verify(self) -> list[str]:
        """Check the whole file; return one line per problem (empty when all is sound).

        Runs ``PRAGMA integrity_check`` and ``foreign_key_check``, reads every option row, and
        verifies every stored blob (option weights, index weights, run artifacts) against its
        sha256 and manifest, and that it holds no NaN or inf, as every key vector. A part too damaged to read is
        reported as a problem (the SQLite error), never raised.
        """
        from optlib.core.progress import progress

        conn = self.conn
        problems: list[str] = []

        def step(what: str, fn: Any) -> Any:
            try:
                return fn()
            except sqlite3.DatabaseError as exc:
                problems.append(f"{what}: {exc} (the file is damaged)")
            except OptlibError as exc:
                problems.append(str(exc))
            return None

        lines = step("integrity_check", self.integrity_check)
        if lines is not None:
            problems += [f"integrity_check: {r}" for r in check_lines([lines])]
        fks = step("foreign_key_check", lambda: conn.execute("PRAGMA foreign_key_check").fetchall())
        problems += [
            f"foreign key: {t} row {rowid} -> {parent}" for t, rowid, parent, _ in fks or []
        ]
        step(
            "options",
            lambda: [_record(r) for r in named_rows(conn, f"SELECT {_OPTION_COLS} FROM options")],
        )
        no_weights = (
            "SELECT name || '@' || version FROM options o WHERE kind = 'neural' AND NOT "
            "EXISTS (SELECT 1 FROM weights w WHERE w.option_id = o.id) ORDER BY id"
        )
        # a neural option is its network: without weights it can never be loaded or run
        problems += [
            f"option {ref} is kind 'neural' but has no weights (it cannot be loaded)"
            for (ref,) in step("neural weights", lambda: conn.execute(no_weights).fetchall()) or []
        ]
        blob_lists = (
            (
                "weights",
                "SELECT 'weights of ' || o.name || '@' || o.version, w.option_id FROM weights w "
                "JOIN options o ON o.id = w.option_id ORDER BY o.id",
                "SELECT tensors, sha256, CAST(data AS BLOB) AS data FROM weights "
                "WHERE option_id = ?",
            ),
            (
                "indexes",
                "SELECT 'weights of index ' || quote(name), name FROM indexes "
                "WHERE data IS NOT NULL ORDER BY name",
                "SELECT tensors, sha256, CAST(data AS BLOB) AS data FROM indexes WHERE name = ?",
            ),
            (
                "run_artifacts",
                "SELECT 'artifact ' || quote(name) || ' of run ' || run_id, rowid "
                "FROM run_artifacts ORDER BY run_id, name",
                "SELECT tensors, sha256, CAST(data AS BLOB) AS data FROM run_artifacts "
                "WHERE rowid = ?",
            ),
        )
        blobs: list[tuple[str, str, Any]] = []
        for table, list_sql, sql in blob_lists:
            rows = step(table, lambda q=list_sql: conn.execute(q).fetchall())
            blobs += [(what, sql, key) for what, key in rows or []]
        for what, sql, key in progress(blobs, desc="verify"):

            def one(what: str = what, sql: str = sql, key: Any = key) -> None:
                row = named_rows(conn, sql, (key,)).fetchone()
                manifest = _loads(f"{what}: manifest", row["tensors"])
                _tensors.decode(row["data"], row["sha256"], manifest, what=what)

            step(what, one)
        problems += step("keys", self._unfinite_keys) or []
        return problems


__all__ = ["OptionLibrary", "OptionRecord", "RunRecord", "check_name", "parse_ref"]
