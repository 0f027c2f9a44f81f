"""docs/envs/kitchen.md says what the code does."""

from __future__ import annotations

import re
from pathlib import Path

from optlib.envs.kitchen import api
from optlib.envs.kitchen.env import MAX_STEPS, STEP_PENALTY
from optlib.envs.kitchen.spec import SPEC
from optlib.envs.kitchen.tasks import TABLE5, get_task

DOC = (Path(__file__).resolve().parents[3] / "docs" / "envs" / "kitchen.md").read_text()


def test_action_table_matches_the_spec():
    rows = re.findall(r"^\| (\d+) \| `(\w+)` \|", DOC, flags=re.M)
    assert [(int(i), n) for i, n in rows] == [(a.index, a.name) for a in SPEC.actions]


def test_options_and_tasks_are_documented():
    for name in api.option_names():
        assert f"| `{name}` |" in DOC, name
    for name in TABLE5:
        assert f"| `{name}` | {', '.join(get_task(name).recipe)} |" in DOC, name
    assert f"lists the six, then {len(api.task_names()) - 6} single-recipe tasks" in DOC


def test_columns_and_constants():
    for j, attr in enumerate(SPEC.attributes):
        assert re.search(rf"^\| {j} \| {re.escape(attr)}", DOC, flags=re.M), attr
    for i, obj in enumerate(SPEC.objects):
        assert f"| {i} | {obj} |" in DOC
    assert f"`max_steps` = {MAX_STEPS}" in DOC and f"-{STEP_PENALTY} per step" in DOC
    assert f"`OBS_DIM = {api.OBS_DIM}`" in DOC and f"`N_ACTIONS = {api.N_ACTIONS}`" in DOC
    assert f"`GOAL_DIM = {api.GOAL_DIM}`" in DOC
