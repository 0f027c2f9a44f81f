"""Roles and recorded evaluations: defaults, versions, sources, append-only evaluations, the
migration from schema 3 (a file of the last schema reads as before), bad input."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.library import OptionLibrary, ReadOnlyError

from .conftest import older_file, open_migrated


@pytest.fixture
def lib(db_file):
    with OptionLibrary.open(db_file) as lib:
        lib.add("get_wood", env="craftworld", kind="scripted")
        lib.add("get_wood", env="craftworld", kind="scripted")
        lib.add(
            "wood_copy",
            env="craftworld",
            kind="neural",
            metadata={"evaluation": {"training_starts": {"success": 0.8}}},
        )
        lib.add("get_iron", env="craftworld", kind="scripted")
        yield lib


def test_default_role_is_the_name(lib):
    assert lib.roles() == {
        "get_wood@1": "get_wood",
        "get_wood@2": "get_wood",
        "wood_copy@1": "wood_copy",
        "get_iron@1": "get_iron",
    }
    rec = lib.role_records(["get_wood"])["get_wood@2"]
    assert rec == {
        "role": "get_wood",
        "source": "name",
        "evidence": {},
        "from": None,
        "updated_at": None,
    }


def test_set_role_replace_and_clear(lib):
    assert lib.set_role("wood_copy", "get_wood", source="keys", evidence={"agreement": 0.97}) == (
        "wood_copy@1"
    )
    rec = lib.role_records(["wood_copy@1"])["wood_copy@1"]
    assert rec["role"] == "get_wood" and rec["source"] == "keys" and rec["from"] == "wood_copy@1"
    assert rec["evidence"] == {"agreement": 0.97}
    lib.set_role("wood_copy@1", "chopping")  # declared replaces it
    assert lib.roles(["wood_copy"]) == {"wood_copy@1": "chopping"}
    assert lib.clear_role("wood_copy") is True and lib.clear_role("wood_copy") is False
    assert lib.roles(["wood_copy"]) == {"wood_copy@1": "wood_copy"}


def test_versions_share_the_newest_recorded_role(lib):
    lib.set_role("get_wood@1", "chopping")
    assert lib.roles(["get_wood@1", "get_wood@2"]) == {
        "get_wood@1": "chopping",
        "get_wood@2": "chopping",
    }
    assert lib.role_records(["get_wood@2"])["get_wood@2"]["from"] == "get_wood@1"
    lib.set_role("get_wood@2", "logging")  # its own row wins over the other version's
    assert lib.roles(["get_wood@1", "get_wood@2"]) == {
        "get_wood@1": "chopping",
        "get_wood@2": "logging",
    }
    lib.add("get_wood", env="craftworld", kind="scripted")  # @3: the newest recorded role
    assert lib.roles(["get_wood@3"]) == {"get_wood@3": "logging"}


def test_evaluations_latest_wins_and_are_immutable(lib):
    assert lib.success() == {
        "get_wood@1": None,
        "get_wood@2": None,
        "wood_copy@1": 0.8,  # annexation's record in the metadata
        "get_iron@1": None,
    }
    run = lib.add_run(kind="eval", env="craftworld", task=None, config={})
    first = lib.record_evaluation("get_wood", 0.9, episodes=100, source="eval", run_id=run)
    lib.record_evaluation("get_wood@2", 0.95)
    lib.record_evaluation("wood_copy", 0.6)  # a recorded evaluation beats the metadata's
    assert lib.success(["get_wood@2", "wood_copy", "get_wood@1"]) == {
        "get_wood@2": 0.95,
        "wood_copy@1": 0.6,
        "get_wood@1": None,  # success is per version
    }
    evs = lib.evaluations("get_wood@2")
    assert [e["success"] for e in evs] == [0.9, 0.95] and evs[0]["id"] == first
    assert evs[0]["episodes"] == 100 and evs[0]["run_id"] == run and evs[0]["source"] == "eval"
    with pytest.raises(sqlite3.IntegrityError, match="immutable"):
        lib.conn.execute("UPDATE option_evaluations SET success = 0.1")


@pytest.mark.parametrize(
    "call, err, needle",
    [
        (lambda lib: lib.set_role("nope", "x"), NotFoundError, "nope"),
        (lambda lib: lib.set_role("get_wood", "two words"), InvalidInputError, "role"),
        (lambda lib: lib.set_role("get_wood", ""), InvalidInputError, "role"),
        (lambda lib: lib.set_role("get_wood", "x", source="oracle"), InvalidInputError, "source"),
        (lambda lib: lib.set_role("get_wood", "x", evidence=[1]), InvalidInputError, "dict"),
        (lambda lib: lib.set_role("get_wood@x!", "x"), InvalidInputError, "get_wood"),
        (lambda lib: lib.roles("get_wood"), InvalidInputError, "list"),
        (lambda lib: lib.record_evaluation("get_wood", 1.5), InvalidInputError, r"\[0, 1\]"),
        (lambda lib: lib.record_evaluation("get_wood", float("nan")), InvalidInputError, "0, 1"),
        (lambda lib: lib.record_evaluation("get_wood", True), InvalidInputError, "number"),
        (lambda lib: lib.record_evaluation("get_wood", "0.5"), InvalidInputError, "number"),
        (lambda lib: lib.record_evaluation("get_wood", 0.5, episodes=-1), InvalidInputError, ">="),
        (lambda lib: lib.record_evaluation("get_wood", 0.5, run_id=999), NotFoundError, "999"),
        (lambda lib: lib.record_evaluation("nope", 0.5), NotFoundError, "nope"),
        (
            lambda lib: lib.record_evaluation("get_wood", 0.5, source="a b"),
            InvalidInputError,
            "source",
        ),
        (lambda lib: lib.evaluations("nope"), NotFoundError, "nope"),
    ],
)
def test_bad_input_writes_nothing(lib, call, err, needle):
    before = lib.table_counts()
    with pytest.raises(err, match=needle):
        call(lib)
    assert lib.table_counts() == before


def test_read_only_library_refuses_role_writes(db_file):
    OptionLibrary.open(db_file).close()
    with OptionLibrary.open(db_file) as lib:
        lib.add("a", env="e", kind="scripted")
    with OptionLibrary.open(db_file, readonly=True) as ro:
        assert ro.roles() == {"a@1": "a"} and ro.success() == {"a@1": None}
        with pytest.raises(ReadOnlyError):
            ro.set_role("a", "b")
        with pytest.raises(ReadOnlyError):
            ro.record_evaluation("a", 0.5)


def test_schema_3_file_is_migrated_and_reads_as_before(db_file):
    # a library of the previous schema with an option, a key and an index
    db = older_file(db_file, "0004_roles_evaluations")
    db.execute(
        "INSERT INTO options (name, version, env, kind, created_at) "
        "VALUES ('get_wood', 1, 'craftworld', 'scripted', 'then')"
    )
    db.execute(
        "INSERT INTO indexes (name, env, dim, created_at, updated_at) "
        "VALUES ('craftworld', 'craftworld', 2, 'then', 'then')"
    )
    db.execute(
        "INSERT INTO keys (index_name, option_id, dim, vector) VALUES ('craftworld', 1, 2, ?)",
        (np.array([1.0, 2.0], "<f4").tobytes(),),
    )
    db.close()
    with open_migrated(db_file, 3) as lib:
        assert lib.get("get_wood@1").created_at == "then"
        refs, keys = lib.keys("craftworld")
        assert refs == ["get_wood@1"] and keys.tolist() == [[1.0, 2.0]]
        assert lib.roles() == {"get_wood@1": "get_wood"} and lib.success() == {"get_wood@1": None}
    with OptionLibrary.open(db_file, readonly=True) as ro:
        assert ro.roles() == {"get_wood@1": "get_wood"}
