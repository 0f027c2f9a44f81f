"""Several processes on one file: concurrent writers queue, a killed writer leaves no trace."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np

from optlib.library import OptionLibrary

ADDER = textwrap.dedent(
    """
    import os, sys, time
    from optlib.library import OptionLibrary
    path, go, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    while not os.path.exists(go):  # start both writers at the same moment
        time.sleep(0.005)
    with OptionLibrary.open(path) as lib:  # the file may not exist yet: both race to create it
        versions = [lib.add("shared", env="e", kind="neural", metadata={"pid": os.getpid()}).version
                    for _ in range(n)]
    print(",".join(map(str, versions)))
    """
)


def test_two_processes_add_versions_of_one_name(db_file, tmp_path):
    go = tmp_path / "go"
    n = 25
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", ADDER, str(db_file), str(go), str(n)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    time.sleep(0.5)  # let both import and wait at the barrier
    go.touch()
    results = []
    for p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
        results.append([int(v) for v in out.strip().split(",")])
    a, b = results
    assert len(set(a)) == n and len(set(b)) == n and not set(a) & set(b)
    with OptionLibrary.open(db_file) as lib:
        versions = [r.version for r in lib.versions("shared")]
        assert versions == list(range(1, 2 * n + 1))
        assert lib.get("shared").version == 2 * n
        assert len({r.metadata["pid"] for r in lib.versions("shared")}) == 2
        assert len(lib.applied_migrations()) == len(
            set(m["name"] for m in lib.applied_migrations())
        )
        assert lib.integrity_check() == "ok"


KILLED_BATCH = textwrap.dedent(
    """
    import sys
    import numpy as np
    from optlib.library import OptionLibrary
    lib = OptionLibrary.open(sys.argv[1])
    w = {"w": np.ones((64, 64), dtype=np.float32)}
    with lib.transaction():  # one large add of many options
        for i in range(1_000_000):
            lib.add(f"batch_{i}", env="e", kind="neural", weights=w, lineage={"seed": i})
            if i == 200:
                print("ready", flush=True)
    """
)

KILLED_SINGLE = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from optlib.library import OptionLibrary
    lib = OptionLibrary.open(sys.argv[1])
    w = {"big": np.random.default_rng(0).standard_normal(8_000_000).astype(np.float32)}  # 32 MB
    print("ready", flush=True)
    lib.add("big", env="e", kind="neural", weights=w)
    time.sleep(60)  # wait for the kill, which may come after the add (then it is whole)
    """
)


def _run_and_kill(code: str, db_file, delay: float) -> None:
    p = subprocess.Popen(
        [sys.executable, "-c", code, str(db_file)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert p.stdout.readline().strip() == "ready"
        time.sleep(delay)
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.wait(timeout=60)
    assert p.returncode == -signal.SIGKILL


def _assert_whole(db_file) -> None:
    with OptionLibrary.open(db_file) as lib:
        assert lib.integrity_check() == "ok"
        c = lib.table_counts()
        # every option has its lineage row and its latest alias; no orphan weights
        assert c["lineage"] == c["options"]
        assert (
            lib.conn.execute(
                "SELECT COUNT(*) FROM weights WHERE option_id NOT IN (SELECT id FROM options)"
            ).fetchone()[0]
            == 0
        )
        assert lib.conn.execute("PRAGMA foreign_key_check").fetchall() == []
        for rec in lib.find():
            if lib.has_weights(rec.ref):
                lib.weights(rec.ref)  # verifies checksum and shapes


def test_sigkill_during_a_large_transaction_leaves_nothing(db_file):
    with OptionLibrary.open(db_file) as lib:
        lib.add("before", env="e", kind="scripted")
    _run_and_kill(KILLED_BATCH, db_file, 0.05)
    _assert_whole(db_file)
    with OptionLibrary.open(db_file) as lib:
        assert [r.ref for r in lib.find()] == ["before@1"]


def test_sigkill_during_a_large_single_add(db_file):
    with OptionLibrary.open(db_file) as lib:
        lib.add("before", env="e", kind="scripted")
    # The add takes ~0.3 s here (encode, sha256, write); kill it at several points.
    for delay in (0.05, 0.15, 0.25):
        _run_and_kill(KILLED_SINGLE, db_file, delay)
        _assert_whole(db_file)
    with OptionLibrary.open(db_file) as lib:
        names = {r.name for r in lib.find()}
        assert "before" in names and names <= {"before", "big"}
        if "big" in names:  # the add won the race: it is whole
            assert lib.weights("big")["big"].shape == (8_000_000,)
        # and the file still takes writes
        lib.add("after", env="e", kind="scripted", weights={"w": np.zeros(2)})
