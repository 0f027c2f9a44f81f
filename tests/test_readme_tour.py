"""The README's tour runs as written, in order, from an empty folder (small budgets).

Each command of the tour's ``sh`` block is run through the real ``optlib`` executable in a fresh
folder (so ``./optlib.db`` is the tour's own library, and ``experiments/...`` is found as the
installed package's stream). Only budgets change: :data:`QUICK` appends or replaces flags that
make each command small (``--seeds``, the index's task count, the stream's ``--max-steps``;
``train`` keeps its 100k steps, so that its ``annex`` and ``lineage`` run as a user's do), and
``RUN_ID`` is the id that the tour's ``train`` printed.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# the optlib of this interpreter, not whichever one PATH finds first
OPTLIB = str(Path(sys.executable).with_name("optlib"))

#: Per command (its first two words), flags replaced (``{"--steps": "3000"}``) or appended.
QUICK: dict[str, dict[str, str | None]] = {
    "index fit": {"--tasks": "60", "--epochs": "2", "--eval-tasks": "5"},
    "train": {"--seeds": "1", "--json": None},  # its own 100k steps: what annex then lands
    "stream": {"--max-steps": "1500"},
    "experiment table2": {
        "--seeds": "1",
        "--steps": "1500",
        "--workers": "1",
        "--oracle-worlds": "3",
    },
    "bench library": {"--options": "2000"},
    "bench env": {"--steps": "2000", "--sizes": "16"},
    "bench retrieval": {"--options": "20000", "--repeats": "3"},
    "bench train": {"--steps": "600", "--repeats": "1", "--no-sb3": None},
}


def tour_commands() -> list[list[str]]:
    """The tour's commands, comments stripped, ``a|b|c`` alternatives expanded in order."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## A tour\s+```sh\n(.*?)```", text, re.S)
    assert block, "README.md has no tour"
    out = []
    for line in block.group(1).splitlines():
        argv = shlex.split(line, comments=True)
        if not argv:
            continue
        assert argv[0] == "optlib", line
        alt = next((i for i, a in enumerate(argv) if "|" in a), None)
        if alt is None:
            out.append(argv[1:])
        else:
            for choice in argv[alt].split("|"):
                out.append([*argv[1:alt], choice, *argv[alt + 1 :]])
    return out


def quick(argv: list[str]) -> list[str]:
    key = " ".join(argv[:2]) if " ".join(argv[:2]) in QUICK else argv[0]
    argv = list(argv)
    for flag, value in QUICK.get(key, {}).items():
        if flag in argv:
            i = argv.index(flag)
            if value is not None:
                argv[i + 1] = value
        else:
            argv += [flag] if value is None else [flag, value]
    return argv


def test_the_tour_is_what_this_test_runs():
    cmds = [c[:2] for c in tour_commands()]
    assert cmds[0] == ["init"] and ["annex", "RUN_ID"] in cmds and ["lineage", "make_plank"] in cmds
    assert [c for c in cmds if c[0] == "bench"] == [
        ["bench", x] for x in ("library", "env", "retrieval", "train")
    ]


@pytest.mark.slow(seconds=122)
def test_the_tour_runs_in_order(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "OPTLIB_DB"}
    env["OPTLIB_QUIET"] = "1"
    run_id = None
    for argv in tour_commands():
        argv = quick(argv)
        if argv[0] == "annex":
            assert run_id is not None, "the tour annexes before it trains"
            argv = [str(run_id) if a == "RUN_ID" else a for a in argv]
        proc = subprocess.run(
            [OPTLIB, *argv], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
        )
        where = f"optlib {shlex.join(argv)}: rc {proc.returncode}\n{proc.stderr[-1500:]}"
        assert "Traceback" not in proc.stderr, where
        assert proc.returncode == 0, where
        if argv[0] == "annex":  # the default agent's 100k steps learnt plank's craft: one option
            assert "make_plank@1" in proc.stdout and "use_workshop0@1" in proc.stdout, where
        if argv[:2] == ["lineage", "make_plank"]:
            assert "learnt by rl (train run, 100000 steps)" in proc.stdout, where
        if argv[0] == "train":
            run_id = json.loads(proc.stdout)["seeds"][0]["run_id"]
    assert (tmp_path / "optlib.db").is_file() and run_id is not None
