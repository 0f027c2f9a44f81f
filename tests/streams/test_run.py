"""``--resume`` over a kept seed file that is JSON but not a seed's result (streams/run.py)."""

from __future__ import annotations

import json

import pytest

from optlib.cli.main import main

STREAM = (
    'name = "res"\nenv = "craftworld"\n[[task]]\ntask = "plank"\noptions = ["get_wood"]\n'
    "steps = 200\nnum_envs = 2\neval_episodes = 2\nwindow = 100\nlog_every = 100\n"
    "baseline = false\nannex = false\n"
)


@pytest.mark.parametrize("kept", ["[]", '{"stream": 1}', '{"result": []}', "\xff"])
def test_stream_resume_runs_again_a_seed_whose_kept_file_is_no_result(tmp_path, capsys, kept):
    (tmp_path / "s.toml").write_text(STREAM)
    argv = ["stream", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out")]
    assert main(argv) == 0
    seed_file = tmp_path / "out" / "seed-0.json"
    seed_file.write_bytes(kept.encode("latin-1"))  # "\xff": not UTF-8
    capsys.readouterr()
    # before: an AttributeError traceback (exit 1) for a list, a KeyError for no "result"
    code = main([*argv, "--resume"])
    assert code == 0, capsys.readouterr().err
    assert json.loads(seed_file.read_text())["result"]["seed"] == 0  # run again, kept anew
    assert json.loads((tmp_path / "out" / "stream.json").read_text())["resumed_seeds"] == []


def test_a_failed_seed_still_prints_what_json_promises(tmp_path, capsys):
    # plank's 200 steps teach nothing, so `x` is never annexed and hammer, which names it,
    # fails inside the seed (before: exit 1 and nothing on stdout for --json)
    task = (
        "steps = 200\nnum_envs = 2\neval_episodes = 2\nwindow = 100\nlog_every = 100\n"
        "baseline = false\n"
    )
    (tmp_path / "s.toml").write_text(
        'name = "fails"\nenv = "craftworld"\nremove = ["use_workshop0"]\n'
        f'[[task]]\ntask = "plank"\noptions = ["get_wood"]\nname = "x"\n{task}'
        f'[[task]]\ntask = "hammer"\noptions = ["get_wood", "get_rock", "x"]\n{task}'
        "annex = false\n"
    )
    argv = ["stream", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out"), "--json"]
    assert main(argv) == 1
    out, err = capsys.readouterr()
    doc = json.loads(out)
    assert doc["results"] == [] and doc["summary"] is None
    assert [f["seed"] for f in doc["failed"]] == [0] and "'x'" in doc["failed"][0]["failed"]
    assert "1 seed(s) failed" in err
    # the seed's stream row says how it ended (before: "running" for good)
    from optlib.library.store import OptionLibrary

    with OptionLibrary.open(tmp_path / "out" / "seed-0.db", readonly=True) as lib:
        assert [r.status for r in lib.runs(kind="stream")] == ["failed"]
