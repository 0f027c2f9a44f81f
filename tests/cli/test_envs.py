"""`optlib envs ...` and `optlib bench env` through the real CLI entry point."""

from __future__ import annotations

import json

import pytest

from optlib.cli.main import main


def test_tasks_and_options_json(capsys):
    assert main(["envs", "tasks", "--env", "craftworld", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["gym_id"] == "optlib/CraftWorld-v0" and len(out["tasks"]) == 25
    assert main(["envs", "options", "--env", "craftworld", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 15 and rows[0]["name"] == "get_wood"


def test_plan_and_render(capsys):
    assert main(["envs", "plan", "--env", "craftworld", "--task", "bridge", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["plans"][0] == ["get_wood", "get_iron", "use_workshop2"]
    assert main(["envs", "render", "--env", "craftworld", "--task", "bridge", "--seed", "2"]) == 0
    assert "goal=bridge" in capsys.readouterr().out


def test_bench_env_json(capsys):
    code = main(
        ["bench", "env", "--env", "craftworld", "--steps", "200", "--sizes", "1,4", "--json"]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["env"] == "craftworld" and [b["num_envs"] for b in out["batched"]] == [1, 4]


@pytest.mark.parametrize("family", ["craftworld", "kitchen", "minigrid"])
def test_bench_env_prints_its_table_for_every_family(family, capsys):
    sizes = [] if family == "minigrid" else ["--sizes", "1"]  # minigrid has no batched env
    assert main(["bench", "env", "--env", family, "--steps", "200", *sizes]) == 0
    out = capsys.readouterr().out
    assert "single" in out and "targets: " in out and "{" not in out  # a line, not a dict
    if family == "craftworld":  # the batched SMDP layer against as many single envs
        assert "batched / single" in out
        assert "single >= 30000 steps/s" in out
    if family == "minigrid":
        assert "teleported options" in out and "targets: none set" in out


def test_bench_env_refuses_sizes_a_family_cannot_batch(capsys):
    assert main(["bench", "env", "--env", "minigrid", "--steps", "200", "--sizes", "1,2"]) == 2
    assert "minigrid env family has no batched env" in capsys.readouterr().err


@pytest.mark.parametrize("sizes", ["1,,2", "2,2", "1,"])
def test_size_lists_refuse_empty_items_and_repeats(sizes, capsys):
    assert main(["bench", "env", "--env", "craftworld", "--steps", "200", "--sizes", sizes]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--sizes" in err


def test_bad_input_exits_2(capsys):
    assert main(["envs", "plan", "--env", "craftworld", "--task", "pizza"]) == 2
    assert "unknown CraftWorld task 'pizza'" in capsys.readouterr().err
    assert main(["envs", "tasks", "--env", "minecraft"]) == 2
    assert "unknown env 'minecraft'" in capsys.readouterr().err
    assert main(["bench", "env", "--env", "craftworld", "--sizes", "0"]) == 2


def test_returns_json(capsys):
    assert (
        main(
            [
                "envs",
                "returns",
                "--env",
                "craftworld",
                "--task",
                "plank",
                "--episodes",
                "3",
                "--json",
            ]
        )
        == 0
    )
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["task"] == "plank" and rows[0]["solved"] == 3 and 0 < rows[0]["mean_return"] < 1
    # a task given twice is measured once, as optimum does (before: its row twice)
    argv = ["envs", "returns", "--env", "craftworld", "--task", "plank", "--task", "plank"]
    assert main([*argv, "--episodes", "2", "--json"]) == 0
    assert [r["task"] for r in json.loads(capsys.readouterr().out)] == ["plank"]


def test_optimum_json_and_its_bad_input(capsys):
    args = ["envs", "optimum", "--env", "craftworld", "--task", "plank", "--episodes", "4"]
    assert main([*args, "--options", "get_wood,use_workshop0", "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert 0.9 < row["with_options"] < row["primitive"] == 1.0  # R_av: a base step is undiscounted
    assert 5 < row["shortest_steps"] < 30
    assert main([*args, "--options", "get_nope"]) == 2
    assert main(["envs", "optimum", "--env", "craftworld", "--task", "nope"]) == 2
    assert main(["envs", "optimum", "--env", "kitchen"]) == 2
    assert "no primitive search" in capsys.readouterr().err


def test_optimum_searches_a_repeated_task_once_and_refuses_empty_options(capsys):
    argv = ["envs", "optimum", "--env", "craftworld", "--task", "plank", "--episodes", "2"]
    assert main([*argv, "--task", "plank", "--json"]) == 0
    assert [r["task"] for r in json.loads(capsys.readouterr().out)] == ["plank"]
    assert main([*argv, "--options", ""]) == 2
    assert "names no option" in capsys.readouterr().err
