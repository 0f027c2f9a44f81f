"""``optlib stream report DIR`` over a stream.json that is JSON but not a stream's result: one
error line, exit 2, nothing written into DIR (streams/report.py's check_result)."""

from __future__ import annotations

import json

import pytest

from optlib.cli.main import main
from optlib.streams import run_stream

STREAM = (
    'name = "rep"\nenv = "craftworld"\n[[task]]\ntask = "plank"\noptions = ["get_wood"]\n'
    "steps = 200\nnum_envs = 2\neval_episodes = 2\nwindow = 100\nlog_every = 100\n"
    "baseline = false\nannex = false\n"
)


@pytest.fixture(scope="module")
def result(tmp_path_factory) -> dict:
    """A real stream.json of a one-task stream (explicit options: no index to fit)."""
    d = tmp_path_factory.mktemp("stream")
    (d / "s.toml").write_text(STREAM)
    run_stream(d / "s.toml", out=d / "out")
    return json.loads((d / "out" / "stream.json").read_text())


def _report(d, capsys, doc) -> tuple[int, str]:
    d.mkdir()
    (d / "stream.json").write_text(json.dumps(doc))
    code = main(["stream", "report", str(d)])
    return code, capsys.readouterr().err


def _broken(doc: dict, how: str) -> dict:
    row = doc["results"][0]["tasks"][0]
    if how == "no annex":
        del row["annex"]
    elif how == "curve of text":
        row["curve"] = "x"
    elif how == "a task short":
        doc["results"][0]["tasks"] = []
    elif how == "steps of text":
        doc["stream"]["tasks"][0]["steps"] = "many"
    elif how == "annexed without options":
        row["annex"] = {"status": "annexed"}
    elif how == "no eval_success":
        del row["eval_success"]
    elif how == "a NaN success":  # before: read as 0.000 in the table
        row["eval_success"] = float("nan")
    # before: each of these was drawn or tabled as a measurement
    elif how == "reached after the curve ends":
        row["steps_to_0.9"] = row["curve"][-1][0] + 1
    elif how == "a success above 1":
        row["curve"][-1][1] = 1.5
    elif how == "steps that go back":
        row["curve"] = row["curve"] + [row["curve"][0]]
    elif how == "another task":
        row["task"] = "bridge"
    elif how == "a seed twice":
        doc["results"].append(json.loads(json.dumps(doc["results"][0])))
    elif how == "a seed finished and failed":
        doc["failed"] = [{"seed": row["seed"], "failed": "RuntimeError: x"}]
    elif how == "a failed seed that is a list":  # before: a TypeError traceback
        doc["failed"] = [{"seed": [1], "failed": "RuntimeError: x"}]
    return doc


@pytest.mark.parametrize(
    "doc",
    [{"bad": 1}, [], {"results": [{}]}, None, 5, "text", {"stream": [], "results": []}],
    ids=repr,
)
def test_stream_report_refuses_json_that_is_not_a_stream_result(tmp_path, capsys, doc):
    code, err = _report(tmp_path / "D", capsys, doc)
    assert code == 2, err
    assert err.startswith(
        f"optlib: error: {tmp_path / 'D' / 'stream.json'} is not a stream result ("
    )
    assert err.count("\n") == 1 and "Traceback" not in err
    assert sorted(p.name for p in (tmp_path / "D").iterdir()) == ["stream.json"]


@pytest.mark.parametrize(
    "how",
    [
        "no annex",
        "curve of text",
        "a task short",
        "steps of text",
        "annexed without options",
        "no eval_success",
        "a NaN success",
        "reached after the curve ends",
        "a success above 1",
        "steps that go back",
        "another task",
        "a seed twice",
        "a seed finished and failed",
        "a failed seed that is a list",
    ],
)
def test_stream_report_refuses_a_damaged_result(tmp_path, capsys, result, how):
    code, err = _report(tmp_path / "D", capsys, _broken(json.loads(json.dumps(result)), how))
    assert code == 2, err
    where = ("is not a stream result (results", "(stream.tasks[0]", "holds NaN", "(failed:")
    assert any(w in err for w in where), err
    assert err.count("\n") == 1
    assert sorted(p.name for p in (tmp_path / "D").iterdir()) == ["stream.json"]


def test_stream_report_of_a_real_result_is_written(tmp_path, capsys, result):
    code, err = _report(tmp_path / "D", capsys, result)
    assert code == 0, err
    names = {p.name for p in (tmp_path / "D").iterdir()}
    assert {"report.md", "transfer.png", "curves.png", "library.png"} <= names


def test_the_report_says_what_the_stream_removed_and_what_an_old_index_holds(
    tmp_path, capsys, result
):
    # before: stream.json recorded both and report.md said neither
    doc = json.loads(json.dumps(result))
    doc["stream"]["remove"] = ["use_workshop0"]
    doc["results"][0]["index"] = {"fitted": False, "indexes_removed": ["use_workshop0"]}
    code, err = _report(tmp_path / "D", capsys, doc)
    assert code == 0, err
    text = (tmp_path / "D" / "report.md").read_text()
    assert "removed by the stream: use_workshop0 (never offered)" in text
    assert "the library's index holds the removed use_workshop0; withheld" in text


def test_an_annexed_option_with_no_random_start_it_could_begin_from_is_reported(
    tmp_path, capsys, result
):
    # its success from random starts is null (no start initiated), which the stream writes:
    # before, the report refused the stream's own result
    doc = json.loads(json.dumps(result))
    doc["results"][0]["tasks"][0]["annex"] = {
        "status": "annexed",
        "options": [{"ref": "make_plank@1", "name": "make_plank", "effect": "e",
                     "success_training_starts": 0.8, "success_random_starts": None}],
    }  # fmt: skip
    code, err = _report(tmp_path / "D", capsys, doc)
    assert code == 0, err
    assert (
        "0.80 from training starts, n/a from random" in (tmp_path / "D" / "report.md").read_text()
    )
