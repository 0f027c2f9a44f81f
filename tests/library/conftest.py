"""Fixtures of the library tests: a filled library, a snapshot of every row in a file, and files
of an older schema (their migration tests)."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest
from sqlite_utils import Database

from optlib.library import SCHEMA_VERSION, OptionLibrary, SchemaVersionError
from optlib.library.schema import APPLICATION_ID, MIGRATION_NAMES, migrations


def older_file(path, before: str) -> Database:
    """A library file of the schema before migration ``before`` (the caller adds its rows and
    closes it)."""
    db = Database(path)
    migrations.apply(db, stop_before=before)
    db.execute(f"PRAGMA user_version = {MIGRATION_NAMES.index(before)}")
    db.execute(f"PRAGMA application_id = {APPLICATION_ID}")
    return db


def open_migrated(path, from_version: int) -> OptionLibrary:
    """The older file at ``path`` opened as a write opens it, once a read has refused it: the
    open migrates it to this schema, recording every migration."""
    with pytest.raises(SchemaVersionError, match="migrate"):
        OptionLibrary.open(path, readonly=True)
    lib = OptionLibrary.open(path)
    assert lib.migrated_from == from_version and lib.schema_version == SCHEMA_VERSION
    assert [m["name"] for m in lib.applied_migrations()] == list(MIGRATION_NAMES)
    return lib


def snapshot(path) -> list[str]:
    """Every schema item and row of the file (to check that a failed command changed nothing)."""
    conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        return list(conn.iterdump())
    finally:
        conn.close()


@pytest.fixture
def lib(db_file):
    with OptionLibrary.open(db_file) as lib:
        yield lib


@pytest.fixture
def filled(db_file):
    """A library with a small family: get_wood@1..2 (weights), make_plank@1 (child of both)."""
    with OptionLibrary.open(db_file) as lib:
        lib.add(
            "get_wood",
            env="craftworld",
            kind="scripted",
            description="walk to a tree and chop",
            tags=["resource"],
        )
        run = lib.add_run(kind="train", env="craftworld", task="plank", config={"lr": 1e-3}, seed=7)
        lib.add(
            "get_wood",
            env="craftworld",
            kind="neural",
            weights={"pi.w": np.arange(12, dtype=np.float32).reshape(3, 4), "pi.b": np.zeros(4)},
            lineage={
                "parents": ["get_wood@1"],
                "task": "plank",
                "run_id": run,
                "seed": 7,
                "steps": 500,
            },
            tags=["resource", "learned"],
        )
        lib.add(
            "make_plank",
            env="craftworld",
            kind="neural",
            weights={"w": np.ones((2, 2), dtype=np.float32)},
            lineage={"parents": ["get_wood@1", "get_wood@2"], "task": "plank", "steps": 900},
        )
        lib.add("pickup_mug", env="kitchen", kind="teleport", tags=["kitchen"])
    return db_file
