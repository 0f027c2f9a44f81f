"""``optlib train`` end to end on a tiny budget: JSON out, runs stored, bad input exits 2."""

from __future__ import annotations

import json

import pytest

from optlib.cli.main import main


@pytest.fixture
def made_db(db_file, capsys):
    """A library made by ``optlib init`` (only init creates one); its output is not the test's."""
    assert main(["init", "--db", str(db_file)]) == 0
    capsys.readouterr()
    return db_file


def test_train_json_stores_runs(tmp_path, capsys, made_db):
    out = tmp_path / "out"
    rc = main(
        [
            "train",
            "--env",
            "craftworld",
            "--task",
            "plank",
            "--options",
            "get_wood",
            "--steps",
            "300",
            "--seeds",
            "2",
            "--workers",
            "1",
            "--out",
            str(out),
            "--set",
            "eval_episodes=2",
            "--set",
            "log_every=100",
            "--db",
            str(made_db),
            "--json",
        ]
    )
    assert rc == 0
    payload = json.loads(capsys.readouterr().out)
    assert [s["seed"] for s in payload["seeds"]] == [0, 1]
    assert (out / "curve.png").exists() and (out / "seed0" / "progress.csv").exists()
    from optlib.library import OptionLibrary

    with OptionLibrary.open(made_db) as lib:
        run = lib.get_run(payload["seeds"][1]["run_id"])
        assert run.config["options"] == ["get_wood"] and run.seed == 1
        seg = lib.run_artifact(run.id, "base_segments")
        assert seg["start_obs"].shape[1] == 2091
        assert set(lib.run_artifact(run.id, "base_actor")) >= {"net.0.weight", "net.4.bias"}


def test_bad_option_exits_2(capsys, made_db):
    rc = main(
        [
            "train",
            "--env",
            "craftworld",
            "--task",
            "plank",
            "--options",
            "get_unobtainium",
            "--steps",
            "10",
            "--db",
            str(made_db),
        ]
    )
    assert rc == 2
    assert "get_unobtainium" in capsys.readouterr().err


def test_bad_task_and_field_exit_2(capsys, made_db):
    assert main(["train", "--env", "craftworld", "--task", "nope", "--db", str(made_db)]) == 2
    assert "nope" in capsys.readouterr().err
    assert (
        main(
            [
                "train",
                "--env",
                "craftworld",
                "--task",
                "plank",
                "--set",
                "bogus=1",
                "--db",
                str(made_db),
            ]
        )
        == 2
    )
    assert "bogus" in capsys.readouterr().err


def test_ray_without_ray_is_a_clear_error(capsys, made_db):
    import importlib.util

    if importlib.util.find_spec("ray") is not None:
        return  # ray present: the executor is usable, nothing to check here
    rc = main(
        [
            "train",
            "--env",
            "craftworld",
            "--task",
            "plank",
            "--options",
            "get_wood",
            "--steps",
            "50",
            "--executor",
            "ray",
            "--db",
            str(made_db),
        ]
    )
    assert rc == 2
    assert "ray" in capsys.readouterr().err


def test_set_overrides_are_coerced_to_the_field_type():
    from optlib.cli.train import parse_overrides
    from optlib.core.errors import InvalidInputError

    got = parse_overrides(("lr=5e-5", "base_lr=1e-3", "num_envs=4", "base=false"))
    assert got == {"lr": 5e-5, "base_lr": 1e-3, "num_envs": 4, "base": False}
    with pytest.raises(InvalidInputError, match="expected an integer"):
        parse_overrides(("num_envs=x",))


def test_set_takes_dotted_names_and_the_flat_ones():
    from optlib.cli.train import parse_overrides
    from optlib.core.errors import InvalidInputError

    got = parse_overrides(("sil.batch=16", "sil_updates=2", "run.log_every=500", "offpolicy=true"))
    assert got == {
        "sil.batch": 16,
        "sil.updates": 2,
        "run.log_every": 500,
        "offpolicy.enabled": True,
    }
    assert parse_overrides(("base_lr_final=5e-5",)) == {"schedule.base_lr_final": 5e-5}
    for bad, match in [
        ("sil.bogus=1", "no such config field"),
        ("fused=false", "no such config field"),
        ("run.seed=3", "--seed-start"),
        ("seed=3", "--seed-start"),
        ("passes.epochs=x", "expected an integer"),
    ]:
        with pytest.raises(InvalidInputError, match=match):
            parse_overrides((bad,))


def test_preset_tuned_is_recorded_and_unknown_preset_exits_2(tmp_path, capsys, made_db):
    from optlib.adaptation.config import PRESETS, stored_field

    args = ["train", "--env", "craftworld", "--task", "plank", "--options", "get_wood"]
    small = ["--steps", "100", "--workers", "1", "--set", "eval_episodes=1", "--no-store"]
    rc = main([*args, *small, "--preset", "tuned", "--set", "base_lr=0.002", "--json"])
    assert rc == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["preset"] == "tuned"
    config = payload["config"]
    assert config["base_lr"] == 0.002  # --set wins over the preset
    assert config["masks"]["unavailable"] is True  # saved nested, by the dotted names
    for key in ("mask_unavailable", "base_ent_coef", "gae_lambda"):
        assert stored_field(config, key) == PRESETS["tuned"][key]
    assert main([*args, *small, "--preset", "fast"]) == 2
    assert "unknown preset 'fast' (known: default, tuned, thesis)" in capsys.readouterr().err


def _train(db, *args):
    base = ["train", "--env", "craftworld", "--task", "plank", "--db", str(db)]
    return main([*base, "--steps", "100", "--set", "eval_episodes=1", *args])


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err
    return err


@pytest.mark.parametrize(
    ("env", "task", "option", "family"),
    [
        ("craftworld", "plank", "pickup_egg", "kitchen"),
        ("kitchen", "put_egg_on_plate-v000", "get_wood", "craftworld"),
        ("minigrid", "GoToObj", "get_wood", "craftworld"),
    ],
)
def test_another_familys_option_is_refused(capsys, made_db, env, task, option, family):
    """A library option of another env family would read states this env lacks (it crashed
    with an AttributeError deep in the option): refused up front, naming both families."""
    argv = ["train", "--env", env, "--task", task, "--options", option, "--db", str(made_db)]
    assert main([*argv, "--steps", "100", "--no-store"]) == 2
    assert f"'{option}' is a {family} option, not a {env} one" in _one_error_line(capsys)


def test_resume_with_nothing_to_resume_is_refused(tmp_path, capsys, made_db):
    """``--resume`` on a folder with no checkpoint used to start afresh, silently."""
    (tmp_path / "foreign" / "seed0").mkdir(parents=True)
    (tmp_path / "foreign" / "readme").write_text("someone's notes\n")
    for folder in ("missing", "foreign"):
        out = tmp_path / folder
        assert _train(made_db, "--out", str(out), "--resume", "--no-store") == 2
        assert f"nothing to resume in {out}" in _one_error_line(capsys)
    assert not (tmp_path / "missing").exists()


def test_resume_names_what_differs_from_the_checkpoint(tmp_path, capsys, made_db):
    out = tmp_path / "run"
    assert _train(made_db, "--out", str(out), "--no-store") == 0
    capsys.readouterr()
    assert _train(made_db, "--out", str(out), "--resume", "--no-store", "--seeds", "2") == 0
    capsys.readouterr()  # seed 1 had no checkpoint beside seed 0's: it started afresh
    argv = ["--out", str(out), "--resume", "--no-store", "--set", "lr=0.001"]
    assert _train(made_db, *argv) == 2
    err = _one_error_line(capsys)
    assert "another config (lr: " in err and " there, 0.001 here); resume with that" in err
    # starting afresh over it would overwrite its checkpoint and curves: refused
    assert _train(made_db, "--out", str(out), "--no-store") == 2
    assert f"{out / 'seed0'} holds a run's checkpoint: --resume" in _one_error_line(capsys)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--options", ","], "--options ',' names no option"),
        (["--options", " , "], "names no option"),
        (["--top-p", "0.5"], "--top-p is the cut of --retrieve"),
    ],
)
def test_flags_that_would_be_ignored_are_refused(capsys, made_db, args, message):
    assert _train(made_db, *args, "--no-store") == 2
    assert message in _one_error_line(capsys)


def test_no_finished_episode_gives_no_mean(capsys, made_db):
    """100 steps of 10 envs end no 100-step episode: no data, not a mean of 0.000."""
    assert _train(made_db, "--no-store", "--json") == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["mean_final_reward"] is None and payload["std_final_reward"] is None
    assert _train(made_db, "--no-store") == 0
    assert "mean final reward n/a (no episode finished)" in capsys.readouterr().out
