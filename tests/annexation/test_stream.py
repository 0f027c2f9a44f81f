"""A two-task stream end to end with small budgets: retrieve, train, annex, next, report."""

from __future__ import annotations

import json

import pytest

from optlib.cli.main import main
from optlib.core.errors import InvalidInputError
from optlib.library.store import OptionLibrary
from optlib.streams import load_stream, run_stream, steps_to_stay, steps_to_success

STREAM = """
name = "tiny"
env = "craftworld"
remove = ["use_workshop0"]

[defaults]
steps = 1500
eval_episodes = 10
window = 500
log_every = 500
num_envs = 4

[[task]]
task = "plank"

[[task]]
task = "hammer"
"""


def test_two_task_stream(tmp_path):
    f = tmp_path / "tiny.toml"
    f.write_text(STREAM)
    out = tmp_path / "out"
    doc = run_stream(f, db=tmp_path / "lib.db", seeds=1, out=out)
    plank, hammer = doc["results"][0]["tasks"]
    assert plank["options"] == ["get_wood"]  # the recipe's options the library holds
    assert plank["retrieval"]["recipe"] == ["get_wood", "use_workshop0"]
    assert {"get_wood", "get_rock"} <= set(hammer["options"])
    # 1500 steps do not teach the base network plank's craft: the annex is refused, with the
    # reason (no consistent subtask, or one too unreliable from the agent's own handovers),
    # and nothing is offered to hammer (the annexed path: test_annex, test_held_object)
    assert plank["annex"]["status"] == "refused"
    reason = plank["annex"]["reason"]
    assert "no consistent subtask" in reason or "training starts (< 50%)" in reason, reason
    assert hammer["annexed_offered"] == []
    for row in (plank, hammer):
        assert row["steps"] >= 1500 and 0.0 <= row["eval_success"] <= 1.0
        assert row["library_size"] == 14  # the 15 built-ins less the removed use_workshop0
        assert row["retention"] is None or 0.0 <= row["retention"] <= 1.0
    with OptionLibrary.open(tmp_path / "lib.db") as lib:
        assert not lib.exists("use_workshop0")
        assert len(lib.runs(kind="train")) == 2
    for name in ("stream.json", "report.md", "transfer.png", "curves.png", "library.png"):
        assert (out / name).is_file()
    assert [r["task"] for r in doc["summary"]] == ["plank", "hammer"]


def test_stream_report_cli_and_bad_files(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('env = "craftworld"\n[[task]]\ntask = "plank"\nsteps = "many"\n')
    with pytest.raises(InvalidInputError, match="steps must be int"):
        load_stream(bad)
    bad.write_text('env = "craftworld"\nremove = ["use_nothing"]\n[[task]]\ntask = "plank"\n')
    assert main(["stream", str(bad)]) == 2
    assert "use_nothing" in capsys.readouterr().err
    assert main(["stream", "report", str(tmp_path / "nowhere")]) == 2
    assert "no stream results" in capsys.readouterr().err


def test_steps_to_success():
    curve = [{"step": 1000, "success_rate": 0.2}, {"step": 2000, "success_rate": 0.95}]
    assert steps_to_success(curve) == 2000
    assert steps_to_success(curve, 0.99) is None


def test_steps_to_stay():
    # all early windows succeed (failures are timeouts, logged later), then a dip
    curve = [(500, 1.0), (1000, 1.0), (1500, 0.8), (2000, 0.95), (2500, 0.97)]
    assert steps_to_success([{"step": s, "success_rate": v} for s, v in curve]) == 500
    assert steps_to_stay(curve, 0.9, 3000) == 2000
    assert steps_to_stay(curve, 0.5, 3000) == 500
    assert steps_to_stay(curve, 0.99, 3000) == 3000  # never held: the budget
    assert steps_to_stay([], 0.9, 3000) == 3000


def test_shipped_streams_parse():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "experiments"
    files = sorted(root.glob("*-stream.toml"))
    assert {p.name for p in files} >= {
        "craftworld-stream.toml",
        "kitchen-stream.toml",
        "demo-stream.toml",
    }
    for p in files:
        spec = load_stream(p)
        assert len(spec.tasks) >= 2, p
        json.dumps(spec.to_dict())


def test_stream_preset_applies_before_config(tmp_path):
    from optlib.adaptation.config import PRESETS
    from optlib.streams.spec import task_config

    f = tmp_path / "s.toml"
    f.write_text(
        'env = "craftworld"\n[defaults]\npreset = "tuned"\nconfig = {base_lr = 0.002}\n'
        '[[task]]\ntask = "plank"\n'
    )
    spec = load_stream(f).tasks[0]
    cfg = task_config("craftworld", spec, ["get_wood"], 0)
    assert cfg.base_lr == 0.002  # config wins over the preset
    assert cfg.mask_unavailable is PRESETS["tuned"]["mask_unavailable"] is True
    assert cfg.gae_lambda == PRESETS["tuned"]["gae_lambda"]
    f.write_text('env = "craftworld"\n[[task]]\ntask = "plank"\npreset = "fast"\n')
    with pytest.raises(InvalidInputError, match="preset must be one of default, tuned, thesis"):
        load_stream(f)


def test_seeds_in_worker_processes_give_the_same_results(tmp_path):
    one_task = STREAM.replace('[[task]]\ntask = "hammer"\n', "").replace("1500", "500")
    f = tmp_path / "one.toml"
    f.write_text(one_task)
    docs = [run_stream(f, seeds=2, out=tmp_path / f"w{w}", workers=w) for w in (1, 2)]

    def key(doc):
        return [
            (t["seed"], t["task"], t["eval_success"], t["final_success"])
            for res in doc["results"]
            for t in res["tasks"]
        ]

    assert key(docs[0]) == key(docs[1])
    assert [res["tasks"][0]["seed"] for res in docs[1]["results"]] == [0, 1]
    with pytest.raises(InvalidInputError, match="--workers must be at least 1"):
        run_stream(f, seeds=2, out=tmp_path / "bad", workers=0)
