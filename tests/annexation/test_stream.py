"""A two-task stream end to end with small budgets: retrieve, train, annex, next, report."""

from __future__ import annotations

import json

import numpy as np
import pytest

from optlib.cli.main import main
from optlib.core.errors import InvalidInputError
from optlib.library.store import OptionLibrary
from optlib.streams import load_stream, run_stream, steps_to_success
from optlib.streams.summary import first_stay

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

[index]
tasks = 120
epochs = 4
eval_tasks = 40

[[task]]
task = "plank"

[[task]]
task = "hammer"
"""


def test_two_task_stream(tmp_path):
    f = tmp_path / "tiny.toml"
    # plank retrieves through the index (the default); hammer names the planner: the oracle,
    # an ablation, which the table and the report say
    f.write_text(STREAM.replace('task = "hammer"', 'task = "hammer"\nretrieval = "planner"'))
    out = tmp_path / "out"
    doc = run_stream(f, db=tmp_path / "lib.db", seeds=1, out=out)
    plank, hammer = doc["results"][0]["tasks"]
    assert doc["stream"]["tasks"][0]["retrieval"] == "index"
    assert plank["retrieval"]["mode"] == "index" and plank["retrieval"]["oracle"] is False
    assert "get_wood" in plank["options"] and "use_workshop0" not in plank["options"]
    assert set(plank["options"]) <= set(plank["retrieval"]["probabilities"])
    assert hammer["retrieval"]["mode"] == "planner" and hammer["retrieval"]["oracle"] is True
    assert {"get_wood", "get_rock"} <= set(hammer["options"])  # the recipe's options held
    assert "use_workshop0" in hammer["retrieval"]["recipe"]
    assert [r["retrieval"] for r in doc["summary"]] == ["index", "planner (oracle)"]
    report = (out / "report.md").read_text()
    assert "planner (oracle)" in report and "seed 0 plank: index (top-p 0.9): " in report
    # 1500 steps do not teach the base network plank's craft: the annex is refused, with the
    # reason (no consistent subtask, or one too unreliable from the agent's own handovers),
    # and nothing is offered to hammer (the annexed path: test_annex, test_held_object)
    assert plank["annex"]["status"] == "refused"
    reason = plank["annex"]["reason"]
    assert "no consistent subtask" in reason or "training starts (< 50%)" in reason, reason
    assert hammer["annexed_offered"] == [] and "key_refits" not in hammer
    # the stream's index knows no removed option: their tasks are its gap
    index = doc["results"][0]["index"]
    assert index["excluded"] == ["use_workshop0"] and index["gap"]["train_share"] > 0
    for row in (plank, hammer):
        assert row["steps"] >= 1500 and 0.0 <= row["eval_success"] <= 1.0
        # the 15 built-ins less the removed use_workshop0, and what the row itself annexed (at
        # 1500 steps hammer's base network may already do one subtask reliably)
        grew = len(row["annex"].get("options", [])) if row is hammer else 0
        assert row["library_size"] == 14 + grew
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
    curve = [
        {"step": 1000, "success_rate": 0.2, "episodes": 40},
        {"step": 2000, "success_rate": 0.95, "episodes": 40},
    ]
    assert steps_to_success(curve) == 2000
    assert steps_to_success(curve, 0.99) is None
    # core.metrics' rule: a window of fewer than 30 episodes does not count
    few = [{"step": 500, "success_rate": 1.0, "episodes": 4}, *curve]
    assert steps_to_success(few) == 2000


def _doc(grown, base, budget=1000):
    """A stream.json of one two-task stream over len(grown) seeds: steps to 0.9 per seed of the
    second task with and without the annexed option (None: never)."""

    def curve(at):
        return [
            [s, 1.0 if at is not None and s >= at else 0.5, 40] for s in range(100, budget + 1, 100)
        ]

    def task(k, seed, at, b):
        row = {"seed": seed, "index": k, "task": ["plank", "hammer"][k], "learner": "rl",
               "steps_to_0.9": at, "curve": curve(at), "eval_success": 0.9, "retention": 1.0,
               "library_size": 15, "options_used": ["make_plank"] if k else [],
               "annexed_offered": ["make_plank"] if k else [],
               "choice_counts": {"make_plank": 30} if k else {},
               "annex": {"status": "annexed", "options": [{"ref": "make_plank@1", "name": "make_plank",
                         "effect": "e", "success_training_starts": 0.8, "success_random_starts": 0.7}]}
               if k == 0 else {"status": "skipped", "reason": "-"}}  # fmt: skip
        if k:
            row["baseline"] = {"steps_to_0.9": b, "curve": curve(b), "eval_success": 0.2}
        return row

    return {
        "stream": {
            "name": "t",
            "path": "t.toml",
            "tasks": [{"task": "plank", "steps": budget}, {"task": "hammer", "steps": budget}],
        },  # fmt: skip
        "seeds": len(grown),
        "results": [
            {"tasks": [task(0, s, 500, None), task(1, s, g, b)]}
            for s, (g, b) in enumerate(zip(grown, base, strict=True))
        ],
    }


def test_censored_steps_are_never_the_budget(tmp_path):
    from optlib.streams.report import write_report
    from optlib.streams.summary import table_rows, transfer

    doc = _doc([200, 300, 400], [None, None, 900])
    (tmp_path / "stream.json").write_text(json.dumps(doc))
    rep = write_report(tmp_path)
    hammer = rep["table"][1]
    assert hammer["steps_to_0.9"] == "300"
    assert hammer["baseline_steps_to_0.9"] == "900 in 1/3, never (>1000) in 2"
    # the ratio is a bound (two baselines censored at the budget), with its bootstrap interval
    t = rep["summary"][1]["transfer"]
    assert t["bound"] == "<=" and t["ratio"] == pytest.approx(300 / ((1000 + 1000 + 900) / 3))
    assert t["ci"][0] <= t["ratio"] <= t["ci"][1]
    assert hammer["transfer_ratio"].startswith("<=0.310 [")
    assert rep["summary"][1]["baseline_steps_to_0.9"]["mean"] == 900  # never averaged in
    text = (tmp_path / "report.md").read_text()
    assert "never (>1000)" in text and "make_plank: 0, 30" in text
    for png in ("transfer.png", "curves.png", "library.png"):
        assert (tmp_path / png).stat().st_size > 1000
    none = table_rows(write_report(tmp_path)["summary"])
    assert none[1]["baseline_stays_0.9"].startswith("900 in 1/3")
    assert transfer([None], [None], 1000) is None  # nothing measured
    assert transfer([None, 100], [200, None], 1000)["bound"] == "~"  # no bound either way
    assert transfer([100], [None], 1000)["bound"] == "<="


def test_steps_to_stay():
    # all early windows succeed (failures are timeouts, logged later), then a dip
    curve = [(500, 1.0), (1000, 1.0), (1500, 0.8), (2000, 0.95), (2500, 0.97)]
    rows = [{"step": s, "success_rate": v, "episodes": 30} for s, v in curve]
    assert steps_to_success(rows) == 500
    stored = [[s, v, 30] for s, v in curve]
    assert first_stay(stored, 0.9) == 2000
    assert first_stay(stored, 0.5) == 500
    assert first_stay(stored, 0.99) is None  # never held: censored, never the budget
    assert first_stay([], 0.9) is None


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
    assert cfg.masks.unavailable is PRESETS["tuned"]["mask_unavailable"] is True
    assert cfg.gae_lambda == PRESETS["tuned"]["gae_lambda"]
    f.write_text('env = "craftworld"\n[[task]]\ntask = "plank"\npreset = "fast"\n')
    with pytest.raises(InvalidInputError, match="preset must be one of default, tuned, thesis"):
        load_stream(f)
    f.write_text('env = "craftworld"\n[[task]]\ntask = "plank"\nrefit_keys = false\n')
    assert load_stream(f).tasks[0].refit_keys is False
    f.write_text('env = "craftworld"\n[[task]]\ntask = "plank"\nrefit_keys = "no"\n')
    with pytest.raises(InvalidInputError, match="refit_keys must be bool"):
        load_stream(f)
    f.write_text('env = "craftworld"\n[[task]]\ntask = "plank"\nduplicates = "keep"\n')
    with pytest.raises(InvalidInputError, match="duplicates must be refuse or skip"):
        load_stream(f)


def test_seeds_in_worker_processes_give_the_same_results(tmp_path):
    one_task = STREAM.replace('[[task]]\ntask = "hammer"\n', "").replace("1500", "500")
    assert "hammer" not in one_task
    f = tmp_path / "one.toml"
    f.write_text(one_task)
    docs = [run_stream(f, seeds=2, out=tmp_path / f"w{w}", workers=w) for w in (1, 2)]

    def key(doc):  # each seed fits its own index: the same retrieval in either case
        return [
            (t["seed"], t["task"], t["eval_success"], t["final_success"], t["retrieval"])
            for res in doc["results"]
            for t in res["tasks"]
        ]

    assert key(docs[0]) == key(docs[1])
    assert [res["tasks"][0]["seed"] for res in docs[1]["results"]] == [0, 1]
    with pytest.raises(InvalidInputError, match="--workers must be at least 1"):
        run_stream(f, seeds=2, out=tmp_path / "bad", workers=0)


def test_the_long_stream_annexes_three_skills_each_reused_later():
    """craftworld-long-stream: >= 6 tasks; each removed skill is needed by the task that learns
    it and by a later one (checked here with the planner: the test's oracle, not the stream's)."""
    from optlib.envs.catalog import family

    spec = load_stream("craftworld-long-stream")
    assert len(spec.tasks) >= 6 and len(spec.remove) >= 3
    assert all(t.retrieval == "index" and t.learner == "rl" for t in spec.tasks)
    api = family("craftworld")
    needs = []
    for t in spec.tasks:
        env = api.make_env(t.task)
        env.reset(seed=0)
        needs.append(set(api.plan(t.task, env.unwrapped.state)[0]) & set(spec.remove))
    for removed in spec.remove:
        users = [k for k, n in enumerate(needs) if removed in n]
        assert len(users) >= 2, (removed, needs)


def test_a_library_index_is_kept_and_described(tmp_path):
    """A library with its own index (here one over every option) keeps it; the stream says it
    indexes the removed option and has no gap key. Without one the stream fits it without the
    removed options."""
    from optlib.retrieval.index import fit_index
    from optlib.streams import prepare_library
    from optlib.streams.retrieve import ensure_index

    with OptionLibrary.open(tmp_path / "own.db") as lib:
        prepare_library(lib, "craftworld", [])
        fit_index(lib, "craftworld", tasks=30, epochs=1, eval_tasks=5)
        info = ensure_index(lib, "craftworld", {}, 0, ["use_workshop0"])
        assert info == {
            "fitted": False,
            "reason": "exists",
            "indexes_removed": ["use_workshop0"],
            "gap_key": False,
        }
    with OptionLibrary.open(tmp_path / "fresh.db") as lib:
        prepare_library(lib, "craftworld", ["use_workshop0"])
        settings = {"tasks": 30, "epochs": 1, "eval_tasks": 5}
        info = ensure_index(lib, "craftworld", settings, 0, ["use_workshop0"])
        assert info["fitted"] and info["excluded"] == ["use_workshop0"]
        assert ensure_index(lib, "craftworld", settings, 0, ["use_workshop0"])["gap_key"]


def test_annexed_names_are_offered_once():
    """A name lands once in the stream's list even if an annex reports it twice (annex numbers
    colliding effect names, ``landing_names``; a task given a name twice is refused as a
    duplicate option)."""
    from optlib.streams.run import grown

    assert grown(["make_plank"], ["make_bridge", "make_bridge"]) == ["make_plank", "make_bridge"]
    assert grown(["make_plank"], ["make_plank"]) == ["make_plank"]
    assert grown([], []) == []


def test_stream_curves_count_the_windows_that_steps_to_x_counts():
    """The curves PNG draws the windows of fewer than MIN_EPISODES episodes apart (thin, faint),
    as Table 2's and the Kitchen's curves do; a curve stored without episodes counts them all."""
    from optlib.core.metrics import MIN_EPISODES
    from optlib.streams.report import success_band

    a = [[100, 1.0, 3], [200, 0.5, MIN_EPISODES], [300, 0.9, 40], [400, 1.0, 50]]
    b = [[100, 0.0, 2], [200, 0.7, 10], [300, 1.0, 30]]
    steps, counted, every = success_band([a, b])
    assert steps.tolist() == [100, 200, 300]  # the steps both seeds logged
    assert every.tolist() == [[1.0, 0.5, 0.9], [0.0, 0.7, 1.0]]
    assert np.isnan(counted[0, 0]) and counted[0, 1:].tolist() == [0.5, 0.9]
    assert np.isnan(counted[1, :2]).all() and counted[1, 2] == 1.0
    _, old, _ = success_band([[[100, 0.2], [200, 0.4]]])
    assert old.tolist() == [[0.2, 0.4]]


ONE_TASK = """
name = "one"
env = "craftworld"
remove = ["use_workshop0"]

[defaults]
steps = 400
eval_episodes = 4
window = 200
log_every = 200
num_envs = 2
retrieval = "planner"
annex = false

[[task]]
task = "plank"
"""


def test_resume_keeps_nothing_from_another_stream_or_an_unfinished_seed(tmp_path, capsys):
    """``--resume`` keeps only a finished seed of the same stream (a failing seed, for real:
    tests/streams/test_failing_seed.py)."""
    f = tmp_path / "one.toml"
    f.write_text(ONE_TASK)
    out = tmp_path / "out"
    args = ["stream", str(f), "--seeds", "2", "--out", str(out), "--json"]
    assert main(args) == 0
    assert main([*args, "--resume"]) == 0  # both finished: both kept
    capsys.readouterr()
    assert json.loads((out / "stream.json").read_text())["resumed_seeds"] == [0, 1]
    # another stream file (or budget) in the same OUT: nothing is kept from the first
    f.write_text(ONE_TASK.replace("steps = 400", "steps = 600"))
    assert main([*args, "--resume"]) == 0
    assert json.loads(capsys.readouterr().out)  # printed the table as JSON
    assert json.loads((out / "stream.json").read_text())["resumed_seeds"] == []
    # the first seed on the user's library: an unfinished one cannot be resumed on it
    lib = tmp_path / "lib.db"
    assert main(["init", "--db", str(lib), "--json"]) == 0
    capsys.readouterr()
    other = ["stream", str(f), "--db", str(lib), "--out", str(tmp_path / "o2"), "--resume"]
    before = lib.read_bytes()
    assert main(other) == 2
    assert "may hold what its run had grown" in capsys.readouterr().err
    assert lib.read_bytes() == before
