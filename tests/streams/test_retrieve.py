"""What a stream's task is offered: the exact version that retrieval chose is the one trained,
never the name's latest one (or, through ``optlib.train --retrieve``, the shipped option of
that name)."""

from __future__ import annotations

import numpy as np
import pytest

import optlib
from optlib.adaptation.neural_option import ACTOR_PREFIX, NeuralOption, load_option
from optlib.envs.catalog import family
from optlib.library import OptionLibrary
from optlib.retrieval.index import fit_index, retrieve, runnable_refs
from optlib.streams.retrieve import retrieve_options
from optlib.streams.spec import TaskSpec

TERMINATE = {"type": "conjunction", "literals": []}


def _neural_get_wood(lib) -> str:
    """A learned ``get_wood@2``: a real (untrained) policy over CraftWorld's observation."""
    env = family("craftworld").make_env("plank")
    d, a = env.observation_space.shape[0], env.action_space.n
    rng = np.random.default_rng(0)
    lib.add(
        "get_wood",
        env="craftworld",
        kind="neural",
        tags=["learned"],
        initiation=TERMINATE,
        termination=TERMINATE,
        weights={
            f"{ACTOR_PREFIX}0.weight": rng.standard_normal((16, d)).astype(np.float32) * 0.1,
            f"{ACTOR_PREFIX}0.bias": np.zeros(16, np.float32),
            f"{ACTOR_PREFIX}2.weight": rng.standard_normal((a, 16)).astype(np.float32) * 0.1,
            f"{ACTOR_PREFIX}2.bias": np.zeros(a, np.float32),
        },
    )
    refs, keys = lib.keys("craftworld")
    lib.set_keys("craftworld", {"get_wood@2": keys[refs.index("get_wood@1")]})  # same role
    return "get_wood@2"


@pytest.fixture
def db(tmp_path):
    path = tmp_path / "lib.db"
    with OptionLibrary.open(path) as lib:
        fit_index(lib, "craftworld", tasks=200, epochs=6, eval_tasks=20, seed=0)
        _neural_get_wood(lib)
    return path


def _wood(got):
    return [r for r in got if r.name == "get_wood"]


def test_the_version_retrieval_chose_is_the_one_loaded(db):
    spec = TaskSpec(task="plank")
    with OptionLibrary.open(db) as lib:
        assert lib.get("get_wood").ref == "get_wood@2"  # the latest is the learned one
        # the shipped version is the more reliable: retrieval answers the role with it
        lib.record_evaluation("get_wood@1", 0.97)
        lib.record_evaluation("get_wood@2", 0.2)
        got = retrieve(lib, "craftworld", "plank", seed=0)
        assert [r.ref for r in _wood(got)] == ["get_wood@1"] and _wood(got)[0].members == 2
        assert "get_wood" in runnable_refs(lib, got)  # the env builds it
        names, info = retrieve_options(lib, "craftworld", spec, 0)
        assert "get_wood" in names and info["refs"] == {"get_wood": "get_wood@1"}
        assert not isinstance(load_option(lib, info["refs"]["get_wood"]), NeuralOption)
        assert isinstance(load_option(lib, "get_wood"), NeuralOption)  # what by name gave
        # now the learned one is: it is loaded by its ref, never as the shipped get_wood
        lib.record_evaluation("get_wood@2", 0.99)
        got = retrieve(lib, "craftworld", "plank", seed=0)
        assert [r.ref for r in _wood(got)] == ["get_wood@2"]
        assert "get_wood@2" in runnable_refs(lib, got) and "get_wood" not in runnable_refs(lib, got)
        names, info = retrieve_options(lib, "craftworld", spec, 0)
        assert "get_wood" in names and "refs" not in info  # the latest: by name is the same


def test_train_retrieve_trains_the_learned_version_it_retrieved(db):
    with OptionLibrary.open(db) as lib:
        lib.record_evaluation("get_wood@2", 0.99)
    run = optlib.train(db, "craftworld", "plank", retrieve=True, steps=200, store=False, workers=1,
                       overrides={"eval_episodes": 1, "log_every": 100})  # fmt: skip
    wood = [r for r in run["retrieved"] if r["name"] == "get_wood"]
    assert [r["ref"] for r in wood] == ["get_wood@2"]
    assert "get_wood@2" in run["options"] and "get_wood" not in run["options"]
