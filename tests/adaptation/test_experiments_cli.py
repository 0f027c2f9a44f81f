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


def test_kitchen_settings_filter_and_resume(tmp_path, capsys):
    task = "put_egg_on_countertop-v000"
    args = ["experiment", "kitchen", "--tasks", task, "--settings", "HRL-N", "--steps", "100"]
    more = ["--workers", "1", "--out", str(tmp_path), "--set", "eval_episodes=1", "--json"]
    assert main([*args, *more]) == 0
    first = json.loads(capsys.readouterr().out)
    assert [r["setting"] for r in first["rows"]] == [f"{task} HRL-N"]
    # the random agent chooses as the trained one does: HRL-N has no base network, so no masks
    from optlib.adaptation.kitchen_experiment import kitchen_reference, kitchen_rows

    exact = next(r for r in kitchen_rows([task]) if r.label.endswith("HRL-N"))
    unmasked = kitchen_reference(task, tuple(exact.options), False, False)
    assert first["rows"][0]["random_reward"] == unmasked["random_reward"]
    assert unmasked != kitchen_reference(task, tuple(exact.options), False, True)
    csv = (tmp_path / "row0" / "seed0" / "progress.csv").read_bytes()
    # a finished run is only evaluated again: the same figures, the log not rewritten
    assert main([*args, *more, "--resume"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["rows"] == first["rows"]
    assert (tmp_path / "row0" / "seed0" / "progress.csv").read_bytes() == csv
    assert main(["experiment", "kitchen", "--settings", "HRL-Half", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown Kitchen setting(s) HRL-Half" in err and len(err.strip().splitlines()) == 1
    assert main(["experiment", "kitchen", "--settings", "HRL-N", "--adapt-only"]) == 2
    assert "no Kitchen setting left" in capsys.readouterr().err


def test_unknown_preset_and_field_exit_2(capsys):
    assert main(["experiment", "table2", "--preset", "fast"]) == 2
    assert "unknown preset 'fast'" in capsys.readouterr().err
    assert main(["experiment", "kitchen", "--set", "no_such_field=1"]) == 2
    assert "no_such_field" in capsys.readouterr().err


def test_tuned_preset_per_env_family():
    from optlib.adaptation.config import PRESETS, canonical, for_env, preset

    # the presets spell the flat names; preset() gives them by their dotted homes
    assert preset("tuned", "kitchen") == canonical({**PRESETS["tuned"], "ent_coef": 0.01})
    craft = preset("tuned", "craftworld")
    assert craft == {
        **canonical(PRESETS["tuned"]),
        "masks.repeated_noop": True,
        "schedule.base_ent_coef_final": 0.0,
        "passes.epochs": 2,
        "schedule.base_lr_final": 3e-4,
    }
    assert "ent_coef" not in craft
    assert for_env("kitchen", **preset("tuned", "kitchen")).ent_coef == 0.01
    assert for_env("kitchen", **preset("thesis", "kitchen")).ent_coef == 0.5


def test_table2_rows_outside_the_table_exit_2(capsys):
    assert main(["experiment", "table2", "--rows", "9", "--steps", "100"]) == 2
    assert "Table 2 has rows 0-7, not 9" in capsys.readouterr().err
    assert main(["experiment", "table2", "--rows", "one"]) == 2
    assert "--rows takes a comma list of integers" in capsys.readouterr().err


def test_kitchen_reference_is_chance_and_the_optimum():
    from optlib.adaptation.kitchen_experiment import kitchen_reference, kitchen_rows

    task = "put_egg_on_countertop-v000"
    rows = {r.label.split()[-1]: r for r in kitchen_rows([task])}
    adapt = rows["HRL-ADAPT_N-1"]
    ref = kitchen_reference(adapt.task, tuple(adapt.options), True, True, episodes=4)
    assert 0.0 <= ref["random_success"] <= 1.0
    # the optimum: every step costs 0.002 after the +1, and a perfect base network plays the
    # missing option step by step
    assert 0.9 < ref["optimum"] < 1.0
    assert ref["random_reward"] < ref["optimum"]
    exact = rows["HRL-N"]
    teleport = kitchen_reference(exact.task, tuple(exact.options), False, True, episodes=4)
    assert teleport["optimum"] >= ref["optimum"]  # nothing missing: no steps to walk


def test_table2_resume_goes_on_from_the_checkpoints(tmp_path, capsys):
    """A killed Table 2 run goes on with ``--resume``: finished runs are only evaluated again,
    and the table is the one an unbroken run prints."""
    args = ["experiment", "table2", "--rows", "0", "--seeds", "1", "--steps", "300"]
    more = ["--workers", "1", "--oracle-worlds", "2", "--set", "eval_episodes=2", "--json"]
    assert main([*args, *more, "--out", str(tmp_path / "a")]) == 0
    first = json.loads(capsys.readouterr().out)
    assert (tmp_path / "a" / "row0" / "seed0" / "checkpoint.safetensors").is_file()
    assert first["rows"][0]["ours"] != 0  # a row that learns something, not a trivial zero
    assert main([*args, *more, "--out", str(tmp_path / "a"), "--resume"]) == 0
    again = json.loads(capsys.readouterr().out)

    def same(rows):  # the seconds of a resumed run add the moment it took to find it done
        return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]

    assert same(again["rows"]) == same(first["rows"])
    # a tuning run names its seeds: seed 100's run is its own folder, with its own figures
    assert main([*args, *more, "--out", str(tmp_path / "b"), "--seed-start", "100"]) == 0
    tuning = json.loads(capsys.readouterr().out)
    assert tuning["seed_start"] == 100 and first["seed_start"] == 0
    assert (tmp_path / "b" / "row0" / "seed100" / "checkpoint.safetensors").is_file()
    assert not (tmp_path / "b" / "row0" / "seed0").exists()


def test_kitchen_default_adds_the_base_networks_extensions_to_tuned():
    """The Kitchen's default (chosen on seed 100): ``tuned`` plus self-imitation, a second pass
    and the base network's schedules; no move masks (no moves) and no symmetries (none known)."""
    from optlib.adaptation.config import for_env, preset

    tuned = for_env("kitchen", **preset("tuned", "kitchen"))
    default = for_env("kitchen", **preset("default", "kitchen"))
    assert default.sil.enabled and default.passes.epochs == 2
    assert default.schedule.base_ent_coef_final == 0.0 and default.schedule.base_lr_final == 3e-4
    assert not (default.masks.backtrack or default.masks.repeated_noop or default.symmetric.enabled)
    assert (
        default.replace(sil={"enabled": False}, passes={"epochs": 1}, schedule=tuned.schedule)
        == tuned
    )


def test_a_family_declares_its_default_agent_through_its_hook():
    """``agent_presets`` (envs.contract.OPTIONAL): MiniGrid's measured best agent is its
    ``default``; a family without the hook gets the shared presets as they are."""
    import pytest

    pytest.importorskip("minigrid")
    from optlib.adaptation.config import PRESETS, canonical, for_env, preset

    default = for_env("minigrid", **preset("default", "minigrid"))
    assert default.masks.repeated_noop and default.masks.backtrack and default.sil.enabled
    assert preset("tuned", "minigrid") == canonical(PRESETS["tuned"])
    # docs/envs/minigrid.md's commands spell it out: --preset tuned and three --set flags
    spelt = {"mask_repeated_noop": True, "mask_backtrack": True, "base_sil": True}
    assert for_env("minigrid", **preset("tuned", "minigrid"), **spelt) == default
    assert preset("thesis", "minigrid") == canonical(PRESETS["thesis"])


def test_an_empty_out_is_refused(capsys):
    """``--out ''`` wrote into the current folder's default experiments/out/."""
    argv = ["experiment", "table2", "--seeds", "1", "--steps", "50", "--rows", "0", "--out", ""]
    assert main(argv) == 2
    assert "--out '' names no folder" in capsys.readouterr().err


def test_resume_with_nothing_to_resume_is_refused(tmp_path, capsys):
    """``experiment table2 --resume`` on a folder with no checkpoint started afresh (with no
    ``--out``: the whole default experiment), where ``optlib train --resume`` refuses."""
    argv = ["experiment", "table2", "--seeds", "1", "--steps", "50", "--rows", "0", "--resume"]
    assert main([*argv, "--out", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert f"nothing to resume in {tmp_path / 'none'}" in err and err.count("\n") == 1
    assert not (tmp_path / "none").exists()
