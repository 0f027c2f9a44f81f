"""TensorBoard event files beside progress.csv hold its scalars, also across a resume."""

from __future__ import annotations

import csv
import math
import shutil
import struct
from pathlib import Path

import numpy as np
from tensorboardX.proto.event_pb2 import Event, SessionLog

from optlib.adaptation.config import for_env
from optlib.adaptation.trainer import CHECKPOINT, LOG_CSV, Trainer


def cfg(**kw):
    base = dict(
        task="plank",
        options=["get_wood"],
        base=True,
        total_steps=1000,
        log_every=250,
        checkpoint_every=500,
        eval_episodes=0,
        seed=3,
    )
    base.update(kw)
    return for_env("craftworld", **base)


def events(path: Path) -> list[Event]:
    """The events of one file (TFRecord frames: length, its crc, the bytes, their crc)."""
    data, out, at = path.read_bytes(), [], 0
    while at < len(data):
        (n,) = struct.unpack("<Q", data[at : at + 8])
        out.append(Event.FromString(data[at + 12 : at + 12 + n]))
        at += 12 + n + 4
    return out


def scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    """What TensorBoard shows of ``folder``: its files in name order, each START session log
    dropping the points logged before at its step or later (a point logged twice shows twice)."""
    out: dict[str, list[tuple[int, float]]] = {}
    files = sorted(folder.glob("events.out.tfevents.*"))
    assert files, "no event files"
    for f in files:
        for ev in events(f):
            if ev.HasField("session_log") and ev.session_log.status == SessionLog.START:
                out = {tag: [p for p in points if p[0] < ev.step] for tag, points in out.items()}
            for v in ev.summary.value:
                out.setdefault(v.tag, []).append((ev.step, v.simple_value))
    return out


def assert_same_as_csv(folder: Path) -> None:
    with open(folder / LOG_CSV, newline="") as f:
        rows = list(csv.DictReader(f))
    tb = scalars(folder)
    assert set(tb) <= set(rows[0]) - {"step"}
    for tag in set(rows[0]) - {"step"}:
        points = tb.get(tag, [])  # a column that is NaN throughout has no points
        want = [
            (int(float(r["step"])), float(np.float32(float(r[tag]))))
            for r in rows
            if r.get(tag) not in (None, "") and math.isfinite(float(r[tag]))
        ]
        assert points == want, tag


def test_event_files_hold_what_progress_csv_logs(tmp_path):
    Trainer(cfg(total_steps=500), tmp_path).run()
    assert_same_as_csv(tmp_path)
    assert [s for s, _ in scalars(tmp_path)["episodes"]] == [250, 500]
    # a run started afresh in the same folder replaces what the first one logged
    Trainer(cfg(total_steps=500, seed=4), tmp_path).run()
    assert_same_as_csv(tmp_path)


def test_a_resumed_run_logs_what_an_unbroken_run_logs(tmp_path):
    Trainer(cfg(), tmp_path / "a").run()

    killed = Trainer(cfg(), tmp_path / "b")
    killed.run(until=700)
    shutil.copy(tmp_path / "b" / CHECKPOINT, tmp_path / "saved")
    killed.run(until=900)  # logged on after the checkpoint (at 750), then "killed"
    del killed
    shutil.copy(tmp_path / "saved", tmp_path / "b" / CHECKPOINT)
    Trainer.resume(tmp_path / "b" / CHECKPOINT).run()

    assert (tmp_path / "b" / LOG_CSV).read_text() == (tmp_path / "a" / LOG_CSV).read_text()
    assert_same_as_csv(tmp_path / "b")
    assert scalars(tmp_path / "b") == scalars(tmp_path / "a")
