"""The runner's worker pool: workers do not outlive a killed or interrupted parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SLEEPER = """
import os, pathlib, time

def note_and_sleep(folder):
    pathlib.Path(folder, f"{os.getpid()}.pid").write_text("")
    time.sleep(120)
"""

PARENT = """
import sys
import sleeper
from optlib.adaptation.runner import map_in_processes

map_in_processes(sleeper.note_and_sleep, [(sys.argv[1],), (sys.argv[1],)], workers=2)
"""


def _alive(pid: int) -> bool:
    try:  # a zombie (no init to reap it in some containers) has exited too
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def _wait(cond, seconds: float) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.2)
    return cond()


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process states in /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_workers_exit_when_the_parent_is_killed(tmp_path, sig):
    (tmp_path / "sleeper.py").write_text(SLEEPER)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    env["OPTLIB_QUIET"] = "1"
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, str(tmp_path)],
        env=env,
        # as a terminal starts it: a shell's background job (`make test &`) passes SIGINT
        # ignored, and a program rightly keeps ignoring it then
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        assert _wait(lambda: len(list(tmp_path.glob("*.pid"))) == 2, 120), "workers never began"
        workers = [int(p.stem) for p in tmp_path.glob("*.pid")]
        assert all(_alive(w) for w in workers)
        # the parent alone, as `kill PID` or `kill -INT PID` does (a terminal's Ctrl-C reaches
        # the whole group); before, SIGINT left the parent waiting for its workers' 120 s
        parent.send_signal(sig)
        parent.wait(timeout=30)
        assert _wait(lambda: not any(_alive(w) for w in workers), 20), "workers outlived it"
    finally:
        parent.kill()
        for p in tmp_path.glob("*.pid"):
            if _alive(int(p.stem)):
                os.kill(int(p.stem), signal.SIGKILL)


def test_post_processing_in_the_workers_needs_processes():
    from optlib.adaptation.config import for_env
    from optlib.adaptation.paired_shortest import search_window
    from optlib.adaptation.runner import run_jobs
    from optlib.core.errors import InvalidInputError

    jobs = [(for_env("craftworld", total_steps=10), None)]
    with pytest.raises(InvalidInputError, match="needs processes"):
        run_jobs(jobs, executor="ray", then=search_window)
