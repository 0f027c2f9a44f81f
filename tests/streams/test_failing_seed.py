"""A stream whose second seed fails partway, for real: a plugin env family whose reset raises on
that seed's first world (the corridor example, installed into a temporary folder). The first
seed's results are kept and written, the failure is named in one line (exit 1), and
``--resume``, once the env is mended, runs only the failed seed."""

from __future__ import annotations

import json

import pytest

from tests.envs.test_guard import _broken
from tests.envs.test_plugins import _fake_install, _optlib

STREAM = """
name = "bent-one"
env = "bent"

[defaults]
steps = 400
eval_episodes = 4
window = 200
log_every = 200
num_envs = 2
annex = false
baseline = false

[[task]]
task = "open_door"
options = ["get_key"]
"""

RESET = "        super().reset(seed=seed)\n"
FAULT = (
    RESET
    + "        if seed == 1000:  # seed 1's first training world\n"
    + ("            raise RuntimeError('disk on fire')\n")
)


@pytest.mark.slow(seconds=31)
def test_a_failing_seed_keeps_the_others_and_resume_runs_only_it(tmp_path):
    site = tmp_path / "site"
    _fake_install(site, "bent_env", _broken(RESET, FAULT), "bent")
    (tmp_path / "s.toml").write_text(STREAM)
    for db in ("lib.db", "fresh.db"):  # the first seed's library (OPTLIB_DB), and a control's
        assert _optlib(site, tmp_path, "init", "--db", db).returncode == 0
    args = ["stream", "s.toml", "--seeds", "2", "--out", "out", "--json"]
    p = _optlib(site, tmp_path, *args)
    assert p.returncode == 1, p.stderr
    (line,) = p.stderr.strip().splitlines()
    assert "seed 1:" in line and "disk on fire" in line and "--resume" in line, line
    out = tmp_path / "out"
    doc = json.loads((out / "stream.json").read_text())
    assert [r["seed"] for r in doc["results"]] == [0] and doc["failed"][0]["seed"] == 1
    assert "Seed 1 failed" in (out / "report.md").read_text()
    kept = (out / "seed-0.json").read_bytes()
    assert not (out / "seed-1.json").exists()

    # the failing seed first, on the user's library (OPTLIB_DB): --resume would refuse it, so
    # the line says to run again without it (before: it offered --resume all the same)
    one = ["stream", "s.toml", "--seed-start", "1", "--out", "out-one"]
    p = _optlib(site, tmp_path, *one)
    assert p.returncode == 1 and "disk on fire" in p.stderr, p.stderr
    assert "run it again without --resume (lib.db keeps what" in p.stderr, p.stderr
    p = _optlib(site, tmp_path, *one, "--resume")
    assert p.returncode == 2 and "rerun without --resume" in p.stderr, p.stderr

    (site / "bent_env.py").write_text(_broken(RESET, RESET))  # the env mended
    p = _optlib(site, tmp_path, *args, "--resume")
    assert p.returncode == 0, p.stderr
    doc = json.loads((out / "stream.json").read_text())
    assert doc["resumed_seeds"] == [0] and "failed" not in doc
    assert [r["seed"] for r in doc["results"]] == [0, 1]
    assert (out / "seed-0.json").read_bytes() == kept  # seed 0 was not run again
    # seed 1 resumed gives what a run of seed 1 alone gives
    p = _optlib(
        site, tmp_path, "stream", "s.toml", "--seed-start", "1", "--db", "fresh.db", "--out",
        "fresh", "--json",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    fresh = json.loads((tmp_path / "fresh" / "stream.json").read_text())["results"][0]

    def figures(r):
        return [{k: t[k] for k in ("options", "eval_success", "curve")} for t in r["tasks"]]

    assert figures(doc["results"][1]) == figures(fresh)
