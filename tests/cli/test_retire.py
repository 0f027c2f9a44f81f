"""`optlib retire`: out of `ls`, listed by `ls --retired` and `ls --all` with why and when,
shown by `show`, back with `--undo`; every bad input exits 2 with one line and changes nothing."""

from __future__ import annotations

import json

import pytest

from optlib.cli.main import main
from optlib.library.retirement import MAX_REASON

from .conftest import run, snapshot


def test_retire_list_show_and_undo(capsys, filled):
    db = str(filled)
    rc, out, _ = run(capsys, "retire", "get_wood", "--reason", "copies an older one", "--db", db)
    assert rc == 0 and out.strip() == "get_wood@2 retired; get_wood@latest -> get_wood@1"
    rc, out, _ = run(capsys, "ls", "--db", db, "--json")
    assert [r["ref"] for r in json.loads(out)] == ["get_wood@1", "make_plank@1", "pickup_mug@1"]
    assert all(r["retired"] is None for r in json.loads(out))
    rc, out, _ = run(capsys, "ls", "--retired", "--db", db, "--json")
    (row,) = json.loads(out)
    assert row["ref"] == "get_wood@2" and row["retired"]["reason"] == "copies an older one"
    rc, out, _ = run(capsys, "ls", "--all", "--db", db)
    lines = out.splitlines()
    assert lines[0].split()[-1] == "retired"
    assert [ln.split()[0] for ln in lines[2:]][:2] == ["get_wood@1", "get_wood@2"]
    assert lines[2].rstrip().endswith("-") and lines[3].rstrip().endswith("copies an older one")
    rc, out, _ = run(capsys, "show", "get_wood@2", "--db", db)
    assert out.splitlines()[-1].endswith("Z copies an older one")
    rc, out, _ = run(capsys, "retire", "get_wood@2", "--undo", "--db", db, "--json")
    assert rc == 0 and json.loads(out) == {"ref": "get_wood@2", "latest": "get_wood@2"}
    rc, out, _ = run(capsys, "ls", "--db", db)
    assert "retired" not in out.splitlines()[0]  # nothing retired: no such column
    rc, out, _ = run(capsys, "retire", "make_plank", "--db", db)
    assert out.strip() == "make_plank@1 retired; make_plank has no version left in service"


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["retire", "get_wood@1"], "already retired"),
        (["retire", "get_wood@2", "--undo"], "is not retired"),
        (["retire", "get_wood@1", "--undo", "--reason", "x"], "--undo takes none"),
        (["retire", "get_wood@9"], "not found"),
        (["retire", "nope"], "unknown option"),
        (["retire", "get_wood", "--reason", "x" * (MAX_REASON + 1)], "at most"),
    ],
)
def test_bad_input_exit_2_one_line_unchanged(capsys, filled, args, match):
    assert main(["retire", "get_wood@1", "--db", str(filled)]) == 0
    capsys.readouterr()
    before = snapshot(filled)
    rc, out, err = run(capsys, *args, "--db", str(filled))
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("optlib: error: "), err
    assert match in lines[0], lines[0]
    assert snapshot(filled) == before


def test_a_missing_library_is_not_created(capsys, tmp_path):
    rc, _, err = run(capsys, "retire", "get_wood", "--db", str(tmp_path / "none.db"))
    assert rc == 2 and "does not exist" in err and not (tmp_path / "none.db").exists()


def test_lineage_marks_a_retired_ancestor(capsys, filled):
    assert main(["retire", "get_wood@1", "--db", str(filled)]) == 0
    rc, out, _ = run(capsys, "lineage", "make_plank", "--db", str(filled))
    marked = [ln for ln in out.splitlines() if "(retired)" in ln]
    assert rc == 0 and marked and all("get_wood@1" in ln for ln in marked)
    rc, out, _ = run(capsys, "lineage", "make_plank", "--db", str(filled), "--json")
    tree = json.loads(out)
    assert "retired" not in tree and tree["parents"][0] == {**tree["parents"][0], "retired": True}
