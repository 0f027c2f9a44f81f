"""Opening files: migrations recorded and applied, newer schemas and foreign files refused."""

from __future__ import annotations

import sqlite3

import pytest
from sqlite_utils import Database

from optlib.library import (
    SCHEMA_VERSION,
    LibraryFileError,
    OptionLibrary,
    ReadOnlyError,
    SchemaVersionError,
)
from optlib.library.schema import MIGRATION_NAMES, migrations


def test_fresh_file_records_every_migration(db_file):
    with OptionLibrary.open(db_file) as lib:
        assert [m["name"] for m in lib.applied_migrations()] == list(MIGRATION_NAMES)
        assert lib.schema_version == SCHEMA_VERSION
        assert lib.conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert lib.conn.execute("PRAGMA foreign_keys").fetchone()[0] == 1
        assert lib.conn.execute("PRAGMA busy_timeout").fetchone()[0] > 0
    with OptionLibrary.open(db_file) as lib:  # reopening applies nothing again
        assert len(lib.applied_migrations()) == SCHEMA_VERSION


def test_older_file_is_migrated(db_file):
    # A file at the first schema version: only migration 0001 applied.
    db = Database(db_file)
    migrations.apply(db, stop_before=MIGRATION_NAMES[1])
    db.execute("PRAGMA user_version = 1")
    db.execute(
        "INSERT INTO options (name, version, env, kind, created_at) VALUES ('old', 1, 'e', 'scripted', 'then')"
    )
    db.close()
    with pytest.raises(SchemaVersionError, match="migrate"):
        OptionLibrary.open(db_file, readonly=True)
    with OptionLibrary.open(db_file) as lib:
        assert lib.schema_version == SCHEMA_VERSION
        assert [m["name"] for m in lib.applied_migrations()] == list(MIGRATION_NAMES)
        assert lib.get("old@1").env == "e"
        assert "keys" in lib.table_counts()


def test_newer_schema_is_refused(db_file):
    OptionLibrary.open(db_file).close()
    conn = sqlite3.connect(db_file)
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    conn.close()
    for ro in (False, True):
        with pytest.raises(
            SchemaVersionError, match=rf"{db_file.name}.*schema version {SCHEMA_VERSION + 1}"
        ):
            OptionLibrary.open(db_file, readonly=ro)


def test_unknown_migration_is_refused(db_file):
    OptionLibrary.open(db_file).close()
    conn = sqlite3.connect(db_file)
    conn.execute(
        "INSERT INTO migrations (migration_set, name, applied_at) VALUES ('optlib.library', '0099_future', 'x')"
    )
    conn.commit()
    conn.close()
    with pytest.raises(
        SchemaVersionError, match="migration '0099_future', which this optlib does not know"
    ):
        OptionLibrary.open(db_file)


def test_missing_file(db_file):
    for kwargs in ({"create": False}, {"readonly": True}):
        with pytest.raises(LibraryFileError, match="does not exist"):
            OptionLibrary.open(db_file, **kwargs)
    assert not db_file.exists()
    with pytest.raises(LibraryFileError, match="folder"):
        OptionLibrary.open(db_file.parent / "no" / "lib.db")


def test_not_sqlite_or_foreign_file(tmp_path):
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"hello world, definitely not sqlite" * 10)
    with pytest.raises(LibraryFileError, match="not an SQLite file"):
        OptionLibrary.open(junk)
    assert junk.read_bytes().startswith(b"hello")
    other = tmp_path / "other.db"
    conn = sqlite3.connect(other)
    conn.execute("CREATE TABLE people (name TEXT)")
    conn.close()
    with pytest.raises(LibraryFileError, match="not an optlib library"):
        OptionLibrary.open(other)
    with pytest.raises(LibraryFileError, match="directory"):
        OptionLibrary.open(tmp_path)


def test_readonly_refuses_writes(db_file):
    with OptionLibrary.open(db_file) as lib:
        lib.add("a", env="e", kind="scripted")
        # a read-only reader while a writer holds the file open (WAL)
        with OptionLibrary.open(db_file, readonly=True) as ro:
            assert ro.get("a").version == 1
            with pytest.raises(ReadOnlyError, match="read-only"):
                ro.add("b", env="e", kind="scripted")
            with pytest.raises(ReadOnlyError):
                ro.set_alias("a", "x")
            with pytest.raises(sqlite3.OperationalError):
                ro.conn.execute("DELETE FROM options")
    with OptionLibrary.open(db_file) as lib:
        assert lib.count() == 1


def test_in_memory_library():
    with OptionLibrary.open(":memory:") as lib:
        lib.add("a", env="e", kind="neural")
        assert lib.get("a").ref == "a@1" and lib.schema_version == SCHEMA_VERSION
    with pytest.raises(LibraryFileError):
        OptionLibrary.open(":memory:", readonly=True)
