"""The store's own guard rails (the CLI sweep is tests/cli/test_bad_input_library.py): opening
never writes what it refuses, read-only opens never write, SQLite errors become one
LibraryFileError line, numbers stay within SQLite's int64."""

from __future__ import annotations

import hashlib
import os
import sqlite3

import pytest

from optlib.core.errors import InvalidInputError
from optlib.library import LibraryFileError, OptionLibrary, SchemaVersionError, parse_ref
from optlib.library.schema import MIGRATION_NAMES
from optlib.library.store import INT64_MAX

PAGE = 4096


def _digest(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def _made(db_file):
    with OptionLibrary.open(db_file) as lib:
        for i in range(40):
            lib.add(f"opt{i}", env="craftworld", kind="scripted", description="d" * 200)
    return db_file


@pytest.mark.parametrize(
    "make",
    [
        lambda p: p.write_bytes(b""),
        lambda p: sqlite3.connect(p).execute("VACUUM").connection.close(),
        lambda p: sqlite3.connect(p).execute("CREATE TABLE t (x)").connection.close(),
    ],
    ids=["zero_bytes", "no_tables", "foreign"],
)
@pytest.mark.parametrize("kwargs", [{"create": False}, {"readonly": True}])
def test_refused_files_are_left_as_they_were(tmp_path, make, kwargs):
    p = tmp_path / "x.db"
    make(p)
    before = _digest(p)
    with pytest.raises(LibraryFileError, match="not an optlib library"):
        OptionLibrary.open(p, **kwargs)
    assert _digest(p) == before


def test_only_create_turns_an_empty_file_into_a_library(tmp_path):
    p = tmp_path / "x.db"
    p.write_bytes(b"")
    with OptionLibrary.open(p, create=True) as lib:
        assert lib.created and lib.count() == 0
    with OptionLibrary.open(p, create=False) as lib:
        assert not lib.created


def test_read_only_open_never_writes(db_file):
    _made(db_file)
    before = _digest(db_file)
    with OptionLibrary.open(db_file, readonly=True) as lib:
        assert lib.count() == 40 and lib.verify() == []
    assert _digest(db_file) == before


def test_older_schema_is_named_for_reads_and_migrated_for_writes(db_file):
    _made(db_file)
    conn = sqlite3.connect(db_file)
    conn.execute("DELETE FROM migrations WHERE name = ?", (MIGRATION_NAMES[-1],))
    conn.execute(f"PRAGMA user_version = {len(MIGRATION_NAMES) - 1}")
    conn.commit()
    conn.close()
    old = len(MIGRATION_NAMES) - 1
    with pytest.raises(SchemaVersionError, match=f"schema v{old} .* older .*optlib migrate"):
        OptionLibrary.open(db_file, readonly=True)
    with OptionLibrary.open(db_file, create=False) as lib:
        assert lib.migrated_from == old and lib.count() == 40
    with OptionLibrary.open(db_file, create=False) as lib:
        assert lib.migrated_from is None


@pytest.mark.parametrize("fill", ["garbage", "zeros"])
def test_damage_is_one_line_and_write_opens_refuse_it(db_file, fill):
    _made(db_file)
    conn = sqlite3.connect(db_file)
    root = conn.execute("SELECT rootpage FROM sqlite_master WHERE name = 'options'").fetchone()[0]
    conn.close()
    with open(db_file, "r+b") as fh:
        fh.seek((root - 1) * PAGE)
        fh.write(os.urandom(PAGE) if fill == "garbage" else bytes(PAGE))
    before = _digest(db_file)
    with pytest.raises(LibraryFileError, match="damaged .*quick_check.*nothing was written"):
        OptionLibrary.open(db_file, quick_check=True)
    assert _digest(db_file) == before
    # a read that meets the damaged page: one LibraryFileError naming the file, not sqlite3's
    with pytest.raises(LibraryFileError, match="is damaged .*optlib check") as err:
        with OptionLibrary.open(db_file, readonly=True) as lib:
            lib.find()
    assert str(db_file) in str(err.value) and "\n" not in str(err.value)
    assert isinstance(err.value.__cause__, sqlite3.DatabaseError)
    with OptionLibrary.open(db_file, readonly=True) as lib:
        problems = lib.verify()  # reports, never raises
    assert problems and all("\n" not in p for p in problems)
    assert _digest(db_file) == before


@pytest.mark.parametrize(
    ("ref", "match"),
    [
        (f"a@{INT64_MAX + 1}", "beyond"),
        ("a@" + "9" * 5000, "beyond"),
        ("a@\u0661", "ASCII digits"),
        ("a@\u00b2", "ASCII digits"),
        ("a@\uff11", "ASCII digits"),
        ("a@0", "start at 1"),
        ("a" * 100_000, "malformed"),
    ],
)
def test_refs_beyond_int64_or_not_ascii_are_malformed(ref, match):
    with pytest.raises(InvalidInputError, match=match) as err:
        parse_ref(ref)
    assert len(str(err.value)) < 300


def test_ints_beyond_int64_are_refused_before_sqlite(db_file):
    with OptionLibrary.open(db_file) as lib:
        assert parse_ref(f"a@{INT64_MAX}") == ("a", INT64_MAX, None)
        for kwargs in ({"seed": 2**63}, {"steps": 2**64}, {"run_id": -(2**63) - 1}):
            with pytest.raises(InvalidInputError, match="out of range"):
                lib.add("a", env="e", kind="scripted", lineage=kwargs)
        with pytest.raises(InvalidInputError, match="out of range"):
            lib.get_run(2**70)
        with pytest.raises(InvalidInputError, match="out of range"):
            lib.add_run(kind="t", env="e", task=None, config={}, seed=10**30)
        assert lib.count() == 0


@pytest.mark.parametrize(
    "path",
    ["", "x\x00y", ":memory:", "n" * 300 + ".db"],
    ids=["empty", "nul", "memory-readonly", "too-long"],
)
def test_unusable_paths(tmp_path, path):
    with pytest.raises(LibraryFileError):
        OptionLibrary.open(tmp_path / path if path.startswith("n") else path, readonly=True)


def test_fifo_and_loop_are_refused_without_blocking(tmp_path):
    os.mkfifo(tmp_path / "f.db")
    os.symlink(tmp_path / "b", tmp_path / "a")
    os.symlink(tmp_path / "a", tmp_path / "b")
    with pytest.raises(LibraryFileError, match="FIFO"):
        OptionLibrary.open(tmp_path / "f.db")
    with pytest.raises(LibraryFileError, match="symlink loop"):
        OptionLibrary.open(tmp_path / "a")


@pytest.mark.parametrize(
    "kw",
    [
        {"description": "\udc80"},
        {"tags": ["\udc80"]},
        {"metadata": {"a": "\udc80"}},
        {"lineage": {"task": "\udc80"}},
        {"lineage": {"note": "\udc80"}},
    ],
    ids=["description", "tag", "metadata", "lineage task", "lineage extra"],
)
def test_a_lone_surrogate_is_refused_and_nothing_written(lib, kw):
    # before: the description and the task raised UnicodeEncodeError from SQLite, while tags,
    # metadata and lineage extras were stored as JSON escapes of no character
    before = len(lib.find())
    with pytest.raises(InvalidInputError, match="lone surrogate"):
        lib.add("sx", env="craftworld", kind="scripted", **kw)
    assert len(lib.find()) == before
    lib.add("sx", env="craftworld", kind="scripted", description="fine \U0001f600", tags=["é"])


def test_an_env_written_as_no_command_reads_it_is_refused(lib):
    # before: import kept "CraftWorld", a family of its own that `ls --env CraftWorld` (read as
    # craftworld) never listed and no command could train with
    with pytest.raises(InvalidInputError, match="write 'craftworld'"):
        lib.add("x", env="CraftWorld", kind="scripted")
    with pytest.raises(InvalidInputError, match="write 'craftworld'"):
        lib.add("x", env="craft_world", kind="scripted")
    assert lib.find(name="x") == []
