"""The minigrid family through the real CLI: ``optlib ls --env minigrid`` lists its options,
``optlib index fit --env minigrid --json`` reports held-out recall and set ratio, and without
the minigrid package the family is refused in one line (exit 2)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("minigrid")

from optlib.cli.main import main  # noqa: E402


def _json(capsys, *argv: str):
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def test_ls_and_index_fit(tmp_path, capsys):
    db = str(tmp_path / "lib.db")
    init = _json(capsys, "init", "--db", db, "--json")
    assert init["options_by_env"]["minigrid"] == 67
    rows = _json(capsys, "ls", "--env", "minigrid", "--db", db, "--json")
    names = {r["name"] for r in rows}
    assert len(rows) == 67 and {"drop", "open_red_door", "pick_up_grey_box"} <= names
    assert all(r["env"] == "minigrid" for r in rows)
    fit = _json(capsys, "index", "fit", "--env", "minigrid", "--tasks", "40", "--epochs", "2",
                "--eval-tasks", "6", "--db", db, "--json")  # fmt: skip
    assert fit["index"] == "minigrid" and fit["options"] == 67
    for split in ("unseen_seeds", "unseen_combos"):
        m = fit[split]
        assert m["tasks"] > 0 and 0.0 <= m["recall"] <= 1.0 and m["set_ratio"] >= 1.0
    got = _json(capsys, "retrieve", "--env", "minigrid", "--task", "UnlockPickup", "--top-k", "5",
                "--db", db, "--json")  # fmt: skip
    assert len(got["retrieved"]) == 5


def test_without_the_package_the_family_is_refused_in_one_line(tmp_path):
    # sys.modules[name] = None is Python's own way of making an import fail
    code = (
        "import sys; sys.modules['minigrid'] = None\n"
        "from optlib.cli.main import main\n"
        "from optlib.envs.catalog import families\n"
        "assert 'minigrid' not in families(), families()\n"
        "sys.exit(main(sys.argv[1:]))"
    )
    p = subprocess.run(
        [sys.executable, "-c", code, "envs", "tasks", "--env", "minigrid"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "OPTLIB_QUIET": "1"},
        timeout=120,
    )
    assert p.returncode == 2, p.stderr
    (line,) = p.stderr.strip().splitlines()
    assert "pip install 'optlib[minigrid]'" in line


def test_relocation_of_an_agent_with_no_free_cell_leaves_it_where_it_stands(capsys):
    # KeyCorridorS3R1's agent can end an option on an open door between a ball and a key, walls
    # above and below: no empty cell to move it to (before: ValueError "high <= 0", exit 1)
    argv = ["train", "--env", "minigrid", "--task", "KeyCorridorS3R1", "--steps", "600",
            "--relocate", "--options", "drop,pick_up_red_key,open_red_door,put_next_to_red_ball,"
            "go_to_red_door", "--no-store", "--json"]  # fmt: skip
    assert main(argv) == 0, capsys.readouterr().err
    assert json.loads(capsys.readouterr().out)["seeds"][0]["eval_success_rate"] is not None
