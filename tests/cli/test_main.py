"""The ``optlib`` entry point as a shell runs it: a closed pipe is the reader's choice."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest


@pytest.mark.parametrize(
    "argv",
    [
        ["envs", "options", "--env", "craftworld"],  # a table
        ["envs", "plan", "--env", "craftworld", "--task", "bridge", "--json"],
        ["--help"],  # click's own output
    ],
)
def test_a_reader_that_closed_the_pipe_ends_the_command_with_status_0(argv):
    # `optlib ... | head -1` once head has gone: every write meets a closed pipe
    read, write = os.pipe()
    os.close(read)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "optlib.cli.main", *argv],
            stdout=write,
            stderr=subprocess.PIPE,
            timeout=120,
        )
    finally:
        os.close(write)
    assert proc.returncode == 0, proc.stderr.decode()
    assert proc.stderr == b""  # no traceback, no "Exception ignored" at the last flush


def test_ctrl_c_ends_a_command_with_status_130(tmp_path):
    # 128 + SIGINT, as a shell reports an interrupted command (before: 1, an ordinary failure)
    import signal
    import time

    argv = ["train", "--env", "craftworld", "--task", "plank", "--steps", "400000", "--no-store"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "optlib.cli.main", *argv, "--out", str(tmp_path / "run")],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        # as a terminal starts it: a shell's background job (`make test &`) passes SIGINT
        # ignored, and a program rightly keeps ignoring it then
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    progress = tmp_path / "run" / "seed0" / "progress.csv"
    deadline = time.monotonic() + 120
    while not progress.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)  # until the training loop has begun (a slow machine's imports past)
    assert progress.exists(), "training never started"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err.decode()
    assert err.decode().strip().splitlines()[-1] == "optlib: aborted"


@pytest.mark.parametrize(
    "argv",
    [["ls", "--tag", "\udcff"], ["query", "SELECT '\udcff'"], ["query", "SELECT 1", "--json"]],
)
def test_an_argument_that_is_not_utf8_is_one_line_and_exit_2(tmp_path, capsys, argv):
    # bytes no encoding reads arrive as lone surrogates (before: UnicodeEncodeError, exit 1)
    from optlib.cli.main import main

    db = tmp_path / "lib.db"
    assert main(["init", "--db", str(db)]) == 0
    capsys.readouterr()
    code = main([*argv, "--db", str(db)])
    err = capsys.readouterr().err
    if any("\udcff" in a for a in argv):
        assert code == 2 and err.count("\n") == 1 and "is not UTF-8 text" in err, err
    else:
        assert code == 0, err


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--env", "craftworld", "--task", "x" * 5000, "--no-store"],
        ["envs", "tasks", "--env", "y" * 5000],
        ["envs", "plan", "--env", "kitchen", "--task", "put_" + "z" * 5000],
    ],
)
def test_a_bad_value_given_at_length_is_shown_by_its_ends(capsys, argv):
    # before: the whole 5,000 characters came back in the error line
    from optlib.cli.main import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and len(err) < 700, err
    assert "more characters)..." in err and err.startswith("optlib: error: ")
