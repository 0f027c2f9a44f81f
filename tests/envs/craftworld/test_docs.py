"""docs/envs/craftworld.md agrees with the code: tasks table, options, observation, API."""

from __future__ import annotations

import inspect
from pathlib import Path

from optlib.envs.craftworld import api
from optlib.envs.craftworld.cookbook import load_cookbook
from optlib.envs.craftworld.planner import _search, option_names

DOC = Path(__file__).resolve().parents[3] / "docs" / "envs" / "craftworld.md"


def _tasks_table() -> list[str]:
    book = load_cookbook()
    names = option_names(book)
    start = ((0,) * book.n_kinds, (9,) * len(book.primitives), (False,) * len(book.guarded))
    rows = []
    for task in api.task_names():
        goal = book.index[task]
        alts = [
            " + ".join(book.kinds[k] + (f" x{n}" if n > 1 else "") for k, n in r.use)
            + f" @ {book.kinds[r.at]}"
            for r in book.recipes.get(goal, [])
        ]
        if not alts:
            guard = book.tool_of(goal)
            alts = [f"behind {book.kinds[book.guarded[goal]]} (needs a {book.kinds[guard.tool]})"]
        seq = _search(book, goal, start, 16)[0]
        needs = ", ".join(sorted(book.kinds[k] for k in book.needs(goal)))
        plan = " ".join(names[i] for i in seq)
        rows.append(f"| {task} | {' / '.join(alts)} | {needs} | {plan} | {len(seq)} |")
    return rows


def test_tasks_table_is_current():
    text = DOC.read_text()
    block = text.split("<!-- tasks-table")[1].split("<!-- /tasks-table -->")[0]
    body = [line for line in block.splitlines() if line.startswith("| ") and "---" not in line]
    assert body[1:] == _tasks_table()


def test_options_observation_and_api_are_documented():
    text = DOC.read_text()
    for name in api.option_names():
        assert name.split("_", 1)[1] in text
    assert "`[0, 1025)`" in text and "`[1025, 2050)`" in text and "`[2050, 2091)`" in text
    assert api.OBS_DIM == 2091 == 51 * api.N_KINDS
    for fn in (
        "task_names",
        "make_env",
        "option_names",
        "option_specs",
        "make_option",
        "plan",
        "goal_descriptor",
        "obs_feature_names",
        "bench",
    ):
        assert f"| `{fn}` |" in text
        assert callable(getattr(api, fn))
    assert (
        str(inspect.signature(api.make_env)) == "(task: 'str', **kwargs: 'Any') -> 'CraftWorldEnv'"
    )
    assert "BENCH_TABLE" not in text


def test_bench_figures_are_in_the_doc():
    text = DOC.read_text()
    speed = text.split("## Speed")[1].split("## CLI")[0]
    assert "steps_per_s" in speed or "steps/s" in speed
    assert "1024" in speed and "single" in speed


def test_returns_table_rows_are_current():
    from optlib.envs.craftworld.figures import plan_returns

    block = DOC.read_text().split("<!-- returns-table")[1].split("<!-- /returns-table -->")[0]
    rows = {line.split(" | ")[0][2:]: line for line in block.splitlines() if line.startswith("| ")}
    assert len(rows) == 1 + len(api.task_names())
    for task in ("plank", "bridge"):
        r = plan_returns(task, 100, 0)
        expected = (
            f"| {task} | {r['mean_return']:.4f} | {r['mean_steps']:.2f} | {r['solved']}/100 "
            f"| {r['best_return']:.4f} |"
        )
        assert rows[task] == expected


def test_the_batched_smdp_threshold_in_the_doc_is_the_trainers():
    from optlib.adaptation.trainer import SMDP_BATCH_FROM

    text = DOC.read_text()
    assert f"`SMDP_BATCH_FROM` = {SMDP_BATCH_FROM} envs up" in text
    assert "| `make_smdp_vector` |" in text and callable(api.make_smdp_vector)
