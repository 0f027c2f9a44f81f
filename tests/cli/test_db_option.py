"""The library file comes from the subcommand's --db, then `optlib --db`, then OPTLIB_DB."""

import json

from optlib.cli.main import main


def test_group_level_db_option(tmp_path, capsys):
    db = tmp_path / "g.db"
    assert main(["--db", str(db), "init"]) == 0
    capsys.readouterr()
    assert main(["--db", str(db), "ls", "--env", "craftworld", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 15


def test_subcommand_db_wins_and_env_var_is_the_fallback(tmp_path, capsys, monkeypatch):
    a, b = tmp_path / "a.db", tmp_path / "b.db"
    assert main(["init", "--db", str(a)]) == 0
    monkeypatch.setenv("OPTLIB_DB", str(a))
    capsys.readouterr()
    assert main(["ls", "--json"]) == 0  # from OPTLIB_DB
    assert len(json.loads(capsys.readouterr().out)) == 57
    assert main(["--db", str(b), "ls", "--db", str(a), "--json"]) == 0  # own --db wins
    assert len(json.loads(capsys.readouterr().out)) == 57
    assert main(["--db", str(b), "ls"]) == 2  # b does not exist: one-line error, exit 2
    assert "does not exist" in capsys.readouterr().err
    assert not b.exists()
