"""The option store: one SQLite file holding options, their weights, keys, lineage, tasks and runs.

In the style of sqlite-utils: ``OptionLibrary.open(path)`` and plain methods that read and write
rows a person can inspect with any SQLite tool (see ``docs/library.md``). Options are addressed
by a *ref*: ``name`` (the version that alias ``latest`` points at), ``name@3`` or ``name@alias``.

Every public write is one transaction (``BEGIN IMMEDIATE``, so two writers queue on the busy
timeout instead of failing), and everything is validated before the first row is written: a
process killed mid-write, or a bad argument, leaves either the whole change or none of it.
"""

from __future__ import annotations

import json
import operator
import os
import re
import sqlite3
import stat
import time
import urllib.parse
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from sqlite_utils import Database

from optlib.core.errors import IntegrityError, InvalidInputError, NotFoundError, OptlibError
from optlib.core.version import code_version
from optlib.library import tensors as _tensors
from optlib.library.errors import LibraryFileError, ReadOnlyError, SchemaVersionError
from optlib.library.paths import check_text, require_regular, stat_path
from optlib.library.schema import (
    APPLICATION_ID,
    MIGRATION_NAMES,
    OPTION_KINDS,
    RUN_STATUSES,
    SCHEMA_VERSION,
    migrations,
)

_SQLITE_HEADER = b"SQLite format 3\x00"
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+:/\-]{0,127}")
_ALIAS_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]{0,63}")
_IDENT_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.:/\-]{0,127}")
_OPTION_COLS = (
    "id, name, version, env, kind, description, abstraction, abstraction_params, "
    "action_space, initiation, termination, tags, metadata, created_at"
)
_LINEAGE_FIELDS = ("parents", "task", "run_id", "seed", "steps", "code_version")
# Above this many refs, resolve them from one scan of the options table instead of one query each.
_BULK_RESOLVE = 64
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
"""The range of an SQLite INTEGER: versions, ids, seeds and steps beyond it are refused."""


@dataclass(frozen=True)
class OptionRecord:
    """One immutable version of an option (a row of ``options``)."""

    id: int
    name: str
    version: int
    env: str
    kind: str
    description: str
    abstraction: str
    abstraction_params: dict
    action_space: dict
    initiation: dict
    termination: dict
    tags: tuple[str, ...]
    metadata: dict
    created_at: str

    def __hash__(self) -> int:  # the dict fields are unhashable; the version is the identity
        return hash((self.id, self.name, self.version))

    @property
    def ref(self) -> str:
        """The exact ref of this version, ``name@version``."""
        return f"{self.name}@{self.version}"

    def to_dict(self) -> dict[str, Any]:
        """The record as plain JSON-able data (with ``ref``)."""
        return {
            "ref": self.ref,
            "id": self.id,
            "name": self.name,
            "version": self.version,
            "env": self.env,
            "kind": self.kind,
            "description": self.description,
            "abstraction": self.abstraction,
            "abstraction_params": self.abstraction_params,
            "action_space": self.action_space,
            "initiation": self.initiation,
            "termination": self.termination,
            "tags": list(self.tags),
            "metadata": self.metadata,
            "created_at": self.created_at,
        }


@dataclass(frozen=True)
class RunRecord:
    """One run (training, index fitting, annexation, a stream step, ...), a row of ``runs``."""

    id: int
    kind: str
    env: str
    task: str | None
    config: dict
    metrics: dict
    seed: int | None
    status: str
    created_at: str
    updated_at: str = ""
    code_version: str = ""
    artifacts: tuple[str, ...] = field(default=())
    """Names of the run's stored artifacts (load one with ``OptionLibrary.run_artifact``)."""

    def __hash__(self) -> int:
        return hash(("run", self.id))

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "env": self.env,
            "task": self.task,
            "config": self.config,
            "metrics": self.metrics,
            "seed": self.seed,
            "status": self.status,
            "created_at": self.created_at,
            "updated_at": self.updated_at,
            "code_version": self.code_version,
            "artifacts": list(self.artifacts),
        }


# -- validation helpers ------------------------------------------------------------------------
def _now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def _dumps(what: str, value: Any, *, mapping: bool = True) -> str:
    """Strict JSON text for a JSON column (no NaN, which SQLite's json functions reject)."""
    if value is None:
        value = {} if mapping else []
    if mapping and not isinstance(value, Mapping):
        raise InvalidInputError(f"{what} must be a dict, got {type(value).__name__}")
    try:
        return json.dumps(value, allow_nan=False, default=_json_default)
    except (TypeError, ValueError, RecursionError) as exc:
        raise InvalidInputError(f"{what} is not valid JSON data: {exc}") from None


def _check_str(what: str, value: Any, regex: re.Pattern | None = None) -> str:
    if not isinstance(value, str) or not value:
        raise InvalidInputError(f"{what} must be a non-empty string, got {value!r}")
    if regex is not None and not regex.fullmatch(value):
        raise InvalidInputError(
            f"invalid {what} {value!r} (letters, digits and _ . - + : / ; no spaces or '@')"
        )
    return value


def check_name(name: Any) -> str:
    """Validate an option name (``[A-Za-z0-9][A-Za-z0-9_.+:/-]*``, at most 128 characters)."""
    return _check_str("option name", name, _NAME_RE)


def _check_alias(alias: Any) -> str:
    if not isinstance(alias, str) or not _ALIAS_RE.fullmatch(alias):
        raise InvalidInputError(
            f"invalid alias {alias!r} (a letter or _ first, then letters, digits, _ . -)"
        )
    return alias


def _check_int(
    what: str, value: Any, *, minimum: int | None = None, maximum: int = INT64_MAX
) -> int | None:
    """An integer (not a bool) within ``[minimum, maximum]`` (default: SQLite's int64 range)."""
    if value is None:
        return None
    if isinstance(value, bool):
        raise InvalidInputError(f"{what} must be an integer, got {value!r}")
    try:
        out = operator.index(value)
    except TypeError:
        raise InvalidInputError(f"{what} must be an integer, got {_short(value)}") from None
    if minimum is not None and out < minimum:
        raise InvalidInputError(f"{what} must be >= {minimum}, got {_short(out)}")
    if out < INT64_MIN or out > maximum:
        raise InvalidInputError(f"{what} is out of range (at most {maximum}), got {_short(out)}")
    return out


def _short(value: Any, limit: int = 40) -> str:
    """``repr(value)`` cut to ``limit`` characters (a 5000-digit number in an error line)."""
    try:
        text = repr(value)
    except ValueError:  # an int beyond Python's str-conversion limit
        return f"<{type(value).__name__} of about {value.bit_length() * 0.30103:.0f} digits>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def parse_ref(ref: Any) -> tuple[str, int | None, str | None]:
    """Split a ref into ``(name, version, alias)``; exactly one of version/alias is set.

    ``"name"`` means ``name@latest``. Raises :class:`InvalidInputError` for a malformed ref.
    """
    if not isinstance(ref, str) or not ref:
        raise InvalidInputError(
            f"malformed option ref {_short(ref, 80)} (use name, name@3 or name@alias)"
        )
    name, sep, tail = ref.partition("@")
    if not _NAME_RE.fullmatch(name) or (sep and not tail):
        raise InvalidInputError(
            f"malformed option ref {_short(ref, 80)} (use name, name@3 or name@alias)"
        )
    if not sep:
        return name, None, "latest"
    if tail.isdigit() and not tail.isascii():
        raise InvalidInputError(
            f"malformed option ref {_short(ref, 80)} (a version is written in ASCII digits 0-9)"
        )
    if tail.isascii() and tail.isdigit():
        version = int(tail) if len(tail) <= 20 else INT64_MAX + 1
        if version < 1:
            raise InvalidInputError(f"malformed option ref {_short(ref, 80)} (versions start at 1)")
        if version > INT64_MAX:
            raise InvalidInputError(
                f"malformed option ref {_short(ref)} (version beyond {INT64_MAX})"
            )
        return name, version, None
    if not _ALIAS_RE.fullmatch(tail):
        raise InvalidInputError(
            f"malformed option ref {_short(ref, 80)} (use name, name@3 or name@alias)"
        )
    return name, None, tail


def _tags(tags: Any) -> list[str]:
    if isinstance(tags, str) or not isinstance(tags, (Sequence, set, frozenset, tuple)):
        raise InvalidInputError(f"tags must be a list of strings, got {tags!r}")
    out: list[str] = []
    for t in tags:
        if not isinstance(t, str) or not t.strip() or t != t.strip():
            raise InvalidInputError(f"invalid tag {t!r} (non-empty, no surrounding spaces)")
        if t not in out:
            out.append(t)
    return out


def _loads(what: str, text: Any, kind: type = dict) -> Any:
    """A JSON column read back; a hand-edited value that is not JSON of ``kind`` is an
    :class:`IntegrityError` naming it (never a traceback)."""
    try:
        value = json.loads(text)
    except (TypeError, ValueError, RecursionError):
        raise IntegrityError(
            f"{what} is not valid JSON (the file was edited outside optlib)"
        ) from None
    if not isinstance(value, kind):
        raise IntegrityError(
            f"{what} is JSON {type(value).__name__}, not {kind.__name__} "
            "(the file was edited outside optlib)"
        )
    return value


def _record(row: Sequence[Any]) -> OptionRecord:
    what = f"option row {row[0]}"
    tags = _loads(f"{what}: tags", row[11], list)
    if not all(isinstance(t, str) for t in tags):
        raise IntegrityError(
            f"{what}: tags are not all strings (the file was edited outside optlib)"
        )
    for i, col in ((1, "name"), (3, "env"), (4, "kind"), (5, "description"), (6, "abstraction")):
        if not isinstance(row[i], str):
            raise IntegrityError(f"{what}: {col} is not text (the file was edited outside optlib)")
    if not isinstance(row[2], int) or isinstance(row[2], bool):
        raise IntegrityError(
            f"{what}: version is not an integer (the file was edited outside optlib)"
        )
    return OptionRecord(
        id=row[0],
        name=row[1],
        version=row[2],
        env=row[3],
        kind=row[4],
        description=row[5],
        abstraction=row[6],
        abstraction_params=_loads(f"{what}: abstraction_params", row[7]),
        action_space=_loads(f"{what}: action_space", row[8]),
        initiation=_loads(f"{what}: initiation", row[9]),
        termination=_loads(f"{what}: termination", row[10]),
        tags=tuple(tags),
        metadata=_loads(f"{what}: metadata", row[12]),
        created_at=row[13],
    )


def _key_vector(index: str, ref: str, vec: Any) -> np.ndarray:
    try:
        arr = np.asarray(vec)
    except (TypeError, ValueError):
        raise InvalidInputError(f"key of {ref} for index {index!r} is not an array") from None
    if arr.ndim != 1 or arr.size == 0 or arr.dtype.kind not in "biuf":
        raise InvalidInputError(
            f"key of {ref} for index {index!r} must be a non-empty 1-D numeric vector, "
            f"got {arr.dtype}{list(arr.shape)}"
        )
    arr = arr.astype("<f4")
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"key of {ref} for index {index!r} contains NaN or inf")
    return arr


# -- the store ---------------------------------------------------------------------------------
class OptionLibrary:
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

    def _setup(self, busy_timeout: float, *, create: bool, quick_check: bool = False) -> None:
        c = self._conn
        c.execute(f"PRAGMA busy_timeout = {int(busy_timeout * 1000)}")
        if quick_check:
            bad = self.quick_check()
            if bad:
                more = f" (and {len(bad) - 1} more problems)" if len(bad) > 1 else ""
                raise LibraryFileError(
                    f"{self.path} is damaged (quick_check: {bad[0]}{more}); nothing was "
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
            raise SchemaVersionError(
                f"{p} has schema version {user_version}, newer than this optlib supports "
                f"({SCHEMA_VERSION}); upgrade optlib to open it"
            )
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
            rows = [" ".join(str(r[0]).split()) for r in self.conn.execute("PRAGMA quick_check")]
        except sqlite3.DatabaseError as exc:
            return [" ".join(str(exc).split())]
        return [r for r in rows if r != "ok"]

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

    # -- refs -------------------------------------------------------------------------------
    def _row(self, ref: str) -> tuple:
        name, version, alias = parse_ref(ref)
        conn = self.conn
        if version is not None:
            row = conn.execute(
                f"SELECT {_OPTION_COLS} FROM options WHERE name = ? AND version = ?",
                (name, version),
            ).fetchone()
        else:
            row = conn.execute(
                f"SELECT {_OPTION_COLS} FROM options WHERE id = "
                "(SELECT option_id FROM aliases WHERE name = ? AND alias = ?)",
                (name, alias),
            ).fetchone()
        if row is None:
            raise self._not_found(ref, name, version, alias)
        return row

    def _not_found(
        self, ref: str, name: str, version: int | None, alias: str | None
    ) -> NotFoundError:
        latest = self.conn.execute(
            "SELECT MAX(version) FROM options WHERE name = ?", (name,)
        ).fetchone()[0]
        if latest is None:
            return NotFoundError(f"unknown option {name!r} (no option of that name in {self.path})")
        if version is not None:
            return NotFoundError(f"option {ref!r} not found: {name} has versions 1..{latest}")
        return NotFoundError(f"option {ref!r} not found: {name} has no alias {alias!r}")

    def resolve(self, ref: str) -> str:
        """The exact ``name@version`` a ref points at."""
        row = self._row(ref)
        return f"{row[1]}@{row[2]}"

    def _resolve_ids(self, refs: Sequence[str]) -> list[tuple[int, str, str]]:
        """``[(option_id, "name@v", env)]`` for refs, in order (NotFoundError on the first miss)."""
        if len(refs) <= _BULK_RESOLVE:
            out = []
            for ref in refs:
                row = self._row(ref)
                out.append((row[0], f"{row[1]}@{row[2]}", row[3]))
            return out
        by_version = {
            (n, v): (i, e)
            for i, n, v, e in self.conn.execute("SELECT id, name, version, env FROM options")
        }
        by_alias = {
            (n, a): (i, v, e)
            for n, a, i, v, e in self.conn.execute(
                "SELECT a.name, a.alias, o.id, o.version, o.env FROM aliases a "
                "JOIN options o ON o.id = a.option_id"
            )
        }
        out = []
        for ref in refs:
            name, version, alias = parse_ref(ref)
            if version is not None:
                hit = by_version.get((name, version))
                if hit is not None:
                    out.append((hit[0], f"{name}@{version}", hit[1]))
                    continue
            else:
                hit2 = by_alias.get((name, alias))
                if hit2 is not None:
                    out.append((hit2[0], f"{name}@{hit2[1]}", hit2[2]))
                    continue
            raise self._not_found(ref, name, version, alias)
        return out

    # -- options ----------------------------------------------------------------------------
    def add(
        self,
        name: str,
        *,
        env: str,
        kind: str,
        description: str = "",
        abstraction: str = "none",
        abstraction_params: dict | None = None,
        action_space: dict | None = None,
        initiation: dict | None = None,
        termination: dict | None = None,
        tags: Sequence[str] = (),
        weights: Mapping[str, np.ndarray] | None = None,
        lineage: dict | None = None,
        metadata: dict | None = None,
    ) -> OptionRecord:
        """Add a new immutable version of option ``name`` (version 1 if new) and move ``latest``.

        ``weights`` are stored as one safetensors blob with its sha256; ``lineage`` may hold
        ``parents`` (refs, resolved to exact versions), ``task``, ``run_id`` (a run of this
        library), ``seed``, ``steps``, ``code_version`` (default: this code's) and any extra
        keys. Everything is validated before anything is written.
        """
        return self._add(
            name,
            env=env,
            kind=kind,
            description=description,
            abstraction=abstraction,
            abstraction_params=abstraction_params,
            action_space=action_space,
            initiation=initiation,
            termination=termination,
            tags=tags,
            weights=weights,
            lineage=lineage,
            metadata=metadata,
        )

    def _add(
        self,
        name: str,
        *,
        env: str,
        kind: str,
        description: str = "",
        abstraction: str = "none",
        abstraction_params: dict | None = None,
        action_space: dict | None = None,
        initiation: dict | None = None,
        termination: dict | None = None,
        tags: Sequence[str] = (),
        weights: Mapping[str, np.ndarray] | None = None,
        encoded_weights: tuple[bytes, str, dict] | None = None,
        lineage: dict | None = None,
        metadata: dict | None = None,
        version: int | None = None,
        resolve_parents: bool = True,
    ) -> OptionRecord:
        if self.readonly:
            raise ReadOnlyError(f"library {self.path} is open read-only; writes are not allowed")
        check_name(name)
        _check_str("env", env, _IDENT_RE)
        if kind not in OPTION_KINDS:
            raise InvalidInputError(
                f"unknown option kind {kind!r} (one of {', '.join(OPTION_KINDS)})"
            )
        if not isinstance(description, str):
            raise InvalidInputError(f"description of {name} must be a string")
        _check_str("abstraction", abstraction, _IDENT_RE)
        cols = {
            "abstraction_params": _dumps(f"abstraction_params of {name}", abstraction_params),
            "action_space": _dumps(f"action_space of {name}", action_space),
            "initiation": _dumps(f"initiation of {name}", initiation),
            "termination": _dumps(f"termination of {name}", termination),
            "metadata": _dumps(f"metadata of {name}", metadata),
        }
        tag_list = _tags(tags)
        blob = encoded_weights
        if weights is not None:
            blob = _tensors.encode(weights, what=f"weights of {name}")
        lin = self._check_lineage(name, lineage)
        created_at = _now()
        with self.transaction():
            conn = self.conn
            existing = conn.execute(
                "SELECT MAX(version), MIN(env), MAX(env) FROM options WHERE name = ?", (name,)
            ).fetchone()
            latest, env_min, _ = existing
            if latest is not None and env_min != env:
                raise InvalidInputError(
                    f"option {name!r} belongs to env {env_min!r}; cannot add a version for {env!r}"
                )
            if version is None or (latest is not None and version <= latest):
                version = (latest or 0) + 1
            if resolve_parents:
                lin["parents"] = [r for _, r, _ in self._resolve_ids(lin["parents"])]
            if lin["run_id"] is not None:
                self._check_run(lin["run_id"])
            cur = conn.execute(
                "INSERT INTO options (name, version, env, kind, description, abstraction, "
                "abstraction_params, action_space, initiation, termination, tags, metadata, "
                "created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    name,
                    version,
                    env,
                    kind,
                    description,
                    abstraction,
                    cols["abstraction_params"],
                    cols["action_space"],
                    cols["initiation"],
                    cols["termination"],
                    json.dumps(tag_list),
                    cols["metadata"],
                    created_at,
                ),
            )
            option_id = cur.lastrowid
            if blob is not None:
                data, sha, manifest = blob
                conn.execute(
                    "INSERT INTO weights (option_id, format, tensors, nbytes, sha256, data) "
                    "VALUES (?, 'safetensors', ?, ?, ?, ?)",
                    (option_id, json.dumps(manifest), len(data), sha, data),
                )
            conn.execute(
                "INSERT INTO lineage (option_id, parents, task, run_id, seed, steps, "
                "code_version, extra) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    option_id,
                    json.dumps(lin["parents"]),
                    lin["task"],
                    lin["run_id"],
                    lin["seed"],
                    lin["steps"],
                    lin["code_version"],
                    lin["extra"],
                ),
            )
            self._move_alias(name, "latest", option_id, created_at)
        return OptionRecord(
            id=option_id,
            name=name,
            version=version,
            env=env,
            kind=kind,
            description=description,
            abstraction=abstraction,
            abstraction_params=json.loads(cols["abstraction_params"]),
            action_space=json.loads(cols["action_space"]),
            initiation=json.loads(cols["initiation"]),
            termination=json.loads(cols["termination"]),
            tags=tuple(tag_list),
            metadata=json.loads(cols["metadata"]),
            created_at=created_at,
        )

    def _check_lineage(self, name: str, lineage: dict | None) -> dict[str, Any]:
        lineage = dict(lineage or {})
        if not isinstance(lineage, dict):
            raise InvalidInputError(f"lineage of {name} must be a dict")
        parents = lineage.pop("parents", None) or []
        if isinstance(parents, str) or not isinstance(parents, Sequence):
            raise InvalidInputError(f"lineage parents of {name} must be a list of option refs")
        for p in parents:
            parse_ref(p)
        task = lineage.pop("task", None)
        if task is not None and not isinstance(task, str):
            raise InvalidInputError(f"lineage task of {name} must be a string")
        cv = lineage.pop("code_version", None) or code_version()
        if not isinstance(cv, str):
            raise InvalidInputError(f"lineage code_version of {name} must be a string")
        return {
            "parents": list(parents),
            "task": task,
            "run_id": _check_int(f"lineage run_id of {name}", lineage.pop("run_id", None)),
            "seed": _check_int(f"lineage seed of {name}", lineage.pop("seed", None)),
            "steps": _check_int(f"lineage steps of {name}", lineage.pop("steps", None), minimum=0),
            "code_version": cv,
            "extra": _dumps(f"lineage of {name}", lineage),
        }

    def _move_alias(self, name: str, alias: str, option_id: int, when: str) -> None:
        self.conn.execute(
            "INSERT INTO aliases (name, alias, option_id, updated_at) VALUES (?, ?, ?, ?) "
            "ON CONFLICT (name, alias) DO UPDATE SET option_id = excluded.option_id, "
            "updated_at = excluded.updated_at",
            (name, alias, option_id, when),
        )

    def get(self, ref: str) -> OptionRecord:
        """The option a ref names (``name``, ``name@3``, ``name@alias``).

        Raises :class:`NotFoundError` for an unknown option/version/alias and
        :class:`InvalidInputError` for a malformed ref.
        """
        return _record(self._row(ref))

    def exists(self, ref: str) -> bool:
        """True if ``ref`` names an option of this library."""
        try:
            self._row(ref)
        except NotFoundError:
            return False
        return True

    def find(
        self,
        env: str | None = None,
        kind: str | None = None,
        tag: str | None = None,
        all_versions: bool = False,
        name: str | None = None,
    ) -> list[OptionRecord]:
        """Options matching all given filters, ordered by name (then version).

        By default one record per name: the version its ``latest`` alias points at.
        """
        if kind is not None and kind not in OPTION_KINDS:
            raise InvalidInputError(
                f"unknown option kind {kind!r} (one of {', '.join(OPTION_KINDS)})"
            )
        where, params = [], []
        if not all_versions:
            where.append("o.id IN (SELECT option_id FROM aliases WHERE alias = 'latest')")
        for col, value in (("env", env), ("kind", kind), ("name", name)):
            if value is not None:
                where.append(f"o.{col} = ?")
                params.append(value)
        if tag is not None:
            where.append("EXISTS (SELECT 1 FROM json_each(o.tags) WHERE value = ?)")
            params.append(tag)
        cols = ", ".join(f"o.{c.strip()}" for c in _OPTION_COLS.split(","))
        sql = f"SELECT {cols} FROM options o"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY o.name, o.version"
        return [_record(r) for r in self.conn.execute(sql, params)]

    def versions(self, name: str) -> list[OptionRecord]:
        """Every version of ``name``, oldest first (NotFoundError if none)."""
        check_name(name)
        out = self.find(name=name, all_versions=True)
        if not out:
            raise NotFoundError(f"unknown option {name!r} (no option of that name in {self.path})")
        return out

    def aliases(self, ref: str | None = None) -> list[dict[str, Any]]:
        """Aliases (of the option ``ref`` names, or all): ``{name, alias, ref, updated_at}``."""
        sql = (
            "SELECT a.name, a.alias, o.version, a.updated_at FROM aliases a "
            "JOIN options o ON o.id = a.option_id"
        )
        params: tuple = ()
        if ref is not None:
            row = self._row(ref)
            sql += " WHERE a.option_id = ?"
            params = (row[0],)
        sql += " ORDER BY a.name, a.alias"
        return [
            {"name": n, "alias": a, "ref": f"{n}@{v}", "updated_at": t}
            for n, a, v, t in self.conn.execute(sql, params)
        ]

    def set_alias(self, ref: str, alias: str) -> None:
        """Point ``name@alias`` at the version ``ref`` names (creating or moving the alias)."""
        _check_alias(alias)
        with self.transaction():
            row = self._row(ref)
            self._move_alias(row[1], alias, row[0], _now())

    def count(self) -> int:
        """Number of option versions stored."""
        return self.conn.execute("SELECT COUNT(*) FROM options").fetchone()[0]

    # -- weights ----------------------------------------------------------------------------
    def has_weights(self, ref: str) -> bool:
        """True if the option ``ref`` names has stored weights."""
        option_id = self._row(ref)[0]
        return (
            self.conn.execute("SELECT 1 FROM weights WHERE option_id = ?", (option_id,)).fetchone()
            is not None
        )

    def weights_info(self, ref: str) -> dict[str, Any] | None:
        """``{format, tensors, nbytes, sha256}`` of the option's weights (not verified), or None."""
        option_id = self._row(ref)[0]
        row = self.conn.execute(
            "SELECT format, tensors, nbytes, sha256 FROM weights WHERE option_id = ?", (option_id,)
        ).fetchone()
        if row is None:
            return None
        return {
            "format": row[0],
            "tensors": _loads(f"weights manifest of option row {option_id}", row[1]),
            "nbytes": row[2],
            "sha256": row[3],
        }

    def weights(self, ref: str) -> dict[str, np.ndarray]:
        """The option's tensors, verified against their sha256 and shape manifest.

        Raises :class:`NotFoundError` if it has none, :class:`IntegrityError` if corrupt.
        """
        row = self._row(ref)
        w = self.conn.execute(
            "SELECT tensors, sha256, CAST(data AS BLOB) FROM weights WHERE option_id = ?", (row[0],)
        ).fetchone()
        exact = f"{row[1]}@{row[2]}"
        if w is None:
            raise NotFoundError(f"option {exact} has no weights")
        what = f"weights of {exact}"
        return _tensors.decode(w[2], w[1], _loads(f"{what}: manifest", w[0]), what=what)

    # -- keys and indexes ---------------------------------------------------------------------
    def set_keys(self, index: str, keys: Mapping[str, np.ndarray]) -> None:
        """Store (replace) the keys of options in ``index``: ref -> 1-D vector, all one dim.

        The dim must match the index's once it has one. The index row is created if new.
        """
        _check_str("index name", index, _IDENT_RE)
        if not isinstance(keys, Mapping):
            raise InvalidInputError(f"keys for index {index!r} must be a mapping ref -> vector")
        if not keys:
            return
        vectors: list[np.ndarray] = []
        dim = None
        for ref, vec in keys.items():
            parse_ref(ref)
            arr = _key_vector(index, ref, vec)
            if dim is None:
                dim = arr.size
            elif arr.size != dim:
                raise InvalidInputError(
                    f"key of {ref} for index {index!r} has dim {arr.size}, the others have {dim}"
                )
            vectors.append(arr)
        with self.transaction():
            conn = self.conn
            have = conn.execute("SELECT dim FROM indexes WHERE name = ?", (index,)).fetchone()
            if have is not None and have[0] != dim:
                raise InvalidInputError(
                    f"keys for index {index!r} have dim {dim}, but the index has dim {have[0]}"
                )
            resolved = self._resolve_ids(list(keys))
            now = _now()
            if have is None:
                envs = {e for _, _, e in resolved}
                conn.execute(
                    "INSERT INTO indexes (name, env, dim, created_at, updated_at) "
                    "VALUES (?, ?, ?, ?, ?)",
                    (index, envs.pop() if len(envs) == 1 else None, dim, now, now),
                )
            else:
                conn.execute("UPDATE indexes SET updated_at = ? WHERE name = ?", (now, index))
            conn.executemany(
                "INSERT INTO keys (index_name, option_id, dim, vector) VALUES (?, ?, ?, ?) "
                "ON CONFLICT (index_name, option_id) DO UPDATE SET dim = excluded.dim, "
                "vector = excluded.vector",
                (
                    (index, oid, dim, v.tobytes())
                    for (oid, _, _), v in zip(resolved, vectors, strict=True)
                ),
            )

    def _index_dim(self, index: str) -> int:
        _check_str("index name", index, _IDENT_RE)
        row = self.conn.execute("SELECT dim FROM indexes WHERE name = ?", (index,)).fetchone()
        if row is None:
            known = [r[0] for r in self.conn.execute("SELECT name FROM indexes ORDER BY name")]
            raise NotFoundError(
                f"unknown index {index!r} (known: {', '.join(known) if known else 'none'})"
            )
        return row[0]

    _KEYS_ROWS = (
        "SELECT o.name || '@' || o.version AS ref, k.vector AS vector FROM keys k "
        "JOIN options o ON o.id = k.option_id WHERE k.index_name = ? ORDER BY k.option_id"
    )
    # Above this many bytes, fetch row by row (SQLite's string limit is 1e9 bytes).
    _KEYS_CONCAT_LIMIT = 256 * 2**20

    def keys(self, index: str) -> tuple[list[str], np.ndarray]:
        """All keys of ``index``: ``(refs "name@v", float32 matrix [n, dim])``, by option id."""
        dim = self._index_dim(index)
        conn = self.conn
        # One consistent read of the count and the rows, even while another process writes.
        own = not conn.in_transaction  # inside lib.transaction() the outer one is consistent
        if own:
            conn.execute("BEGIN")
        try:
            n = conn.execute("SELECT COUNT(*) FROM keys WHERE index_name = ?", (index,)).fetchone()[
                0
            ]
            if n == 0:
                return [], np.zeros((0, dim), dtype=np.float32)
            if n * dim * 4 <= self._KEYS_CONCAT_LIMIT:
                # Concatenate in SQLite: one row back instead of n Python tuples (about 1.5x
                # faster for 100k keys). Both aggregates read the same rows in the same order,
                # so ref i always belongs to vector i.
                joined, blob = conn.execute(
                    "SELECT group_concat(ref, char(10)), CAST(group_concat(vector, '') AS BLOB) "
                    f"FROM ({self._KEYS_ROWS})",
                    (index,),
                ).fetchone()
                refs = joined.split("\n")
                buf = bytearray(blob)  # writable, so callers may normalise in place
            else:
                rows = conn.execute(self._KEYS_ROWS, (index,)).fetchall()
                refs = [r[0] for r in rows]
                buf = bytearray().join([r[1] for r in rows])
        finally:
            if own:
                conn.execute("COMMIT")
        if len(refs) != n or len(buf) != n * dim * 4:
            raise IntegrityError(
                f"keys of index {index!r} are inconsistent ({n} rows, {len(buf)} bytes)"
            )
        return refs, np.frombuffer(buf, dtype="<f4").reshape(n, dim)

    def delete_keys(self, index: str, refs: Sequence[str]) -> int:
        """Remove the keys of ``refs`` from ``index``; returns how many were removed."""
        self._index_dim(index)
        with self.transaction():
            ids = [oid for oid, _, _ in self._resolve_ids(list(refs))]
            cur = self.conn.executemany(
                "DELETE FROM keys WHERE index_name = ? AND option_id = ?", ((index, i) for i in ids)
            )
            return cur.rowcount

    def save_index(
        self,
        index: str,
        *,
        env: str,
        dim: int,
        weights: Mapping[str, np.ndarray],
        config: dict,
        metrics: dict | None = None,
        run_id: int | None = None,
    ) -> None:
        """Store (replace) the query-network weights, config and metrics of ``index``."""
        _check_str("index name", index, _IDENT_RE)
        _check_str("env", env, _IDENT_RE)
        dim = _check_int(f"dim of index {index!r}", dim, minimum=1)
        if dim is None:
            raise InvalidInputError(f"dim of index {index!r} is required")
        config_s = _dumps(f"config of index {index!r}", config)
        metrics_s = _dumps(f"metrics of index {index!r}", metrics)
        run_id = _check_int(f"run_id of index {index!r}", run_id)
        data, sha, manifest = _tensors.encode(weights, what=f"weights of index {index!r}")
        with self.transaction():
            conn = self.conn
            have = conn.execute("SELECT dim FROM indexes WHERE name = ?", (index,)).fetchone()
            if have is not None and have[0] != dim:
                n = conn.execute(
                    "SELECT COUNT(*) FROM keys WHERE index_name = ?", (index,)
                ).fetchone()[0]
                if n:
                    raise InvalidInputError(
                        f"index {index!r} has {n} keys of dim {have[0]}; cannot save it with dim {dim}"
                    )
            if run_id is not None:
                self._check_run(run_id)
            now = _now()
            conn.execute(
                "INSERT INTO indexes (name, env, dim, config, metrics, run_id, tensors, nbytes, "
                "sha256, data, created_at, updated_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) "
                "ON CONFLICT (name) DO UPDATE SET env = excluded.env, dim = excluded.dim, "
                "config = excluded.config, metrics = excluded.metrics, run_id = excluded.run_id, "
                "tensors = excluded.tensors, nbytes = excluded.nbytes, sha256 = excluded.sha256, "
                "data = excluded.data, updated_at = excluded.updated_at",
                (
                    index,
                    env,
                    dim,
                    config_s,
                    metrics_s,
                    run_id,
                    json.dumps(manifest),
                    len(data),
                    sha,
                    data,
                    now,
                    now,
                ),
            )

    _INDEX_META = "name, env, dim, config, metrics, run_id, created_at, updated_at, tensors"

    def _index_meta(self, row: Sequence[Any], n_keys: int) -> dict[str, Any]:
        return {
            "name": row[0],
            "env": row[1],
            "dim": row[2],
            "config": json.loads(row[3]),
            "metrics": json.loads(row[4]),
            "run_id": row[5],
            "created_at": row[6],
            "updated_at": row[7],
            "has_weights": row[8] is not None,
            "n_keys": n_keys,
        }

    def load_index(self, index: str) -> tuple[dict, dict[str, np.ndarray]]:
        """``(meta, weights)`` of an index; meta has name, env, dim, config, metrics, run_id, n_keys.

        ``weights`` is empty for an index that only has keys so far.
        """
        self._index_dim(index)
        row = self.conn.execute(
            f"SELECT {self._INDEX_META}, sha256, CAST(data AS BLOB) FROM indexes WHERE name = ?",
            (index,),
        ).fetchone()
        n = self.conn.execute(
            "SELECT COUNT(*) FROM keys WHERE index_name = ?", (index,)
        ).fetchone()[0]
        meta = self._index_meta(row, n)
        if row[8] is None:
            return meta, {}
        return meta, _tensors.decode(
            row[10],
            row[9],
            _loads(f"weights manifest of index {index!r}", row[8]),
            what=f"weights of index {index!r}",
        )

    def indexes(self) -> list[dict]:
        """Metadata of every index (as :meth:`load_index` returns it, without weights)."""
        counts = dict(
            self.conn.execute(
                "SELECT index_name, COUNT(*) FROM keys GROUP BY index_name"
            ).fetchall()
        )
        rows = self.conn.execute(f"SELECT {self._INDEX_META} FROM indexes ORDER BY name").fetchall()
        return [self._index_meta(r, counts.get(r[0], 0)) for r in rows]

    # -- tasks and runs -------------------------------------------------------------------------
    def add_task(self, env: str, name: str, spec: dict) -> int:
        """Insert or update the task ``(env, name)``; returns its id."""
        _check_str("env", env, _IDENT_RE)
        _check_str("task name", name, _IDENT_RE)
        spec_s = _dumps(f"spec of task {name!r}", spec)
        with self.transaction():
            return self.conn.execute(
                "INSERT INTO tasks (env, name, spec, created_at) VALUES (?, ?, ?, ?) "
                "ON CONFLICT (env, name) DO UPDATE SET spec = excluded.spec RETURNING id",
                (env, name, spec_s, _now()),
            ).fetchone()[0]

    def get_task(self, env: str, name: str) -> dict[str, Any]:
        """``{id, env, name, spec, created_at}`` of a task (NotFoundError if unknown)."""
        row = self.conn.execute(
            "SELECT id, env, name, spec, created_at FROM tasks WHERE env = ? AND name = ?",
            (env, name),
        ).fetchone()
        if row is None:
            raise NotFoundError(f"unknown task {name!r} of env {env!r}")
        return {
            "id": row[0],
            "env": row[1],
            "name": row[2],
            "spec": json.loads(row[3]),
            "created_at": row[4],
        }

    def tasks(self, env: str | None = None) -> list[dict[str, Any]]:
        """All tasks (of ``env``), ordered by env and name."""
        sql, params = "SELECT env, name FROM tasks", ()
        if env is not None:
            sql, params = sql + " WHERE env = ?", (env,)
        return [
            self.get_task(e, n)
            for e, n in self.conn.execute(sql + " ORDER BY env, name", params).fetchall()
        ]

    def _check_run(self, run_id: int) -> None:
        if self.conn.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone() is None:
            raise NotFoundError(f"unknown run {run_id} (no such run in {self.path})")

    def _encode_artifacts(self, artifacts: Mapping[str, Mapping[str, np.ndarray]] | None) -> list:
        if artifacts is None:
            return []
        if not isinstance(artifacts, Mapping):
            raise InvalidInputError("artifacts must be a mapping name -> {tensor name: array}")
        out = []
        for name, tensors in artifacts.items():
            _check_str("artifact name", name, _IDENT_RE)
            out.append((name, *_tensors.encode(tensors, what=f"artifact {name!r}", compact=True)))
        return out

    def _insert_artifacts(self, run_id: int, encoded: list) -> None:
        now = _now()
        self.conn.executemany(
            "INSERT INTO run_artifacts (run_id, name, format, tensors, nbytes, sha256, data, "
            "created_at) VALUES (?, ?, 'safetensors', ?, ?, ?, ?, ?) "
            "ON CONFLICT (run_id, name) DO UPDATE SET tensors = excluded.tensors, "
            "nbytes = excluded.nbytes, sha256 = excluded.sha256, data = excluded.data, "
            "created_at = excluded.created_at",
            [(run_id, n, json.dumps(m), len(d), s, d, now) for n, d, s, m in encoded],
        )

    def add_run(
        self,
        *,
        kind: str,
        env: str,
        task: str | None,
        config: dict,
        metrics: dict | None = None,
        seed: int | None = None,
        status: str = "finished",
        artifacts: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    ) -> int:
        """Record a run (and its named tensor artifacts) in one transaction; returns its id."""
        _check_str("run kind", kind, _IDENT_RE)
        _check_str("env", env, _IDENT_RE)
        if task is not None:
            _check_str("task", task)
        config_s = _dumps("run config", config)
        metrics_s = _dumps("run metrics", metrics)
        seed = _check_int("run seed", seed)
        if status not in RUN_STATUSES:
            raise InvalidInputError(
                f"unknown run status {status!r} (one of {', '.join(RUN_STATUSES)})"
            )
        encoded = self._encode_artifacts(artifacts)
        now = _now()
        with self.transaction():
            conn = self.conn
            task_row = None
            if task is not None:
                task_row = conn.execute(
                    "SELECT id FROM tasks WHERE env = ? AND name = ?", (env, task)
                ).fetchone()
            run_id = conn.execute(
                "INSERT INTO runs (kind, env, task, task_id, config, metrics, seed, status, "
                "code_version, created_at, updated_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    kind,
                    env,
                    task,
                    task_row[0] if task_row else None,
                    config_s,
                    metrics_s,
                    seed,
                    status,
                    code_version(),
                    now,
                    now,
                ),
            ).lastrowid
            self._insert_artifacts(run_id, encoded)
        return run_id

    def update_run(
        self, run_id: int, *, metrics: dict | None = None, status: str | None = None
    ) -> None:
        """Merge ``metrics`` into the run's metrics (new keys win) and/or set its status."""
        run_id = _check_int("run id", run_id)
        if metrics is not None:
            _dumps("run metrics", metrics)
        if status is not None and status not in RUN_STATUSES:
            raise InvalidInputError(
                f"unknown run status {status!r} (one of {', '.join(RUN_STATUSES)})"
            )
        with self.transaction():
            self._check_run(run_id)
            if metrics is not None:
                old = json.loads(
                    self.conn.execute(
                        "SELECT metrics FROM runs WHERE id = ?", (run_id,)
                    ).fetchone()[0]
                )
                old.update(json.loads(_dumps("run metrics", metrics)))
                self.conn.execute(
                    "UPDATE runs SET metrics = ? WHERE id = ?", (json.dumps(old), run_id)
                )
            if status is not None:
                self.conn.execute("UPDATE runs SET status = ? WHERE id = ?", (status, run_id))
            self.conn.execute("UPDATE runs SET updated_at = ? WHERE id = ?", (_now(), run_id))

    def add_run_artifacts(
        self, run_id: int, artifacts: Mapping[str, Mapping[str, np.ndarray]]
    ) -> None:
        """Store (replace) named tensor artifacts of an existing run."""
        run_id = _check_int("run id", run_id)
        encoded = self._encode_artifacts(artifacts)
        with self.transaction():
            self._check_run(run_id)
            self._insert_artifacts(run_id, encoded)

    _RUN_COLS = (
        "id, kind, env, task, config, metrics, seed, status, created_at, updated_at, code_version"
    )

    def _run_records(self, rows: list) -> list[RunRecord]:
        arts: dict[int, list[str]] = {}
        if rows:
            ids = [r[0] for r in rows]
            marks = ",".join("?" * len(ids)) if len(ids) < 900 else None
            sql = "SELECT run_id, name FROM run_artifacts"
            params: Sequence[Any] = ()
            if marks:
                sql, params = sql + f" WHERE run_id IN ({marks})", ids
            for rid, name in self.conn.execute(sql + " ORDER BY run_id, name", params):
                arts.setdefault(rid, []).append(name)
        return [
            RunRecord(
                id=r[0],
                kind=r[1],
                env=r[2],
                task=r[3],
                config=json.loads(r[4]),
                metrics=json.loads(r[5]),
                seed=r[6],
                status=r[7],
                created_at=r[8],
                updated_at=r[9],
                code_version=r[10],
                artifacts=tuple(arts.get(r[0], ())),
            )
            for r in rows
        ]

    def get_run(self, run_id: int) -> RunRecord:
        """The run with this id (NotFoundError if unknown)."""
        run_id = _check_int("run id", run_id)
        rows = self.conn.execute(
            f"SELECT {self._RUN_COLS} FROM runs WHERE id = ?", (run_id,)
        ).fetchall()
        if not rows:
            raise NotFoundError(f"unknown run {run_id} (no such run in {self.path})")
        return self._run_records(rows)[0]

    def runs(self, kind: str | None = None, env: str | None = None) -> list[RunRecord]:
        """Runs matching the filters, oldest first."""
        where, params = [], []
        for col, value in (("kind", kind), ("env", env)):
            if value is not None:
                where.append(f"{col} = ?")
                params.append(value)
        sql = f"SELECT {self._RUN_COLS} FROM runs"
        if where:
            sql += " WHERE " + " AND ".join(where)
        return self._run_records(self.conn.execute(sql + " ORDER BY id", params).fetchall())

    def run_artifact(self, run_id: int, name: str) -> dict[str, np.ndarray]:
        """A run's named artifact, verified (NotFoundError / IntegrityError)."""
        run_id = _check_int("run id", run_id)
        self._check_run(run_id)
        row = self.conn.execute(
            "SELECT tensors, sha256, CAST(data AS BLOB) FROM run_artifacts WHERE run_id = ? AND name = ?",
            (run_id, name),
        ).fetchone()
        if row is None:
            raise NotFoundError(f"run {run_id} has no artifact {name!r}")
        return _tensors.decode(
            row[2],
            row[1],
            _loads(f"manifest of artifact {name!r} of run {run_id}", row[0]),
            what=f"artifact {name!r} of run {run_id}",
        )

    # -- lineage ----------------------------------------------------------------------------
    def _lineage_row(self, option_id: int) -> dict[str, Any]:
        row = self.conn.execute(
            "SELECT parents, task, run_id, seed, steps, code_version, extra FROM lineage "
            "WHERE option_id = ?",
            (option_id,),
        ).fetchone()
        if row is None:
            return {"parents": []}
        what = f"lineage of option row {option_id}"
        parents = _loads(f"{what}: parents", row[0], list)
        out = dict(zip(_LINEAGE_FIELDS, (parents, *row[1:6]), strict=True))
        out.update(_loads(f"{what}: extra", row[6]))
        return out

    def lineage(self, ref: str) -> dict:
        """The option's ancestry: ``{"ref", "lineage": {...}, "parents": [subtrees]}``.

        A parent that is not in this library (e.g. after an import) appears as
        ``{"ref": ..., "missing": True, "parents": []}``.
        """
        row = self._row(ref)
        return self._lineage_tree(row[0], f"{row[1]}@{row[2]}", set())

    def _lineage_tree(self, option_id: int, ref: str, seen: set[int]) -> dict:
        lin = self._lineage_row(option_id)
        node: dict[str, Any] = {"ref": ref, "lineage": lin, "parents": []}
        if option_id in seen:  # cannot happen through add(); guards hand-edited files
            node["cycle"] = True
            return node
        seen = seen | {option_id}
        for parent in lin.get("parents", []):
            try:
                prow = self._row(parent)
            except (NotFoundError, InvalidInputError):
                node["parents"].append(
                    {"ref": parent, "missing": True, "lineage": {}, "parents": []}
                )
                continue
            node["parents"].append(self._lineage_tree(prow[0], f"{prow[1]}@{prow[2]}", seen))
        return node

    # -- export / import ------------------------------------------------------------------------
    def export(self, ref: str, file: str | os.PathLike | Any) -> None:
        """Write the option ``ref`` names (record, lineage, verified weights) as one zip file."""
        from optlib.library.transfer import write_export

        rec = self.get(ref)
        weights = None
        info = self.weights_info(rec.ref)
        if info is not None:
            row = self.conn.execute(
                "SELECT CAST(data AS BLOB) FROM weights WHERE option_id = ?", (rec.id,)
            ).fetchone()
            # Verify before exporting: never spread a corrupt blob.
            _tensors.decode(row[0], info["sha256"], info["tensors"], what=f"weights of {rec.ref}")
            weights = (bytes(row[0]), info["sha256"], info["tensors"])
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
        return self._add(
            opt["name"],
            env=opt["env"],
            kind=opt["kind"],
            description=opt.get("description", ""),
            abstraction=opt.get("abstraction", "none"),
            abstraction_params=opt.get("abstraction_params"),
            action_space=opt.get("action_space"),
            initiation=opt.get("initiation"),
            termination=opt.get("termination"),
            tags=opt.get("tags", ()),
            encoded_weights=exp["weights"],
            lineage=lin,
            metadata=opt.get("metadata"),
            version=_check_int("version in export", opt.get("version"), minimum=1),
            resolve_parents=False,
        )

    # -- tables -----------------------------------------------------------------------------
    def table_counts(self) -> dict[str, int]:
        """Rows per table (for ``optlib ls``/status)."""
        names = [
            r[0]
            for r in self.conn.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%' ORDER BY name"
            )
        ]
        return {n: self.conn.execute(f'SELECT COUNT(*) FROM "{n}"').fetchone()[0] for n in names}

    def verify(self) -> list[str]:
        """Check the whole file; return one line per problem (empty when all is sound).

        Runs ``PRAGMA integrity_check`` and ``foreign_key_check``, reads every option row, and
        verifies every stored blob (option weights, index weights, run artifacts) against its
        sha256 and manifest, and that it holds no NaN or inf. A part too damaged to read is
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
            problems += [f"integrity_check: {r}" for r in lines.splitlines() if r != "ok"]
        fks = step("foreign_key_check", lambda: conn.execute("PRAGMA foreign_key_check").fetchall())
        problems += [
            f"foreign key: {t} row {rowid} -> {parent}" for t, rowid, parent, _ in fks or []
        ]
        step(
            "options",
            lambda: [_record(r) for r in conn.execute(f"SELECT {_OPTION_COLS} FROM options")],
        )
        blob_lists = (
            (
                "weights",
                "SELECT 'weights of ' || o.name || '@' || o.version, w.option_id FROM weights w "
                "JOIN options o ON o.id = w.option_id ORDER BY o.id",
                "SELECT tensors, sha256, CAST(data AS BLOB) FROM weights WHERE option_id = ?",
            ),
            (
                "indexes",
                "SELECT 'weights of index ' || quote(name), name FROM indexes "
                "WHERE data IS NOT NULL ORDER BY name",
                "SELECT tensors, sha256, CAST(data AS BLOB) FROM indexes WHERE name = ?",
            ),
            (
                "run_artifacts",
                "SELECT 'artifact ' || quote(name) || ' of run ' || run_id, rowid "
                "FROM run_artifacts ORDER BY run_id, name",
                "SELECT tensors, sha256, CAST(data AS BLOB) FROM run_artifacts WHERE rowid = ?",
            ),
        )
        blobs: list[tuple[str, str, Any]] = []
        for table, list_sql, sql in blob_lists:
            rows = step(table, lambda q=list_sql: conn.execute(q).fetchall())
            blobs += [(what, sql, key) for what, key in rows or []]
        for what, sql, key in progress(blobs, desc="verify"):

            def one(what: str = what, sql: str = sql, key: Any = key) -> None:
                row = conn.execute(sql, (key,)).fetchone()
                manifest = _loads(f"{what}: manifest", row[0])
                _tensors.decode(row[2], row[1], manifest, what=what)

            step(what, one)
        return problems


def check_library_path(path: str | os.PathLike, *, create: bool = False) -> os.stat_result | None:
    """Look at a library path without opening it: the stat of an existing regular file, or None
    for a new one in an existing, writable folder (only with ``create``).

    Raises :class:`LibraryFileError` (one line) for an empty path, a directory, FIFO, device or
    socket (opening a FIFO would block), a name too long, a symlink loop, a file that is not
    SQLite, or (without ``create``) a missing or 0-byte file, with the hint to run ``optlib
    init``.
    """
    raw = check_text(path, "library path", LibraryFileError)
    p = Path(raw)
    st = stat_path(raw, "library file", LibraryFileError)
    if st is None:
        if not create:
            raise LibraryFileError(
                f"library file {p} does not exist (create it with `optlib init`)"
            )
        folder = os.path.dirname(os.path.abspath(raw))
        fst = stat_path(folder, "folder", LibraryFileError)
        if fst is None or not stat.S_ISDIR(fst.st_mode):
            raise LibraryFileError(f"cannot create library {p}: folder {p.parent} does not exist")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise LibraryFileError(
                f"cannot create library {p}: no permission to write in {p.parent}"
            )
        return None
    if stat.S_ISDIR(st.st_mode):
        raise LibraryFileError(f"library path {p} is a directory, not a file")
    require_regular(st, raw, "library file", LibraryFileError)
    try:
        with open(raw, "rb") as fh:
            head = fh.read(len(_SQLITE_HEADER))
    except OSError as exc:
        raise LibraryFileError(f"cannot read library file {p}: {exc.strerror}") from None
    if not head:
        if not create:
            raise LibraryFileError(
                f"library file {p} is empty (0 bytes), not an optlib library "
                "(create one with `optlib init`)"
            )
    elif head != _SQLITE_HEADER:
        raise LibraryFileError(
            f"{p} is not an SQLite file (not an optlib library, or its first page is damaged)"
        )
    return st


def database_error(path: str | os.PathLike, exc: sqlite3.Error) -> LibraryFileError:
    """An sqlite3 error on the library at ``path`` as one :class:`LibraryFileError` line."""
    msg = str(exc).replace("\n", " ")
    low = msg.lower()
    if any(w in low for w in ("malformed", "not a database", "corrupt", "disk i/o")):
        return LibraryFileError(f"{path} is damaged ({msg}): run `optlib check --db {path}`")
    if "readonly" in low or "read-only" in low:
        return LibraryFileError(
            f"{path} is read-only ({msg}): this command writes; commands that only read it work"
        )
    if "locked" in low or "busy" in low:
        return LibraryFileError(f"{path} is locked by another process ({msg}); try again")
    if "full" in low:
        return LibraryFileError(f"cannot write {path}: {msg}")
    if "unable to open" in low:
        return LibraryFileError(f"cannot open library file {path} ({msg})")
    return LibraryFileError(f"library {path}: SQLite error: {msg}")


def _check_writable(raw: str) -> None:
    """Refuse, before SQLite opens it, a library file this process cannot write."""
    folder = os.path.dirname(os.path.abspath(raw))
    if not os.access(raw, os.W_OK):
        raise LibraryFileError(
            f"{raw} is read-only (no permission to write it): this command writes; commands "
            "that only read it work"
        )
    # WAL needs its -wal and -shm files next to the library.
    sidecars = all(os.access(raw + ext, os.W_OK) for ext in ("-wal", "-shm"))
    if not sidecars and not os.access(folder, os.W_OK | os.X_OK):
        raise LibraryFileError(
            f"{raw} cannot be written: no permission to create its -wal/-shm files in {folder} "
            "(commands that only read it work)"
        )


def _wal_pending(raw: str) -> bool:
    try:
        return os.stat(raw + "-wal").st_size > 0
    except FileNotFoundError:
        return False
    except OSError:
        return True


def _connect(raw: str, uri: str, *, readonly: bool, busy_timeout: float) -> sqlite3.Connection:
    """Connect (``mode=ro`` or ``rwc``) and read one page, so a file SQLite cannot open fails
    here. A read-only open that cannot create the -shm file (a read-only folder) is retried
    with ``immutable=1``, which is safe only while nobody writes: so only when no write-ahead
    log is pending."""
    p = Path(raw)
    tries = [f"{uri}?mode=ro"] if readonly else [f"{uri}?mode=rw"]
    if readonly and not _wal_pending(raw):
        tries.append(f"{uri}?mode=ro&immutable=1")
    if not readonly and not os.path.exists(raw):
        tries = [f"{uri}?mode=rwc"]
    last: sqlite3.Error | None = None
    for target in tries:
        conn = None
        try:
            conn = sqlite3.connect(target, uri=True, isolation_level=None, timeout=busy_timeout)
            conn.execute("PRAGMA schema_version").fetchone()
            return conn
        except sqlite3.Error as exc:
            if conn is not None:
                conn.close()
            last = exc
            if "unable to open" not in str(exc):
                break
    assert last is not None
    raise database_error(p, last) from None


# PRAGMAs that take an argument yet only read (others with an argument set something).
_READ_PRAGMAS = frozenset(
    "table_info table_xinfo table_list index_list index_info index_xinfo foreign_key_list "
    "foreign_key_check integrity_check quick_check function_list pragma_list module_list "
    "collation_list database_list compile_options".split()
)


def _switch_to_wal(conn: sqlite3.Connection, busy_timeout: float) -> str:
    """``PRAGMA journal_mode = WAL``, retried until ``busy_timeout``: the switch needs an
    exclusive lock, and where two processes open a fresh file at once SQLite answers "database is
    locked" at once (no busy handler, to avoid a deadlock) instead of waiting."""
    deadline = time.monotonic() + busy_timeout
    while True:
        try:
            return str(conn.execute("PRAGMA journal_mode = WAL").fetchone()[0])
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or time.monotonic() >= deadline:
                raise
            time.sleep(0.005)


def _read_only_authorizer(action: int, arg1: Any, arg2: Any, *_: Any) -> int:
    """Deny ATTACH/DETACH and setting PRAGMAs on a read-only connection (``optlib query``)."""
    if action in (sqlite3.SQLITE_ATTACH, sqlite3.SQLITE_DETACH):
        return sqlite3.SQLITE_DENY
    if (
        action == sqlite3.SQLITE_PRAGMA
        and arg2 is not None
        and str(arg1).lower() not in _READ_PRAGMAS
    ):
        return sqlite3.SQLITE_DENY
    return sqlite3.SQLITE_OK


__all__ = ["OptionLibrary", "OptionRecord", "RunRecord", "check_name", "parse_ref"]
