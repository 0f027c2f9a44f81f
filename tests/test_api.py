"""The Python API (``import optlib``): the loop's verbs return the CLI's JSON records, and bad
input raises an OptlibError before anything is written."""

from __future__ import annotations

import json

import pytest

import optlib
from optlib.cli.main import main
from optlib.core.errors import InvalidInputError, NotFoundError, OptlibError


def test_version_and_families():
    from importlib.metadata import version

    assert optlib.__version__ == version("optlib")
    assert optlib.families()[:2] == ["craftworld", "kitchen"]


def test_init_is_optlib_init(tmp_path, capsys):
    rec = optlib.init(tmp_path / "a.db")
    assert rec["created"] and rec["options_by_env"]["craftworld"] == 15
    assert main(["init", "--db", str(tmp_path / "b.db"), "--json"]) == 0
    cli = json.loads(capsys.readouterr().out)
    assert {k: v for k, v in cli.items() if k != "db"} == {
        k: v for k, v in rec.items() if k != "db"
    }
    assert optlib.init(tmp_path / "a.db")["added"] == 0  # idempotent


def test_open_library_registers_the_builtins(tmp_path):
    with optlib.open_library(tmp_path / "lib.db") as lib:
        assert len(lib.find(env="kitchen")) == 42
    with optlib.open_library(tmp_path / "lib.db", readonly=True) as lib:
        assert lib.get("get_wood").kind == "scripted"
    with pytest.raises(OptlibError, match="does not exist"):
        optlib.open_library(tmp_path / "none.db", create=False)


def test_retrieve_matches_the_cli(tmp_path, capsys):
    db = str(tmp_path / "lib.db")
    optlib.init(db)
    fit = optlib.fit_index(db, "craftworld", tasks=60, epochs=2, eval_tasks=10)
    assert fit["index"] == "craftworld"
    got = optlib.retrieve(db, "craftworld", "plank", seed=3)
    assert main(["retrieve", "--env", "craftworld", "--task", "plank", "--seed", "3", "--db", db,
                 "--json"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out) == json.loads(json.dumps(got))
    with pytest.raises(OptlibError):
        optlib.retrieve(db, "craftworld", "plank", top_p=1.5)


def test_train_without_a_library(tmp_path):
    run = optlib.train(
        None,
        "craftworld",
        "plank",
        options=["get_wood", "use_workshop0"],
        base=False,
        steps=200,
        store=False,
        workers=1,
        overrides={"eval_episodes": 1, "log_every": 100},
    )
    assert run["options"] == ["get_wood", "use_workshop0"] and run["seeds"][0]["run_id"] is None


@pytest.mark.parametrize(
    "kw, err",
    [
        (dict(env="nope"), NotFoundError),
        (dict(task="nope"), NotFoundError),
        (dict(options=["no_such_option"]), NotFoundError),
        (dict(retrieve=True, options=["get_wood"]), InvalidInputError),
        (dict(store=True), InvalidInputError),
        (dict(overrides={"no_such_field": 1}), OptlibError),
    ],
)
def test_train_refuses_bad_input(kw, err):
    args = {"env": "craftworld", "task": "plank", "options": ["get_wood"], "store": False, **kw}
    with pytest.raises(err):
        optlib.train(None, args.pop("env"), args.pop("task"), steps=100, **args)


def test_annex_refuses_an_unknown_run(tmp_path):
    db = tmp_path / "lib.db"
    optlib.init(db)
    with pytest.raises(OptlibError):
        optlib.annex(db, 99)
