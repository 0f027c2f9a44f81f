"""Fixtures: libraries holding runs whose base network really does a subtask.

The base networks come from :mod:`optlib.annexation.imitation` (DAgger imitation of the env's
pre-encoded options, seconds instead of a long RL run); the stored runs have adaptation's
format. The stream test covers the real learning path.
"""

from __future__ import annotations

import pytest

from optlib.adaptation.config import for_env
from optlib.adaptation.networks import numpy_state_dict
from optlib.annexation.imitation import (
    add_imitation_run,
    imitation_actor,
    record_demonstration,
)
from optlib.envs.catalog import family
from optlib.library.store import OptionLibrary


@pytest.fixture(scope="session")
def plank_actor():
    return imitation_actor("plank", ["get_wood"])


@pytest.fixture
def plank_lib(tmp_path, plank_actor):
    """A library without use_workshop0, holding a plank run whose base network crafts planks
    (an imitation run: its segments and its recorded experience, the handover states)."""
    from optlib.streams import prepare_library

    lib = OptionLibrary.open(tmp_path / "lib.db")
    prepare_library(lib, "craftworld", ["use_workshop0"])
    segs, exp = record_demonstration(plank_actor, "plank", ["get_wood"])
    api = family("craftworld")
    cfg = for_env("craftworld", task="plank", options=["get_wood"], total_steps=1).to_dict()
    cfg["architecture"] = {"base_actor": plank_actor.architecture(), "obs_dim": api.OBS_DIM}
    cfg["imitation"] = {"of": ["use_workshop0"], "worlds": 200, "rounds": 3, "labels": 0}
    run = lib.add_run(
        kind="imitation",
        env="craftworld",
        task="plank",
        config=cfg,
        metrics={"steps": 0},
        seed=0,
        artifacts={
            "base_actor": numpy_state_dict(plank_actor),
            "base_segments": segs,
            "experience": exp.to_arrays(),
        },
    )
    yield lib, run
    lib.close()


@pytest.fixture(scope="session")
def imitation():
    """The helpers above (test modules cannot import conftest under --import-mode=importlib)."""
    from types import SimpleNamespace

    return SimpleNamespace(
        actor=imitation_actor,
        demonstration=record_demonstration,
        add_run=add_imitation_run,
    )
