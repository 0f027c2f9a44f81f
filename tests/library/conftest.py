"""Fixtures of the library tests: a filled library and a snapshot of every row in a file."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from optlib.library import OptionLibrary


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
