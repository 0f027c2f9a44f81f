"""The inspection CLI: output, --json, and every bad input (exit 2, one line, nothing changed)."""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import sys

import numpy as np
import pytest

from optlib.cli.main import main
from optlib.core.errors import InvalidInputError
from optlib.library import SCHEMA_VERSION, OptionLibrary

from .conftest import snapshot


def run(capsys, *args):
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def fails(capsys, *args, match: str = ""):
    rc, out, err = run(capsys, *args)
    assert rc == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("optlib: error: "), err
    assert match.lower() in lines[0].lower(), lines[0]
    return lines[0]


def test_init_creates_and_is_idempotent(capsys, db_file):
    rc, out, _ = run(capsys, "init", "--db", str(db_file), "--json")
    assert rc == 0
    first = json.loads(out)
    assert first["created"] and first["schema_version"] == SCHEMA_VERSION
    rc, out, _ = run(capsys, "init", "--db", str(db_file), "--json")
    again = json.loads(out)
    assert not again["created"] and again["added"] == 0
    assert again["options_by_env"] == first["options_by_env"]
    rc, out, _ = run(capsys, "init", "--db", str(db_file))
    assert rc == 0 and "opened" in out


def test_db_from_environment(capsys, db_file, monkeypatch):
    monkeypatch.setenv("OPTLIB_DB", str(db_file))
    assert run(capsys, "init")[0] == 0
    assert db_file.exists()
    rc, out, _ = run(capsys, "ls", "--json")
    assert rc == 0 and isinstance(json.loads(out), list)


@pytest.mark.parametrize(
    "args",
    [
        ["ls"],
        ["show", "get_wood"],
        ["lineage", "get_wood"],
        ["alias", "get_wood", "x"],
        ["export", "get_wood", "out.zip"],
        ["import", "in.zip"],
        ["query", "SELECT 1"],
    ],
)
def test_missing_file_is_an_error_and_creates_nothing(capsys, db_file, args):
    fails(capsys, *args, "--db", str(db_file), match="does not exist")
    assert not db_file.exists()


def test_ls_and_show(capsys, filled):
    rc, out, _ = run(capsys, "ls", "--db", str(filled))
    assert rc == 0
    lines = out.splitlines()
    assert lines[0].split()[:3] == ["ref", "env", "kind"]
    assert [ln.split()[0] for ln in lines[2:]] == ["get_wood@2", "make_plank@1", "pickup_mug@1"]
    rc, out, _ = run(capsys, "ls", "--db", str(filled), "--env", "kitchen", "--json")
    assert [r["ref"] for r in json.loads(out)] == ["pickup_mug@1"]
    rc, out, _ = run(capsys, "ls", "--db", str(filled), "--kind", "neural", "--all", "--json")
    assert [r["ref"] for r in json.loads(out)] == ["get_wood@2", "make_plank@1"]
    rc, out, _ = run(capsys, "show", "get_wood@2", "--db", str(filled), "--json")
    shown = json.loads(out)
    assert shown["ref"] == "get_wood@2" and shown["aliases"] == ["latest"]
    assert shown["weights"]["tensors"]["pi.w"]["shape"] == [3, 4]
    assert shown["lineage"]["parents"] == ["get_wood@1"]
    rc, out, _ = run(capsys, "show", "get_wood@1", "--db", str(filled))
    assert rc == 0 and "walk to a tree and chop" in out and "weights             -" in out


def test_lineage_tree_parents_first(capsys, filled):
    rc, out, _ = run(capsys, "lineage", "make_plank", "--db", str(filled))
    assert rc == 0
    refs = [ln.strip().removeprefix("┌─ ").split()[0] for ln in out.splitlines()]
    assert refs[-1] == "make_plank@1"
    assert refs.index("get_wood@1") < refs.index("get_wood@2") < refs.index("make_plank@1")
    rc, out, _ = run(capsys, "lineage", "make_plank", "--db", str(filled), "--json")
    tree = json.loads(out)
    assert [p["ref"] for p in tree["parents"]] == ["get_wood@1", "get_wood@2"]


def test_alias_export_import(capsys, filled, tmp_path):
    rc, out, _ = run(capsys, "alias", "get_wood@1", "stable", "--db", str(filled))
    assert rc == 0 and out.strip() == "get_wood@stable -> get_wood@1"
    f = tmp_path / "wood.zip"
    rc, out, _ = run(capsys, "export", "get_wood@stable", str(f), "--db", str(filled))
    assert rc == 0 and f.exists()
    other = tmp_path / "other.db"
    OptionLibrary.open(other).close()  # empty: the name is new there, so the version is kept
    rc, out, _ = run(capsys, "import", str(f), "--db", str(other), "--json")
    assert rc == 0 and json.loads(out)["ref"] == "get_wood@1"
    rc, out, _ = run(capsys, "import", str(f), "--db", str(other))
    assert rc == 0 and out.strip() == f"imported {f} as get_wood@2"


def test_export_never_overwrites_without_force(capsys, filled, tmp_path):
    f = tmp_path / "kept.zip"
    f.write_bytes(b"someone's file")
    fails(capsys, "export", "get_wood", str(f), "--db", str(filled), match="exists")
    assert f.read_bytes() == b"someone's file"
    rc, _, _ = run(capsys, "export", "get_wood", str(f), "--force", "--db", str(filled))
    assert rc == 0 and f.read_bytes()[:2] == b"PK"  # now an export zip


def test_query_reads(capsys, filled):
    rc, out, _ = run(
        capsys,
        "query",
        "SELECT name, version FROM options ORDER BY id",
        "--db",
        str(filled),
        "--json",
    )
    assert rc == 0
    assert json.loads(out)[0] == {"name": "get_wood", "version": 1}
    rc, out, _ = run(capsys, "query", "SELECT option_id, data FROM weights", "--db", str(filled))
    assert rc == 0 and "<blob" in out
    # a name given twice keeps both values (before: the table showed 2 2, the JSON lost one)
    rc, out, _ = run(capsys, "query", "SELECT 1 AS a, 2 AS a", "--db", str(filled), "--json")
    assert rc == 0 and json.loads(out) == [{"a": 1, "a:2": 2}]
    rc, out, _ = run(capsys, "query", "SELECT 1 AS a, 2 AS a", "--db", str(filled))
    assert out.split("\n")[2].split() == ["1", "2"]


@pytest.mark.parametrize(
    ("sql", "match"),
    [
        ("DELETE FROM options", "read-only"),
        ("DROP TABLE options", "read-only"),
        ("UPDATE aliases SET alias = 'x'", "read-only"),
        ("INSERT INTO tasks (env, name, created_at) VALUES ('e', 't', 'now')", "read-only"),
        ("ATTACH DATABASE 'elsewhere.db' AS other", "read-only"),
        ("PRAGMA query_only = 0", "read-only"),
        ("PRAGMA user_version = 99", "read-only"),
        ("PRAGMA journal_mode = DELETE", "read-only"),
        ("VACUUM", "read-only"),
        ("CREATE TEMP TABLE t (x)", "read-only"),
        ("SELECT * FROM nosuch", "no such table"),
        ("SELECT 1; DELETE FROM options", "one statement"),
        ("SELEC 1", "syntax"),
        # nothing to run (before: ";" and a lone comment ran as nothing, "(no rows)", exit 0)
        (";", "the query is empty"),
        (" -- a comment", "the query is empty"),
        ("/* a comment */ ;", "the query is empty"),
    ],
)
def test_query_is_read_only(capsys, filled, tmp_path, monkeypatch, sql, match):
    monkeypatch.chdir(tmp_path)
    before = snapshot(filled)
    fails(capsys, "query", sql, "--db", str(filled), match=match)
    assert snapshot(filled) == before
    assert not (tmp_path / "elsewhere.db").exists()


def test_console_script_query_delete_deletes_nothing(filled):
    exe = shutil.which("optlib") or sys.executable
    cmd = [exe] if exe.endswith("optlib") else [exe, "-m", "optlib.cli.main"]
    p = subprocess.run(
        [*cmd, "query", "DELETE FROM options", "--db", str(filled)], capture_output=True, text=True
    )
    assert p.returncode == 2 and p.stdout == ""
    assert len(p.stderr.strip().splitlines()) == 1 and "read-only" in p.stderr
    with OptionLibrary.open(filled) as lib:
        assert lib.count() == 4


def _newer(path):
    conn = sqlite3.connect(path)
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 5}")
    conn.close()


def _corrupt_weights(path):
    conn = sqlite3.connect(path)
    conn.execute("DROP TRIGGER weights_immutable")
    conn.execute("UPDATE weights SET data = zeroblob(length(data))")
    conn.commit()
    conn.close()


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["show", "nosuch"], "unknown option 'nosuch'"),
        (["show", "get_wood@7"], "get_wood@7"),
        (["show", "get_wood@nope"], "no alias 'nope'"),
        (["show", "bad ref!"], "malformed option ref"),
        (["lineage", "get_wood@"], "malformed"),
        (["alias", "nosuch", "stable"], "unknown option"),
        (["alias", "get_wood", "9"], "invalid alias"),
        (["ls", "--kind", "magic"], "unknown option kind"),
        (["export", "nosuch", "x.zip"], "unknown option"),
        (["export", "get_wood", "no/such/dir/x.zip"], "does not exist"),
        (["import", "nosuch.zip"], "does not exist"),
    ],
)
def test_bad_input_exit_2_one_line_unchanged(capsys, filled, tmp_path, monkeypatch, args, match):
    monkeypatch.chdir(tmp_path)
    before = snapshot(filled)
    fails(capsys, *args, "--db", str(filled), match=match)
    assert snapshot(filled) == before


def test_damaged_files(capsys, filled, tmp_path):
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"\x00garbage" * 100)
    fails(capsys, "ls", "--db", str(junk), match="not an SQLite file")
    fails(capsys, "init", "--db", str(junk), match="not an SQLite file")
    f = tmp_path / "x.zip"
    assert run(capsys, "export", "get_wood@2", str(f), "--db", str(filled))[0] == 0
    f.write_bytes(f.read_bytes()[:-40])
    before = snapshot(filled)
    fails(capsys, "import", str(f), "--db", str(filled), match="truncated")
    assert snapshot(filled) == before
    _corrupt_weights(filled)
    before = snapshot(filled)
    fails(
        capsys,
        "export",
        "make_plank",
        str(tmp_path / "y.zip"),
        "--db",
        str(filled),
        match="checksum",
    )
    assert snapshot(filled) == before and not (tmp_path / "y.zip").exists()
    newer = tmp_path / "newer.db"
    OptionLibrary.open(newer).close()
    _newer(newer)
    fails(capsys, "ls", "--db", str(newer), match="newer than this optlib")


def test_check_verifies_every_blob(capsys, filled):
    rc, out, _ = run(capsys, "check", "--db", str(filled), "--json")
    assert rc == 0 and json.loads(out)["ok"] and json.loads(out)["rows"]["weights"] == 2
    _corrupt_weights(filled)
    before = snapshot(filled)
    line = fails(capsys, "check", "--db", str(filled), match="checksum mismatch")
    assert "get_wood@2" in line and "(and 1 more)" in line
    assert snapshot(filled) == before


def test_bench_library_small(capsys):
    rc, out, _ = run(capsys, "bench", "library", "--options", "300", "--dim", "16", "--json")
    assert rc == 0
    res = json.loads(out)
    assert res["options"] == 300 and res["dim"] == 16
    for k in ("insert_rate_per_s", "open_s", "keys_s", "get_p50_ms", "get_p99_ms"):
        assert res[k] > 0
    assert res["get_p50_ms"] <= res["get_p99_ms"]
    assert np.isfinite(res["file_mb"])


def test_check_flags_a_neural_option_without_weights(capsys, filled):
    with OptionLibrary.open(filled) as lib:
        lib.add("hollow", env="craftworld", kind="neural")  # the API keeps placeholders
    rc, out, _ = run(capsys, "check", "--db", str(filled), "--json")
    assert rc == 2 and json.loads(out)["problems"] == [
        "option hollow@1 is kind 'neural' but has no weights (it cannot be loaded)"
    ]
    fails(
        capsys, "check", "--db", str(filled), match="hollow@1 is kind 'neural' but has no weights"
    )


def test_latest_is_managed_and_cannot_be_set_by_hand(capsys, filled):
    before = snapshot(filled)
    fails(capsys, "alias", "get_wood@1", "latest", "--db", str(filled), match="managed by optlib")
    assert snapshot(filled) == before
    with OptionLibrary.open(filled) as lib:
        with pytest.raises(InvalidInputError, match="managed"):
            lib.set_alias("get_wood@1", "latest")
        assert lib.get("get_wood").ref == "get_wood@2"


@pytest.mark.parametrize(
    "sql", ["begin", "BEGIN IMMEDIATE", "commit", "END", "rollback", "savepoint s", "release s"]
)
def test_query_refuses_transaction_control(capsys, filled, sql):
    fails(capsys, "query", sql, "--db", str(filled), match="is transaction control")
    rc, out, _ = run(capsys, "query", "SELECT COUNT(*) AS n FROM options", "--db", str(filled))
    assert rc == 0 and "4" in out


def _scramble_cell_pointers(path) -> None:
    """Zero the cell pointers of one leaf page of the options table: SQLite's quick_check then
    reports one problem per cell, all in one newline-separated row."""
    conn = sqlite3.connect(path)
    root, size = conn.execute(
        "SELECT rootpage, (SELECT page_size FROM pragma_page_size) FROM sqlite_master "
        "WHERE name = 'options'"
    ).fetchone()
    conn.close()
    with open(path, "r+b") as fh:
        fh.seek((root - 1) * size)
        head = fh.read(12)
        assert head[0] == 5  # an interior page: its right-most child is a leaf
        leaf = int.from_bytes(head[8:12], "big")
        fh.seek((leaf - 1) * size)
        n = int.from_bytes(fh.read(8)[3:5], "big")
        fh.seek((leaf - 1) * size + 8)
        fh.write(b"\0" * (2 * n))


@pytest.mark.parametrize("cmd", ["migrate", "init"])
def test_a_damaged_file_is_one_short_line(capsys, db_file, cmd):
    with OptionLibrary.open(db_file) as lib, lib.transaction():
        for i in range(60):
            lib.add(f"o{i}", env="e", kind="scripted", description="d" * 40)
    _scramble_cell_pointers(db_file)
    line = fails(capsys, cmd, "--db", str(db_file), match="is damaged (quick_check: ")
    assert len(line) < 400 and "more problems)" in line and "***" not in line


def test_lineage_of_a_deep_chain_prints_as_text_and_json(tmp_path, capsys):
    import json

    from optlib.cli.main import main
    from optlib.library import OptionLibrary

    db = tmp_path / "l.db"
    with OptionLibrary.open(db) as lib, lib.transaction():
        lib.add("c0", env="craftworld", kind="scripted")
        for i in range(1, 1500):
            lib.add(f"c{i}", env="craftworld", kind="scripted", lineage={"parents": [f"c{i - 1}"]})
    assert main(["lineage", "c1499", "--db", str(db)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1500 and lines[-1].startswith("c1499@1")
    assert main(["lineage", "c1499", "--db", str(db), "--json"]) == 0
    text = capsys.readouterr().out
    assert text.count('"ref"') == 1500 and '"c0@1"' in text  # (deeper than json.loads reads)
    assert main(["show", "c1499", "--db", str(db), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["lineage"]["parents"] == ["c1498@1"]


def test_check_finds_a_key_holding_nan(capsys, filled):
    # before: `check` said ok, and every retrieval of the index then failed on NaN scores
    import sqlite3

    with OptionLibrary.open(filled) as lib:
        lib.set_keys("craftworld", {"get_wood@1": np.ones(4, np.float32)})
    with sqlite3.connect(filled) as conn:  # one value edited outside optlib
        conn.execute("UPDATE keys SET vector = ?", (np.array([1, np.nan, 1, 1], "<f4").tobytes(),))
    line = fails(capsys, "check", "--db", str(filled), match="holds NaN or inf")
    assert "key of get_wood@1 in index 'craftworld'" in line


def test_show_gives_the_role_and_success_that_retrieval_reads(capsys, filled):
    with OptionLibrary.open(filled) as lib:
        lib.set_role("get_wood@1", "chop")
        lib.record_evaluation("get_wood@2", 0.75, episodes=40)
    rc, out, _ = run(capsys, "show", "get_wood@2", "--db", str(filled))
    lines = {ln[:19].strip(): ln[20:] for ln in out.splitlines()}
    assert rc == 0 and lines["role"] == "chop (declared, of get_wood@1)"
    assert lines["success"] == "0.750"
    rc, out, _ = run(capsys, "show", "make_plank", "--db", str(filled), "--json")
    got = json.loads(out)
    assert got["role"]["role"] == "make_plank" and got["role"]["source"] == "name"
    assert got["success"] is None and got["retired"] is None
