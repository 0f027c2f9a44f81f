"""`optlib runs`: every run, oldest first, with the options whose lineage names it; filters;
a kind, env or task that no run has is one line and exit 2."""

from __future__ import annotations

import json

from optlib.cli.main import main
from optlib.library import OptionLibrary

from .conftest import run


def test_runs_lists_each_run_with_what_it_left(capsys, filled):
    db = str(filled)
    with OptionLibrary.open(filled) as lib:
        fit = lib.add_run(kind="index-fit", env="craftworld", task=None, config={}, seed=0)
        lib.update_run(1, metrics={"steps": 500, "eval_success_rate": 0.875})
    rc, out, _ = run(capsys, "runs", "--db", db)
    lines = out.splitlines()
    assert rc == 0 and lines[0].split() == [
        "id", "kind", "env", "task", "seed", "status", "steps", "success", "created_at", "options"
    ]  # fmt: skip
    first = lines[2].split()
    assert first[:8] == ["1", "train", "craftworld", "plank", "7", "finished", "500", "0.875"]
    assert lines[2].endswith("get_wood@2") and lines[3].split()[:2] == [str(fit), "index-fit"]
    rc, out, _ = run(capsys, "runs", "--kind", "train", "--db", db, "--json")
    (got,) = json.loads(out)
    assert got["id"] == 1 and got["options"] == ["get_wood@2"] and got["config"] == {"lr": 1e-3}
    rc, out, _ = run(capsys, "runs", "--task", "plank", "--env", "craftworld", "--db", db)
    assert [ln.split()[0] for ln in out.splitlines()[2:]] == ["1"]


def test_a_filter_no_run_matches_is_one_line_listing_the_runs(capsys, filled):
    for flag, value, listed in (
        ("--kind", "trian", "train"),
        ("--env", "kitchen", "craftworld"),
        ("--task", "bed", "plank"),
    ):
        rc, out, err = run(capsys, "runs", flag, value, "--db", str(filled))
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and not out, err
        assert f"no run has {flag} '{value}'" in lines[0] and listed in lines[0]


def test_an_empty_library_lists_no_runs(capsys, tmp_path):
    db = str(tmp_path / "lib.db")
    assert main(["init", "--db", db]) == 0
    capsys.readouterr()
    rc, out, _ = run(capsys, "runs", "--db", db, "--json")
    assert rc == 0 and json.loads(out) == []
