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
    from optlib.envs.catalog import families, family

    shipped = sum(len(family(f).option_names()) for f in families())  # every family's options
    a, b = tmp_path / "a.db", tmp_path / "b.db"
    assert main(["init", "--db", str(a)]) == 0
    monkeypatch.setenv("OPTLIB_DB", str(a))
    capsys.readouterr()
    assert main(["ls", "--json"]) == 0  # from OPTLIB_DB
    assert len(json.loads(capsys.readouterr().out)) == shipped
    assert main(["--db", str(b), "ls", "--db", str(a), "--json"]) == 0  # own --db wins
    assert len(json.loads(capsys.readouterr().out)) == shipped
    assert main(["--db", str(b), "ls"]) == 2  # b does not exist: one-line error, exit 2
    assert "does not exist" in capsys.readouterr().err
    assert not b.exists()


def test_empty_and_in_memory_db_are_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for argv in (
        ["ls", "--db", ""],
        ["--db", "", "ls"],
        ["init", "--db", ":memory:"],
        ["--db", ":memory:", "alias", "get_wood", "x"],
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and ("empty" in err[0] or "vanishes" in err[0]), err
    monkeypatch.setenv("OPTLIB_DB", ":memory:")
    assert main(["ls"]) == 2
    assert "vanishes" in capsys.readouterr().err
    # an empty OPTLIB_DB counts as unset: ./optlib.db
    monkeypatch.setenv("OPTLIB_DB", "")
    assert main(["init"]) == 0 and (tmp_path / "optlib.db").exists()
    assert list(tmp_path.iterdir()) == [tmp_path / "optlib.db"]


def test_only_init_creates_a_library(tmp_path, capsys):
    db = tmp_path / "new.db"
    for argv in (["ls"], ["alias", "get_wood", "x"], ["migrate"], ["check"]):
        assert main([*argv, "--db", str(db)]) == 2
        assert "optlib init" in capsys.readouterr().err
    assert main(["--db", str(db), "ls"]) == 2  # the group's --db, checked when opened
    assert "optlib init" in capsys.readouterr().err
    assert not db.exists()
    assert main(["init", "--db", str(db)]) == 0 and db.exists()
