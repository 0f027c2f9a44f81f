"""``optlib index ...``, ``optlib retrieve`` and ``optlib bench retrieval`` end to end."""

import json

import pytest

from optlib.cli.main import main


def run(capsys, *argv):
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.fixture(scope="module")
def fitted_db(tmp_path_factory):
    db = str(tmp_path_factory.mktemp("cli") / "lib.db")
    assert main(["init", "--db", db]) == 0  # only init creates a library
    rc = main(
        [
            "index",
            "fit",
            "--env",
            "craftworld",
            "--tasks",
            "120",
            "--epochs",
            "3",
            "--eval-tasks",
            "40",
            "--db",
            db,
            "--json",
        ]
    )
    assert rc == 0
    return db


def test_fit_json_and_table(fitted_db, capsys):
    rc, out, _ = run(capsys, "index", "show", "--env", "craftworld", "--db", fitted_db, "--json")
    assert rc == 0
    shown = json.loads(out)
    assert shown["options"] == 15 and shown["dim"] == 64
    for split in ("unseen_seeds", "unseen_combos"):
        m = shown["metrics"][split]
        assert {"recall", "precision", "mean_set", "mean_needed", "set_ratio"} <= set(m)
    rc, out, _ = run(capsys, "index", "show", "--env", "craftworld", "--db", fitted_db)
    assert rc == 0 and "unseen_seeds" in out and "set_ratio" in out


def test_retrieve_json_and_table(fitted_db, capsys):
    rc, out, _ = run(
        capsys,
        "retrieve",
        "--env",
        "craftworld",
        "--task",
        "plank",
        "--seed",
        "3",
        "--top-k",
        "4",
        "--db",
        fitted_db,
        "--json",
    )
    assert rc == 0
    res = json.loads(out)
    assert len(res["retrieved"]) == 4
    assert {"name", "ref", "version", "prob", "needed"} <= set(res["retrieved"][0])
    assert sum(r["needed"] for r in res["retrieved"]) <= 2
    rc, out, _ = run(
        capsys, "retrieve", "--env", "craftworld", "--task", "plank", "--db", fitted_db
    )
    assert rc == 0 and "needed" in out and "@1" in out


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["retrieve", "--env", "craftworld", "--task", "plank", "--top-p", "1.5"], "top-p"),
        (["retrieve", "--env", "craftworld", "--task", "plank", "--top-p", "0"], "top-p"),
        (["retrieve", "--env", "craftworld", "--task", "nothing"], "nothing"),
        (["retrieve", "--env", "kitchen", "--task", "put_egg_on_plate-v000"], "no index"),
        (["retrieve", "--env", "craftworld", "--task", "plank", "--exclude", "nope"], "nope"),
        (["retrieve", "--env", "craftworld", "--task", "plank", "--exclude", "a b"], "a b"),
        (["retrieve", "--env", "craftworld", "--task", "plank", "--exclude", ","], "names no"),
        (
            ["retrieve", "--env", "craftworld", "--task", "plank", "--exclude", "pickup_egg"],
            "'pickup_egg' is a kitchen option, not a craftworld one",
        ),
        (["index", "roles", "--env", "kitchen"], "no index"),
        (
            [
                "retrieve",
                "--env",
                "craftworld",
                "--task",
                "plank",
                "--top-k",
                "2",
                "--top-p",
                "0.5",
            ],
            "only one",
        ),
    ],
)
def test_bad_input_exits_2_with_one_line(fitted_db, capsys, argv, needle):
    rc, out, err = run(capsys, *argv, "--db", fitted_db)
    assert rc == 2
    assert needle in err and len(err.strip().splitlines()) == 1
    assert out == ""


def test_roles_and_one_option_per_role(fitted_db, capsys):
    from optlib.library import OptionLibrary

    args = ["--env", "craftworld", "--task", "plank", "--seed", "3", "--top-k", "15", "--db"]
    rc, out, _ = run(capsys, "retrieve", *args, fitted_db, "--json")
    base = json.loads(out)["retrieved"]
    assert rc == 0 and len(base) == 15 and all(r["members"] == 1 for r in base)
    # a copy of the top option, declared to do what it does, with a better record
    top = base[0]
    with OptionLibrary.open(fitted_db) as lib:
        refs, keys = lib.keys("craftworld")
        lib.add("twin", env="craftworld", kind="neural")
        lib.set_keys("craftworld", {"twin": keys[refs.index(top["ref"])]})
        lib.set_role("twin", top["role"])
        lib.record_evaluation("twin", 0.99)
    rc, out, _ = run(capsys, "retrieve", *args, fitted_db, "--json")
    got = json.loads(out)["retrieved"]
    assert rc == 0 and len(got) == 15  # 15 roles, not 16 options
    assert got[0]["ref"] == "twin@1" and got[0]["role"] == top["role"] and got[0]["members"] == 2
    assert got[0]["success"] == 0.99 and [r["ref"] for r in got[1:]] == [r["ref"] for r in base[1:]]
    rc, out, _ = run(
        capsys,
        "retrieve",
        *args[:-3],
        "--top-k",
        "16",
        "--all-options",
        "--db",
        fitted_db,
        "--json",
    )
    assert rc == 0 and {r["ref"] for r in json.loads(out)["retrieved"]} == {
        *(r["ref"] for r in base),
        "twin@1",
    }
    rc, out, _ = run(capsys, "retrieve", *args, fitted_db, "--exclude", "twin", "--json")
    assert rc == 0 and json.loads(out)["retrieved"][0]["ref"] == top["ref"]
    rc, out, _ = run(capsys, "index", "roles", "--env", "craftworld", "--db", fitted_db, "--json")
    roles = json.loads(out)
    assert rc == 0 and roles["options"] == 16 and roles["roles"] == 15
    assert sorted((r["ref"], r["source"], r["preferred"]) for r in roles["rows"]) == sorted(
        [(top["ref"], "name", False), ("twin@1", "declared", True)]
    )
    rc, out, _ = run(capsys, "index", "roles", "--env", "craftworld", "--all", "--db", fitted_db)
    assert rc == 0 and "16 options in 15 roles" in out and out.count("@1") == 16


def test_retrieve_without_a_library_file(tmp_path, capsys):
    rc, _, err = run(
        capsys,
        "retrieve",
        "--env",
        "craftworld",
        "--task",
        "plank",
        "--db",
        str(tmp_path / "missing.db"),
    )
    assert rc == 2 and err.strip()


def test_bench_retrieval_json(capsys):
    rc, out, _ = run(capsys, "bench", "retrieval", "--options", "20000", "--repeats", "3", "--json")
    assert rc == 0
    res = json.loads(out)
    assert res["options"] == 20000 and res["threads"]["OPENBLAS_NUM_THREADS"] == "1"
    f32 = res["backends"]["float32"]
    assert f32["median_ms"] > 0 and f32["recall_of_hot"] == 1.0 and f32["mean_set"] >= 5
    if "median_ms" in res["backends"].get("int8", {}):
        i8 = res["backends"]["int8"]
        assert i8["same_set_as_float32"] == 1.0 and i8["kernel"].startswith("numkong")
        assert 0 < i8["logit_error_max"] <= i8["logit_error_bound_max"] < 1
        assert len(i8["logits_sha256"]) == 64


@pytest.mark.parametrize(
    "argv, needle",
    [
        (
            ["index", "scale", "--env", "craftworld", "--sizes", "15,20", "--kind", "realistic"],
            "a realistic craftworld library holds at least 60 options",  # an AssertionError
        ),
        (["index", "scale", "--env", "kitchen", "--sizes", "15,20"], "holds its 42 options"),
        (["index", "continual", "--env", "craftworld", "--png", "c.txt"], "expected a .png"),
        (["bench", "retrieval", "--options", "50", "--top-p", "nan"], "not a finite number"),
    ],
)
def test_scale_continual_and_bench_refuse_in_one_line(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err and "Traceback" not in err
