"""A stream file's up-front checks (streams/spec.py): refused with exit 2 before any library is
touched - the abstraction against the env family, and the counts a stream needs at least one of."""

from __future__ import annotations

import hashlib
import os

import pytest

from optlib.cli.main import main
from optlib.core.errors import InvalidInputError
from optlib.streams import load_stream

TASK = (
    "steps = 200\nnum_envs = 2\neval_episodes = 2\nwindow = 100\nlog_every = 100\n"
    "baseline = false\n"
)
"""A task that would train in a second or two if a check let it through."""


def _stream(env: str = "craftworld", task: str = "plank", body: str = "", head: str = "") -> str:
    # explicit options: no retrieval index to fit, so an accepted file would run at once
    option = "get_wood" if env == "craftworld" else "navigate_to_table_countertop"
    return (
        f'name = "checks"\nenv = "{env}"\n{head}\n[[task]]\ntask = "{task}"\n'
        f'options = ["{option}"]\n{TASK}{body}' + ("" if "annex" in body else "annex = false\n")
    )


def _refused(tmp_path, capsys, text: str) -> str:
    """Run ``text`` as a stream on a fresh library: exit 2, one error line, nothing touched."""
    tmp_path.mkdir(exist_ok=True)
    f = tmp_path / "s.toml"
    f.write_text(text)
    lib = tmp_path / "lib.db"
    assert main(["init", "--db", str(lib)]) == 0
    capsys.readouterr()
    before = hashlib.sha256(lib.read_bytes()).hexdigest()
    code = main(["stream", str(f), "--db", str(lib), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("optlib: error: ") and err.count("\n") == 1, err
    assert hashlib.sha256(lib.read_bytes()).hexdigest() == before
    assert not (tmp_path / "out").exists()
    return err


def test_stream_refuses_an_abstraction_that_does_not_fit_the_env_family(tmp_path, capsys):
    # before: the index was fitted and plank trained, then annex failed on the observation
    # size (exit 1, the library changed)
    err = _refused(tmp_path, capsys, _stream(body='annex = true\nabstraction = "held-object"\n'))
    assert "task 1: abstraction 'held-object' does not fit craftworld" in err
    assert "680 values, got 2091" in err  # annex's own check, made up front
    # from [defaults] too, and whether or not the task annexes
    head = '[defaults]\nabstraction = "held-object"\n'
    assert "held-object" in _refused(tmp_path / "d", capsys, _stream(head=head))


def test_stream_held_object_fits_kitchen(tmp_path):
    f = tmp_path / "k.toml"
    task = "put_crockery_bottle_on_table_countertop-v000"
    f.write_text(_stream("kitchen", task, 'annex = true\nabstraction = "held-object"\n'))
    assert load_stream(f).tasks[0].abstraction == "held-object"


@pytest.mark.parametrize(
    ("body", "head", "message"),
    [
        ("eval_episodes = 0\n", "", "eval_episodes must be >= 1"),
        ("eval_episodes = -1\n", "", "eval_episodes must be >= 1"),
        ("", "[defaults]\neval_episodes = 0\n", "eval_episodes must be >= 1"),
        # the task's own keys through config: past their checks (eval_episodes = 0 ran with no
        # evaluation) and past --max-steps (total_steps), with a budget the figures do not know
        ("config = {eval_episodes = 0}\n", "", "'eval_episodes' is the task's own key"),
        ("config = {run.eval_episodes = 0}\n", "", "own key eval_episodes"),
        ("config = {total_steps = 100000}\n", "", "'total_steps' is the task's own key steps"),
        ("config = {num_envs = 3}\n", "", "'num_envs' is the task's own key"),
        ("config = {window = 50}\n", "", "'window' is the task's own key"),
        ("config = {log_every = 50}\n", "", "'log_every' is the task's own key"),
    ],
)
def test_stream_refuses_counts_a_stream_cannot_run_with(tmp_path, capsys, body, head, message):
    # TASK's eval_episodes = 2 comes after [defaults]' and a later key would win: drop it
    text = _stream(body=body, head=head)
    if "eval_episodes" in body + head and "config" not in body:
        text = text.replace("eval_episodes = 2\n", "", 1)
    assert message in _refused(tmp_path, capsys, text)


def test_stream_counts_at_their_lowest_are_accepted(tmp_path):
    f = tmp_path / "s.toml"
    text = _stream(body="").replace("eval_episodes = 2", "eval_episodes = 1")
    f.write_text(text.replace("num_envs = 2", "num_envs = 1").replace("steps = 200", "steps = 1"))
    t = load_stream(f).tasks[0]
    assert (t.eval_episodes, t.num_envs, t.steps) == (1, 1, 1)
    f.write_text(text.replace("window = 100", "window = 0"))
    with pytest.raises(InvalidInputError, match="window and log_every must be positive"):
        load_stream(f)


def test_a_stream_path_that_is_a_folder_is_named_as_one(tmp_path):
    from optlib.core.errors import InvalidInputError
    from optlib.streams import load_stream

    (tmp_path / "sdir").mkdir()
    with pytest.raises(InvalidInputError, match="sdir is a folder"):
        load_stream(tmp_path / "sdir")
    # before: "stream file . is a folder" and, for a FIFO, "does not exist"
    with pytest.raises(InvalidInputError, match="stream '' names no file"):
        load_stream("")
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(InvalidInputError, match="fifo is not a regular file"):
        load_stream(tmp_path / "fifo")


_ALL = ", ".join(
    f'"{o}"' for o in __import__("optlib.envs.craftworld.api", fromlist=["x"]).option_names()
)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        # before: found inside the seed, after OUT/seed-0.db was made (a failed run, exit 1)
        (_stream().replace('["get_wood"]', '["get_wood", "get_wood"]'), "'get_wood' twice"),
        (_stream().replace('["get_wood"]', '["get_wood@latest"]'), "names, not refs"),
        (_stream().replace('["get_wood"]', '["@1"]'), "names, not refs"),
        (_stream(head='remove = ["get_iron", "get_iron"]'), "remove lists 'get_iron' twice"),
        (_stream(head=f"remove = [{_ALL}]"), "remove lists every craftworld option"),
        # an annex name that is a pre-encoded option's: refused after training, or (removed)
        # annexed as the very option the stream removed
        (_stream(body='annex = true\nname = "get_wood"\n'), "name 'get_wood' is taken"),
        (
            _stream(
                head='remove = ["use_workshop0"]', body='annex = true\nname = "use_workshop0"\n'
            ),
            "name 'use_workshop0' is in the stream's remove list",
        ),
        # a task after a named annex is checked up front too: `foo` may land, make_plank not
        (
            _stream(body='annex = true\nname = "foo"\n')
            + f'[[task]]\ntask = "hammer"\noptions = ["get_wood", "foo", "make_plank"]\n{TASK}',
            "task hammer: options not in the library (or removed by the stream): ['make_plank']",
        ),
        # after an unnamed annex only a default name (make_..., clear_...) may land: before,
        # `no_such_option` was found after the first task trained
        (
            _stream(body="annex = true\n")
            + f'[[task]]\ntask = "hammer"\noptions = ["make_plank", "no_such_option"]\n{TASK}',
            "(or removed by the stream): ['no_such_option']",
        ),
        # before: failed inside the seed (ValueError, exit 1) after OUT/seed-0.db was made
        (
            'name = "s"\nenv = "craftworld"\n[[task]]\ntask = "plank"\nretrieval = "planner"\n'
            'learner = "imitation"\n',
            "learner imitation imitates a removed option, and remove lists none",
        ),
    ],
)
def test_stream_refuses_option_lists_a_seed_would_fail_on(tmp_path, capsys, text, message):
    assert message in _refused(tmp_path, capsys, text)
