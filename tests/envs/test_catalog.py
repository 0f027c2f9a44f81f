"""One rule for what a task is: every family's named tasks, and the ones a family generates
through its ``check_task`` hook (the Kitchen's grammar and composites), are accepted alike by
every command; anything else is refused in one short line."""

from __future__ import annotations

import pytest

from optlib.cli.main import main
from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.envs.catalog import check_task, families, family
from optlib.streams.spec import load_stream

# a goal of the Kitchen's grammar that no Table 5 task names, and a composite of two tasks
GENERATED = ["put_bottle_on_countertop-v000", "put_egg_on_plate-v000+put_apple_on_bowl-v000"]


@pytest.mark.parametrize("name", families())
def test_every_named_task_is_a_task_and_nonsense_is_refused_in_one_line(name):
    api = family(name)
    for task in api.task_names():
        check_task(api, task)
    with pytest.raises(NotFoundError, match="unknown .*task 'no_such_task'") as e:
        check_task(api, "no_such_task")
    assert "\n" not in str(e.value) and len(str(e.value)) < 300
    with pytest.raises(InvalidInputError, match="a task is named by a string"):
        check_task(api, 3)


@pytest.mark.parametrize("task", GENERATED)
def test_generated_kitchen_tasks_are_tasks(task):
    check_task(family("kitchen"), task)


def test_a_composite_whose_parts_share_objects_is_refused():
    with pytest.raises(InvalidInputError, match="parts share objects"):
        check_task(family("kitchen"), "put_egg_on_plate-v000+put_egg_on_countertop-v000")


@pytest.mark.parametrize("task", GENERATED)
def test_train_and_a_stream_take_what_envs_plan_takes(task, tmp_path, capsys):
    assert main(["envs", "plan", "--env", "kitchen", "--task", task]) == 0
    capsys.readouterr()
    # before: train and stream refused them with a 2,465-character list of the named tasks
    assert main(["train", "--env", "kitchen", "--task", task, "--steps", "60", "--no-store",
                 "--workers", "1", "--set", "eval_episodes=1", "--set", "log_every=30"]) == 0  # fmt: skip
    f = tmp_path / "s.toml"
    f.write_text(f'name = "gen"\nenv = "kitchen"\n[[task]]\ntask = "{task}"\nsteps = 60\n')
    assert [t.task for t in load_stream(f).tasks] == [task]
