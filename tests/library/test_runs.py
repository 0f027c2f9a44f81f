"""Runs and run artifacts."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.core.errors import InvalidInputError, NotFoundError


def test_run_life_cycle(lib):
    rid = lib.add_run(
        kind="train", env="craftworld", task="plank", config={"lr": 0.01}, seed=3, status="running"
    )
    run = lib.get_run(rid)
    assert (run.kind, run.env, run.task, run.seed, run.status) == (
        "train",
        "craftworld",
        "plank",
        3,
        "running",
    )
    assert run.config == {"lr": 0.01} and run.metrics == {} and run.code_version
    lib.update_run(rid, metrics={"return": 1.5})
    lib.update_run(rid, metrics={"steps": 100}, status="finished")
    run = lib.get_run(rid)
    assert run.metrics == {"return": 1.5, "steps": 100} and run.status == "finished"
    other = lib.add_run(kind="index", env="kitchen", task=None, config={})
    assert [r.id for r in lib.runs()] == [rid, other]
    assert [r.id for r in lib.runs(kind="index")] == [other]
    assert [r.id for r in lib.runs(env="craftworld")] == [rid]


def test_artifacts(lib):
    ck = {"w": np.arange(6, dtype=np.float32).reshape(2, 3)}
    rid = lib.add_run(kind="train", env="e", task=None, config={}, artifacts={"checkpoint": ck})
    np.testing.assert_array_equal(lib.run_artifact(rid, "checkpoint")["w"], ck["w"])
    lib.add_run_artifacts(rid, {"final": {"v": np.ones(2)}})
    assert lib.get_run(rid).artifacts == ("checkpoint", "final")
    with pytest.raises(NotFoundError, match="artifact"):
        lib.run_artifact(rid, "nope")


@pytest.mark.parametrize(
    "kwargs",
    [
        {"status": "done"},
        {"config": [1, 2]},
        {"metrics": {"loss": float("nan")}},
        {"seed": 1.5},
        {"kind": ""},
        {"artifacts": {"ck": {"w": np.array([np.inf])}}},
    ],
)
def test_bad_runs_write_nothing(lib, kwargs):
    args = {"kind": "train", "env": "e", "task": None, "config": {}, **kwargs}
    with pytest.raises(InvalidInputError):
        lib.add_run(**args)
    assert lib.runs() == []


def test_bad_run_updates(lib):
    rid = lib.add_run(kind="train", env="e", task=None, config={})
    with pytest.raises(NotFoundError):
        lib.update_run(rid + 1, status="failed")
    with pytest.raises(InvalidInputError):
        lib.update_run(rid, status="weird")
    with pytest.raises(NotFoundError):
        lib.get_run(rid + 1)
    assert lib.get_run(rid).status == "finished"
