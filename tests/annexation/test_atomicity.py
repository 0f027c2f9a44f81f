"""A process killed in the middle of ``annex`` leaves the library exactly as it was."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

from optlib.library.store import OptionLibrary

CHILD = textwrap.dedent(
    """
    import sys, time
    from optlib.annexation.annex import annex
    from optlib.library.store import OptionLibrary

    def stage(name):
        if name == "added":  # inside the transaction, the option rows already written
            print("ADDED", flush=True)
            time.sleep(60)

    lib = OptionLibrary.open(sys.argv[1])
    annex(lib, int(sys.argv[2]), on_stage=stage)
    print("COMMITTED", flush=True)
    """
)


def test_sigkill_mid_annex_leaves_nothing(plank_lib):
    lib, run = plank_lib
    counts = lib.table_counts()
    path = str(lib.path)
    lib.close()
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, path, str(run)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "OPTLIB_QUIET": "1"},
    )
    try:
        line = proc.stdout.readline()
        assert line.strip() == "ADDED", proc.stderr.read()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    with OptionLibrary.open(path) as again:
        assert again.integrity_check() == "ok"
        assert again.table_counts() == counts
        assert not again.find(tag="annexed")
        assert not again.runs(kind="annex")
