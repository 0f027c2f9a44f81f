"""A run's folder is held by one process at a time: a second one is refused in one line, and
nothing is read or written in the folder meanwhile."""

from __future__ import annotations

import contextlib
import subprocess
import sys

import pytest

from optlib.adaptation.config import for_env
from optlib.adaptation.trainer import train
from optlib.core.errors import InvalidInputError
from optlib.core.locks import folder_lock

HOLD = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDONLY)
fcntl.flock(fd, fcntl.LOCK_EX)
print("held", flush=True)
sys.stdin.read()  # until the test closes our stdin
"""


@contextlib.contextmanager
def holding(folder):
    """``folder`` (created) locked by another process for the block."""
    folder.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(folder)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "held"
        yield folder
    finally:
        proc.stdin.close()
        proc.wait(timeout=30)


@pytest.fixture
def held(tmp_path):
    with holding(tmp_path / "run") as folder:
        yield folder


def tiny(**kw):
    return for_env("craftworld", options=["get_wood"], total_steps=100, eval_episodes=0, **kw)


def test_a_folder_another_process_holds_is_refused_and_left_alone(held):
    before = sorted(p.name for p in held.iterdir())
    with pytest.raises(InvalidInputError, match="in use by another run") as info:
        train(tiny(), held)
    assert "\n" not in str(info.value)
    assert sorted(p.name for p in held.iterdir()) == before  # nothing written there


def test_the_cli_refuses_it_in_one_line_with_exit_2(tmp_path, capsys):
    from optlib.cli.main import main

    args = ["train", "--env", "craftworld", "--task", "plank", "--options", "get_wood"]
    args += ["--steps", "100", "--out", str(tmp_path / "out"), "--no-store"]
    with holding(tmp_path / "out" / "seed0"):  # the CLI's folder for seed 0
        assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len([ln for ln in err if "in use by another run" in ln]) == 1
    assert main(args) == 0  # once it is free


def test_the_lock_is_released_after_the_run(tmp_path):
    train(tiny(), tmp_path / "run")
    with folder_lock(tmp_path / "run"):  # free again
        pass
    with folder_lock(tmp_path / "run"):
        with pytest.raises(InvalidInputError, match="in use"):  # one holder even in-process
            with folder_lock(tmp_path / "run"):
                pass


def test_a_failed_block_leaves_no_empty_folder_it_made(tmp_path):
    with pytest.raises(RuntimeError):
        with folder_lock(tmp_path / "new"):
            raise RuntimeError("failed before writing anything")
    assert not (tmp_path / "new").exists()
    (tmp_path / "old").mkdir()
    with pytest.raises(RuntimeError):
        with folder_lock(tmp_path / "old"):
            raise RuntimeError("a folder that was there stays")
    assert (tmp_path / "old").is_dir()


def test_a_file_system_without_locks_runs_unguarded(tmp_path, monkeypatch):
    """Where ``flock`` itself fails (ENOLCK on some network mounts), the run goes on unguarded
    rather than failing: the lock protects, it is not a requirement."""
    import errno
    import fcntl

    def no_locks(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    with folder_lock(tmp_path / "run"):
        (tmp_path / "run" / "written").write_text("ok")
    assert (tmp_path / "run" / "written").read_text() == "ok"
