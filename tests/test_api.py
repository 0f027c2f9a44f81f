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
    # the family as the CLI names it, however it was written (before: "CRAFTWORLD" came back)
    assert optlib.retrieve(db, "CRAFTWORLD", "plank", seed=3) == got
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


_TRAIN = {"env": "craftworld", "task": "plank", "options": ["get_wood"], "store": False}


@pytest.mark.parametrize(
    "kw, needle",
    [
        (dict(seeds=10**6), "seeds must be in [1, 100]"),  # it ran until killed
        (dict(seeds=True), "seeds must be an integer, got True"),  # it named workers
        (dict(seeds=1.5), "seeds must be an integer"),
        (dict(seed_start=None), "seed_start must be an integer"),
        (dict(env=3), "env must be a string"),  # an AttributeError in the catalog
        (dict(options=5), "options must be option names"),
        (dict(out=5), "out must be a path"),
        (dict(overrides="lr=0.1"), "overrides must be a dict"),  # read a letter at a time
        (dict(base="no"), "base must be True or False"),
        (dict(resume="no", out="x"), "resume must be True or False"),
        (dict(options=["get_wood", "get_wood@1"]), "are the same option"),
    ],
)
def test_train_checks_its_arguments_as_the_cli_does(tmp_path, kw, needle):
    db = tmp_path / "lib.db"
    optlib.init(db)
    args = {**_TRAIN, **kw}
    before = db.read_bytes()
    with pytest.raises(InvalidInputError) as exc:
        optlib.train(db, args.pop("env"), args.pop("task"), steps=100, **args)
    assert needle in str(exc.value) and db.read_bytes() == before


def test_train_out_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "text.txt").write_text("notes\n")
    with pytest.raises(InvalidInputError, match="is a file, not a folder"):
        optlib.train(None, "craftworld", "plank", steps=100, store=False, out=tmp_path / "text.txt")


def test_train_records_are_json_with_numpy_ints_and_no_episode():
    import numpy as np

    run = optlib.train(None, "craftworld", "plank", steps=np.int64(100), store=False, workers=1)
    # no finished episode: None, as the CLI's JSON prints it, not NaN
    assert run["seeds"][0]["final_mean_reward"] is None and run["mean_final_reward"] is None
    assert run["steps"] == 100 and type(run["steps"]) is int
    json.dumps(run, allow_nan=False)


@pytest.mark.parametrize(
    "call, needle",
    [
        (lambda db: optlib.fit_index(db, "craftworld", tasks=10**9), "tasks must be in"),
        (lambda db: optlib.fit_index(db, "craftworld", tasks=2.7), "tasks must be an integer"),
        (lambda db: optlib.fit_index(db, "craftworld", dim=5000), "dim must be in [1, 4096]"),
        (lambda db: optlib.fit_index(db, "craftworld", seed=-1), "seed must be in"),
        (lambda db: optlib.retrieve(db, "craftworld", "plank", seed=1.5), "seed must be an int"),
        (lambda db: optlib.retrieve(db, "craftworld", "plank", threshold="x"), "finite number"),
        (lambda db: optlib.retrieve(db, "craftworld", "plank", dedupe="no"), "True or False"),
        (lambda db: optlib.retrieve(db, "craftworld", "plank", exclude=5), "option names"),
        (lambda db: optlib.annex(db, 1, worlds=10**9), "worlds must be in [1, 10000]"),
        (lambda db: optlib.annex(db, 1, worlds=0), "worlds must be in"),
        (lambda db: optlib.annex(db, 1, force="no"), "force must be True or False"),
        (lambda db: optlib.run_stream(5), "stream must be a stream file"),
        (lambda db: optlib.run_stream("demo-stream", seeds=0), "seeds must be in"),
        (lambda db: optlib.run_stream("demo-stream", resume="no"), "True or False"),
        # the retrieval rule's range, retrieving or not (before: accepted without retrieve)
        (lambda db: optlib.train(db, "craftworld", "plank", top_p=5), "top-p must be in (0, 1]"),
        (lambda db: optlib.open_library(db, create="no"), "create must be True or False"),
        (lambda db: optlib.open_library(db, readonly=1), "readonly must be True or False"),
    ],
)
def test_the_api_checks_counts_flags_and_types(tmp_path, call, needle):
    db = tmp_path / "lib.db"
    optlib.init(db)
    before = db.read_bytes()
    with pytest.raises(InvalidInputError) as exc:
        call(db)
    assert needle in str(exc.value) and db.read_bytes() == before


def test_retrieve_refuses_an_unknown_or_foreign_exclude(tmp_path):
    db = tmp_path / "lib.db"
    optlib.init(db)
    optlib.fit_index(db, "craftworld", tasks=30, epochs=1, eval_tasks=5)
    with pytest.raises(NotFoundError):
        optlib.retrieve(db, "craftworld", "plank", exclude=["nonexistent"])
    with pytest.raises(InvalidInputError, match="'pickup_egg' is a kitchen option"):
        optlib.retrieve(db, "craftworld", "plank", exclude=["pickup_egg"])
    # a ref through an alias excludes the version it names, as a plain ref does
    with optlib.open_library(db) as lib:
        lib.set_alias("get_wood@1", "stable")

    def names(exclude):
        got = optlib.retrieve(db, "craftworld", "plank", dedupe=False, exclude=exclude)
        return {r["name"] for r in got["retrieved"]}

    assert "get_wood" in names([])
    for ref in ("get_wood", "get_wood@1", "get_wood@latest", "get_wood@stable"):
        assert "get_wood" not in names([ref]), ref


def test_train_refuses_a_read_only_or_closed_library_object(tmp_path):
    from optlib.library.errors import ReadOnlyError

    db = tmp_path / "lib.db"
    optlib.init(db)
    before = db.read_bytes()
    ro = optlib.open_library(db, readonly=True)
    with pytest.raises(ReadOnlyError, match="read-only"):  # before: it stored the runs anyway
        optlib.train(ro, "craftworld", "plank", options=["get_wood"], steps=100, workers=1)
    ro.close()
    with pytest.raises(InvalidInputError, match="is closed"):
        optlib.train(ro, "craftworld", "plank", options=["get_wood"], steps=100, workers=1)
    assert db.read_bytes() == before


def test_import_option_is_optlib_import_with_its_checks(tmp_path, capsys):
    import zipfile

    src, dst = tmp_path / "src.db", tmp_path / "dst.db"
    optlib.init(src)
    optlib.init(dst)
    with optlib.open_library(src) as lib:
        lib.add("chop", env="craftworld", kind="scripted", description="a copy")
        lib.export("chop", tmp_path / "chop.optlib")
    assert optlib.check_export(tmp_path / "chop.optlib")["name"] == "chop"
    rec = optlib.import_option(dst, tmp_path / "chop.optlib")
    assert rec["ref"] == "chop@1" and rec["description"] == "a copy"
    # what only the env layer knows is checked from Python too (lib.import_ alone skips it)
    bad = tmp_path / "bad.optlib"
    with zipfile.ZipFile(tmp_path / "chop.optlib") as z, zipfile.ZipFile(bad, "w") as out:
        m = json.loads(z.read("manifest.json"))
        m["option"].update(name="odd", abstraction="weird")
        body = json.dumps(m).encode()
        from optlib.library.tensors import sha256_hex

        out.writestr("manifest.json", body)
        out.writestr("manifest.sha256", sha256_hex(body))
    before = dst.read_bytes()
    with pytest.raises(InvalidInputError, match="unknown abstraction 'weird'"):
        optlib.import_option(dst, bad)
    assert dst.read_bytes() == before
    with pytest.raises(InvalidInputError, match="must be a path"):
        optlib.check_export(None)


def test_a_stored_run_records_its_agents_own_episodes_for_annex(tmp_path):
    # before: optlib train stored none, so annex walked the run's options to find its starts
    from optlib.adaptation.experience import ARTIFACT, load_experience

    db = tmp_path / "lib.db"
    optlib.init(db)
    run = optlib.train(db, "craftworld", "plank", options=["get_wood"], steps=600, workers=1,
                       overrides={"eval_episodes": 6, "log_every": 300})  # fmt: skip
    run_id = run["seeds"][0]["run_id"]
    flat = optlib.train(db, "craftworld", "plank", options=["get_wood"], base=False, steps=300,
                        workers=1, overrides={"eval_episodes": 2, "log_every": 300})  # fmt: skip
    with optlib.open_library(db, readonly=True) as lib:
        exp = load_experience(lib, run_id)
        assert exp is not None and exp.has_states and exp.n_episodes == 6
        assert ARTIFACT not in lib.get_run(flat["seeds"][0]["run_id"]).artifacts  # no base
