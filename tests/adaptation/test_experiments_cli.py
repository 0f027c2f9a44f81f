"""``optlib experiment``: presets and overrides reach every row; bad ones exit 2 before training."""

from __future__ import annotations

import json

from optlib.cli.main import main


def test_kitchen_adapt_only_with_preset_runs_only_base_rows(tmp_path, capsys):
    task = "put_egg_on_countertop-v000"
    args = ["experiment", "kitchen", "--tasks", task, "--adapt-only", "--steps", "200"]
    more = ["--workers", "1", "--out", str(tmp_path), "--preset", "tuned"]
    rc = main([*args, *more, "--set", "eval_episodes=1", "--set", "log_every=100", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["preset"] == "tuned"
    assert [r["setting"] for r in res["rows"]] == [f"{task} HRL-ADAPT_N-1"]
    assert all(r["base"] for r in res["rows"])
    rc = main([*args, *more, "--seed-start", "3", "--set", "eval_episodes=1", "--json"])
    assert rc == 0 and (tmp_path / "row0" / "seed3" / "progress.csv").is_file()
    capsys.readouterr()


def test_unknown_preset_and_field_exit_2(capsys):
    assert main(["experiment", "table2", "--preset", "fast"]) == 2
    assert "unknown preset 'fast'" in capsys.readouterr().err
    assert main(["experiment", "kitchen", "--set", "no_such_field=1"]) == 2
    assert "no_such_field" in capsys.readouterr().err


def test_tuned_preset_per_env_family():
    from optlib.adaptation.config import PRESETS, for_env, preset

    assert preset("tuned", "kitchen") == {**PRESETS["tuned"], "ent_coef": 0.01}
    craft = preset("tuned", "craftworld")
    assert craft == {
        **PRESETS["tuned"],
        "mask_repeated_noop": True,
        "base_ent_coef_final": 0.0,
        "base_epochs": 2,
        "base_lr_final": 3e-4,
    }
    assert "ent_coef" not in craft
    assert for_env("kitchen", **preset("tuned", "kitchen")).ent_coef == 0.01
    assert for_env("kitchen", **preset("thesis", "kitchen")).ent_coef == 0.5
