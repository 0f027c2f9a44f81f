"""Opening a library file: the checks before SQLite touches it, the connection, WAL, read-only.

Module functions only: :func:`check_library_path` looks at a path without opening it,
:func:`_connect` opens it (``mode=ro`` / ``rw`` / ``rwc``, ``immutable=1`` as the read-only
fallback), :func:`_switch_to_wal` and :func:`_read_only_authorizer` set the connection up, and
:func:`database_error` turns an sqlite3 error into one :class:`LibraryFileError` line.
"""

from __future__ import annotations

import os
import sqlite3
import stat
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from optlib.library.errors import LibraryFileError
from optlib.library.paths import check_text, require_regular, stat_path

_SQLITE_HEADER = b"SQLite format 3\x00"


def named_rows(conn: sqlite3.Connection, sql: str, params: Sequence[Any] = ()) -> sqlite3.Cursor:
    """Run ``sql`` on a cursor whose rows are ``sqlite3.Row`` (read by column name).

    Only this cursor reads by name: ``lib.conn`` itself keeps plain tuples, which ``optlib
    query``, sqlite-utils and callers reading ``lib.conn`` rely on.
    """
    cur = conn.cursor()
    cur.row_factory = sqlite3.Row
    return cur.execute(sql, params)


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


class _ReadOnlyConnection(sqlite3.Connection):
    """A read-only connection that, closed, removes the -wal and -shm files its open made.

    SQLite leaves them behind a read-only connection: only a read-write one that closes last
    checkpoints and deletes them. So where the log is empty (nothing to copy into the file)
    one is opened and closed: it deletes them if nobody else has the file open, else leaves
    them to whoever closes last. It writes no page (``optlib ls`` left both files before)."""

    tidy: tuple[str, str] | None = None
    """(path, uri) of a file whose -wal and -shm this connection's open made."""

    def close(self) -> None:
        super().close()
        if self.tidy is None:
            return
        (raw, uri), self.tidy = self.tidy, None
        if not os.path.exists(raw + "-shm") or _wal_pending(raw):
            return
        try:
            rw = sqlite3.connect(f"{uri}?mode=rw", uri=True, isolation_level=None, timeout=0)
            try:
                rw.execute("PRAGMA schema_version").fetchone()
            finally:
                rw.close()
        except sqlite3.Error:
            pass  # a read-only file, or a writer holds it: the files stay, as SQLite leaves them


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
    made = readonly and not os.path.exists(raw + "-wal")  # the sidecars this open makes
    for target in tries:
        conn = None
        try:
            conn = sqlite3.connect(
                target,
                uri=True,
                isolation_level=None,
                timeout=busy_timeout,
                factory=_ReadOnlyConnection if readonly else sqlite3.Connection,
            )
            conn.execute("PRAGMA schema_version").fetchone()
            if made and "immutable" not in target:
                conn.tidy = (raw, uri)  # type: ignore[attr-defined]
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


def check_lines(rows: Sequence[Any]) -> list[str]:
    """The problems of a ``quick_check`` / ``integrity_check`` result, one per line.

    SQLite may pack every problem into one row, newline-separated, after a ``*** in database
    main ***`` heading; split them (so a message can name the first and count the rest), and
    drop the heading and ``ok``."""
    lines = (" ".join(line.split()) for r in rows for line in str(r).splitlines())
    return [x for x in lines if x and x != "ok" and not x.startswith("*** in database")]


def damage_summary(problems: Sequence[str], limit: int = 160) -> str:
    """The first problem (cut to ``limit`` characters) and a count of the rest, for one
    readable error line."""
    first = problems[0] if len(problems[0]) <= limit else problems[0][: limit - 3] + "..."
    more = len(problems) - 1
    return first + (f" (and {more} more problem{'s' if more > 1 else ''})" if more else "")


def query_authorizer(refused: list[str]) -> Any:
    """The read-only authorizer, also denying transaction control (BEGIN, COMMIT, ROLLBACK,
    SAVEPOINT, RELEASE) for one user statement of ``optlib query``; the denied statement's
    kind is appended to ``refused`` so the caller can say why. The store's own reads keep
    :func:`_read_only_authorizer` (they open read transactions for consistent reads)."""

    def authorize(action: int, arg1: Any, arg2: Any, *rest: Any) -> int:
        if action in (sqlite3.SQLITE_TRANSACTION, sqlite3.SQLITE_SAVEPOINT):
            refused.append(str(arg1 or "transaction").upper())
            return sqlite3.SQLITE_DENY
        return _read_only_authorizer(action, arg1, arg2, *rest)

    return authorize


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
