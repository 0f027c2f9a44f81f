"""Hostile and careless input to the training-side commands, as a table-driven sweep.

Each class of bad input is a table of command lines run through the real CLI entry point
(``optlib.cli.main.main``) and counted: tried, clean exit 2 (one error line, no traceback),
tracebacks, hangs, accepted (exit 0 where a refusal was due), other exits, and refusals that
wrote something anyway. A class runs in a child process (this file as a script), each case in
a fresh folder with a SIGALRM deadline, and the child itself under a subprocess timeout, so
a hang is counted, never waited for.

``run_sweep()`` returns the counts (``python tests/cli/test_bad_input_training.py`` prints them).
"""

from __future__ import annotations

import hashlib
import io
import json
import multiprocessing
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass, field
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the shared harness, also as a script
import sweep  # noqa: E402
from sweep import Counts, Hang  # noqa: E402

HUGE = "99999999999999999999"  # beyond int64
# A refusal takes a second or two; past this a case counts as a hang (the environment variable
# shortens it for a sweep of code that is expected to hang a lot).
CASE_SECONDS = float(os.environ.get("OPTLIB_SWEEP_CASE_SECONDS", "45"))


@dataclass
class Case:
    argv: list[str]
    """The command line after ``optlib``; ``{tmp}`` is the case's own folder (also its cwd)."""
    setup: Callable[[Path], None] | None = None
    """Makes the case's files before the run (they must be left exactly as they were)."""
    env: dict[str, str] = field(default_factory=dict)
    expect: str = "refuse"
    """``refuse``: exit 2 with one error line and nothing written; ``ok``: exit 0."""


# -- set-ups ----------------------------------------------------------------------------------


def _init(path: Path) -> None:
    from optlib.cli.main import main

    with redirect_stdout(io.StringIO()):
        assert main(["init", "--db", str(path)]) == 0


def init_db(d: Path) -> None:
    _init(d / "lib.db")


def random_db(d: Path) -> None:
    (d / "lib.db").write_bytes(os.urandom(4096))


def foreign_db(d: Path) -> None:
    con = sqlite3.connect(d / "lib.db")
    con.execute("CREATE TABLE customers (id INTEGER PRIMARY KEY, name TEXT)")
    con.commit()
    con.close()


def dir_db(d: Path) -> None:
    (d / "lib.db").mkdir()


def out_is_file(d: Path) -> None:
    (d / "out").write_text("not a folder\n")


TINY_TASK = (
    "steps = 200\nnum_envs = 2\neval_episodes = 2\nwindow = 100\nlog_every = 100\n"
    "annex = false\nbaseline = false\n"
)
TINY_INDEX = "[index]\ntasks = 30\nepochs = 1\neval_tasks = 5\n"
"""The index a stream fits first for its default retrieval (``index``), kept small."""


def stream_file(
    body: str = "", *, name: str | None = "tiny", env: str = "craftworld", head: str = TINY_INDEX
) -> Callable[[Path], None]:
    """A set-up writing ``{tmp}/s.toml``: a one-task stream with ``body`` added to its task."""

    def setup(d: Path) -> None:
        top = f"name = {json.dumps(name)}\n" if name is not None else ""
        task = "plank" if env == "craftworld" else "put_crockery_bottle_on_table_countertop-v000"
        text = f'{top}env = "{env}"\n{head}\n[[task]]\ntask = "{task}"\n{TINY_TASK}{body}'
        (d / "s.toml").write_text(text)

    return setup


def two_tasks(last: str) -> Callable[[Path], None]:
    """A two-task stream whose second task carries ``last`` (a bad value found only late)."""

    def setup(d: Path) -> None:
        text = (
            'name = "two"\nenv = "craftworld"\n[defaults]\n'
            + TINY_TASK
            + '[[task]]\ntask = "plank"\n[[task]]\ntask = "hammer"\n'
            + last
        )
        (d / "s.toml").write_text(text)

    return setup


def raw_stream(text: str) -> Callable[[Path], None]:
    def setup(d: Path) -> None:
        (d / "s.toml").write_text(text)

    return setup


def victim(d: Path) -> None:
    """Two real libraries in ``victim/`` and a stream whose name is that folder's path."""
    (d / "victim").mkdir()
    for s in (0, 1):
        _init(d / "victim" / f"seed-{s}.db")
    stream_file(name=str(d / "victim"))(d)


def foreign_seed_libs(d: Path) -> None:
    """An ``out/`` holding someone's libraries where the stream would put its own."""
    (d / "out").mkdir()
    _init(d / "out" / "seed-0.db")
    _init(d / "out" / "seed-1.db")
    stream_file()(d)


def junk_seed_lib(d: Path) -> None:
    (d / "out").mkdir()
    (d / "out" / "seed-0.db").write_bytes(os.urandom(2048))
    stream_file()(d)


def dir_seed_lib(d: Path) -> None:
    (d / "out" / "seed-1.db").mkdir(parents=True)
    stream_file()(d)


def _both(*setups: Callable[[Path], None]) -> Callable[[Path], None]:
    def setup(d: Path) -> None:
        for s in setups:
            s(d)

    return setup


# -- the tables -------------------------------------------------------------------------------

TRAIN = ["train", "--env", "craftworld", "--task", "plank", "--options", "get_wood"]
FAST = ["--steps", "100", "--set", "eval_episodes=1", "--no-store"]
STREAM = ["stream", "{tmp}/s.toml", "--out", "{tmp}/out"]

CLASSES: dict[str, list[Case]] = {}

# A stream's name is a name, never a path; a stream never replaces a library it did not make.
CLASSES["stream_name_is_a_path"] = [
    Case(["stream", "{tmp}/s.toml", "--seeds", "2"], setup=victim),
    Case(STREAM, setup=stream_file(name="../escape")),
    Case(STREAM, setup=stream_file(name="a/b")),
    Case(STREAM, setup=stream_file(name="")),
    Case(STREAM, setup=stream_file(name="with space")),
    Case(STREAM, setup=stream_file(name="-dash-first")),
    Case(STREAM, setup=stream_file(name="x" * 200)),
    Case(STREAM, setup=raw_stream('name = 5\nenv = "craftworld"\n[[task]]\ntask = "plank"\n')),
    Case([*STREAM, "--seeds", "2"], setup=foreign_seed_libs),
    Case([*STREAM, "--seeds", "2", "--db", "{tmp}/lib.db"], setup=foreign_seed_libs),
    Case(STREAM, setup=junk_seed_lib),
    Case([*STREAM, "--seeds", "2"], setup=dir_seed_lib),
    Case([*STREAM, "--seeds", "2", "--db", "{tmp}/out/seed-1.db"], setup=stream_file()),
    Case(STREAM, setup=_both(stream_file(), out_is_file)),
]

# Integers beyond int64, zero and negative counts and seeds, NaN: refused at the edge.
_RANGE_TRAIN = [
    ["--steps", HUGE],
    ["--steps", "0"],
    ["--steps", "-5"],
    ["--seeds", "0"],
    ["--seeds", "-1"],
    ["--seeds", HUGE],
    ["--seed-start", "-1"],
    ["--seed-start", HUGE],
    ["--seed-start", "2147483647", "--seeds", "2"],
    ["--workers", "0"],
    ["--workers", "-3"],
    ["--workers", HUGE],
    ["--retrieve", "--top-p", "0"],
    ["--retrieve", "--top-p", "1.5"],
    ["--retrieve", "--top-p", "nan"],
]
_RANGE_SET = [
    "log_every=-1",
    "log_every=0",
    "checkpoint_every=-1",
    f"total_steps={HUGE}",
    "num_envs=0",
    "num_envs=100000",
    "hidden=0",
    "eval_episodes=-1",
    "window=0",
    "rollout=0",
    "threads=0",
    "base_epochs=0",
    "sil_batch=0",
    "gamma=2",
    "gamma=-0.1",
    "lr=-1",
    "rms_eps=0",
    "rms_alpha=1.5",
    "max_grad_norm=0",
    "base_clip=1",
    "base_lr=0",
    "ent_coef=-1",
    "seed=-1",
    "options=a",
    "hidden=1e3",
    "lr=fast",
    # not YAML at all (before: yaml's own traceback, exit 1)
    "lr=[1",
    "lr={{a: 1",  # {{ : the harness formats {tmp}
    "lr=\t",
    "lr=!!python/object:os.system",
]
CLASSES["numbers_out_of_range"] = (
    [Case(["train", "--env", "craftworld", "--task", "plank", *a]) for a in _RANGE_TRAIN]
    + [Case([*TRAIN, *FAST, "--set", kv]) for kv in _RANGE_SET]
    + [
        Case(["stream", "demo-stream", "--seeds", "0"]),
        Case(["stream", "demo-stream", "--workers", "0"]),
        Case(["stream", "demo-stream", "--seeds", HUGE]),
        Case(["stream", "demo-stream", "--seed-start", "-1"]),
        Case(["stream", "demo-stream", "--seed-start", str(2**31 - 1), "--seeds", "2"]),
        Case(["experiment", "table2", "--seeds", "0"]),
        Case(["experiment", "table2", "--workers", "0"]),
        Case(["experiment", "table2", "--steps", "-1"]),
        Case(["experiment", "table2", "--seed-start", "-1"]),
        Case(["experiment", "table2", "--seed-start", str(2**31 - 1), "--seeds", "2"]),
        Case(["experiment", "base-reward", "--seeds", "-2"]),
        Case(["experiment", "offpolicy", "--workers", HUGE]),
        Case(["experiment", "kitchen", "--seed-start", "-1"]),
        Case(["experiment", "kitchen", "--tasks", "no_such_task"]),
        Case(["experiment", "kitchen", "--tasks", ","]),
        Case(["experiment", "base-reward", "--tasks", "plank"]),
        Case(["experiment", "table2", "--set", "base=false"]),
        Case(["experiment", "table2", "--set", "task=plank"]),
        Case(["envs", "plan", "--env", "craftworld", "--task", "plank", "--seed", "-1"]),
        Case(["envs", "plan", "--env", "craftworld", "--task", "plank", "--seed", HUGE]),
        Case(["envs", "render", "--env", "craftworld", "--task", "plank", "--seed", "-7"]),
        Case(["envs", "returns", "--env", "craftworld", "--task", "plank", "--episodes", "0"]),
        Case(["envs", "returns", "--env", "craftworld", "--task", "nope", "--episodes", "2"]),
        Case(["envs", "optimum", "--env", "craftworld", "--task", "plank", "--episodes", "-1"]),
        Case(["envs", "figure", "--env", "craftworld", "--task", "plank", "--seed", "-1"]),
        Case(["envs", "figure", "--env", "craftworld", "--task", "plank", "--out", "{tmp}/f.txt"]),
        Case(
            ["envs", "figure", "--env", "craftworld", "--task", "plank", "--out", "{tmp}/n/f.png"]
        ),
        Case(["bench", "env", "--steps", "0"]),
        Case(["bench", "env", "--sizes", "0"]),
        Case(["bench", "env", "--sizes", HUGE]),
        Case(["bench", "env", "--sizes", "a,b"]),
        Case(["bench", "env", "--seed", "-1"]),
        Case(["bench", "train", "--steps", "0"]),
        Case(["bench", "train", "--repeats", HUGE]),
        Case(["index", "fit", "--env", "craftworld", "--tasks", "0"]),
        Case(["index", "fit", "--env", "craftworld", "--epochs", "-1"]),
        Case(["index", "fit", "--env", "craftworld", "--dim", "0"]),
        Case(["index", "fit", "--env", "craftworld", "--seed", "-1"]),
        Case(["index", "fit", "--env", "craftworld", "--eval-tasks", "0"]),
        Case(["index", "scale", "--env", "craftworld", "--sizes", "0"]),
        Case(["index", "scale", "--env", "craftworld", "--sizes", ","]),
        Case(["index", "scale", "--env", "craftworld", "--sizes", "a,b"]),
        Case(["index", "scale", "--env", "craftworld", "--sizes", "15,15"]),
        Case(["experiment", "table2", "--rows", "1,1"]),
        Case(["experiment", "table2", "--rows", "1,,2"]),
        Case(["index", "scale", "--env", "craftworld", "--tasks", "0"]),
        Case(["retrieve", "--env", "craftworld", "--task", "plank", "--seed", "-1"]),
        Case(["retrieve", "--env", "craftworld", "--task", "plank", "--top-k", "0"]),
        Case(["retrieve", "--env", "craftworld", "--task", "plank", "--top-k", HUGE]),
        Case(["retrieve", "--env", "craftworld", "--task", "plank", "--top-p", "nan"]),
        Case(["retrieve", "--env", "craftworld", "--task", "plank", "--threshold", "inf"]),
        Case(["annex", "0"]),
        Case(["annex", "-1"]),
        Case(["annex", HUGE]),
        Case(["annex", "1", "--worlds", "0"]),
        Case(["annex", "1", "--worlds", HUGE]),
        Case(["annex", "1", "--seed", "-1"]),
        Case(["annex", "1", "--name", "bad name", "--db", "{tmp}/lib.db"], setup=init_db),
    ]
)

# Everything is validated before the first step, and a refusal writes nothing: the default
# budgets here would train for minutes if a check came after the work.
_LATE_TRAIN = ["train", "--env", "craftworld", "--task", "plank", "--options", "get_wood"]
CLASSES["validation_after_the_work"] = [
    Case([*_LATE_TRAIN, "--set", "lr=nan", "--db", "{tmp}/lib.db"], setup=init_db),
    Case([*_LATE_TRAIN, "--set", "lr=.inf", "--db", "{tmp}/lib.db"], setup=init_db),
    Case([*_LATE_TRAIN, "--set", "gamma=nan", "--no-store"]),
    Case([*_LATE_TRAIN, "--set", "gamma=0.5", "--no-store"]),
    Case([*_LATE_TRAIN, "--set", "base_symmetric=true", "--env", "kitchen", "--no-store"]),
    Case([*_LATE_TRAIN, "--db", "{tmp}/missing/lib.db"]),
    Case([*_LATE_TRAIN, "--db", "{tmp}/lib.db"], setup=random_db),
    Case([*_LATE_TRAIN, "--db", "{tmp}/lib.db"], setup=foreign_db),
    Case([*_LATE_TRAIN, "--db", "{tmp}/lib.db"], setup=dir_db),
    Case([*_LATE_TRAIN, "--no-store", "--out", "{tmp}/out"], setup=out_is_file),
    Case([*_LATE_TRAIN, "--no-store", "--out", "{tmp}/out/deeper"], setup=out_is_file),
    Case([*_LATE_TRAIN, "--retrieve", "--db", "{tmp}/none.db"]),
    Case([*_LATE_TRAIN, "--no-store", "--set", "base=false", "--options", "get_nothing"]),
    Case(STREAM, setup=stream_file('retrieval = "index"\ntop_p = 5.0\n')),
    Case(STREAM, setup=stream_file("top_p = nan\n")),
    Case(STREAM, setup=stream_file("top_p = 0\n")),
    Case(STREAM, setup=two_tasks('retrieval = "index"\ntop_p = 5.0\n')),
    Case(STREAM, setup=two_tasks('config = {lr = "fast"}\n')),
    Case(STREAM, setup=two_tasks("config = {lr = nan}\n")),
    Case(STREAM, setup=two_tasks("config = {gamma = 0.5}\n")),
    Case(STREAM, setup=two_tasks("config = {log_every = -1}\n")),
    Case(STREAM, setup=two_tasks("config = {seed = 3}\n")),
    Case(STREAM, setup=two_tasks("steps = 0\n")),
    Case(STREAM, setup=two_tasks("num_envs = 0\n")),
    Case(STREAM, setup=two_tasks("eval_episodes = -1\n")),
    Case(STREAM, setup=two_tasks('name = "bad name"\n')),
    Case(STREAM, setup=two_tasks('options = ["get_wood", 3]\n')),
    Case(STREAM, setup=stream_file('options = ["get_nothing"]\n')),
    Case(
        STREAM,
        setup=stream_file("", env="kitchen", head="[defaults]\nconfig = {base_symmetric = true}\n"),
    ),
    Case(STREAM, setup=stream_file("", head="[index]\ntasks = 0\n")),
    Case(STREAM, setup=stream_file("", head='[index]\nepochs = "many"\n')),
    Case(STREAM, setup=stream_file("", head="[index]\nepochs = 1000000\n")),
    Case(STREAM, setup=stream_file("", head="defaults = 5\n")),
    Case(STREAM, setup=stream_file("", head='remove = "use_workshop0"\n')),
    Case(STREAM, setup=stream_file("", head="remove = [1]\n")),
    Case(STREAM, setup=stream_file("", head="description = 5\n")),
    Case(STREAM, setup=raw_stream('env = "craftworld"\ntask = "plank"\n')),
    Case(STREAM, setup=raw_stream('env = "craftworld"\ntask = ["plank"]\n')),
    Case(STREAM, setup=raw_stream('env = "craftworld"\n[[task]]\ntask = "plank"\nsteps = true\n')),
    Case(STREAM, setup=raw_stream('env = "craftworld"\n[[task]]\ntask = "plank"\nmode = "fly"\n')),
    Case(STREAM, setup=raw_stream("\x00\xff binary")),
    Case(["stream", "{tmp}/s.toml", "--db", "{tmp}/lib.db"], setup=_both(stream_file(), random_db)),
    Case(["stream", "{tmp}/s.toml", "--db", "{tmp}/missing/lib.db"], setup=stream_file()),
    Case(["stream", "{tmp}/s.toml", "--db", "{tmp}/absent.db"], setup=stream_file()),
    Case(["stream", "{tmp}/s.toml", "--db", ""], setup=stream_file()),
    Case(
        ["stream", "{tmp}/s.toml"],
        setup=_both(stream_file(), random_db),
        env={"OPTLIB_DB": "lib.db"},
    ),
    Case(["--db", "{tmp}/lib.db", "stream", "{tmp}/s.toml"], setup=_both(stream_file(), dir_db)),
    Case(["stream", "{tmp}/nowhere.toml"]),
    Case(["stream", "nowhere/craftworld-stream.toml"]),
    Case(["demo", "--db", "{tmp}/missing/lib.db"]),
    Case(["demo", "--db", "{tmp}/lib.db"], setup=random_db),
    Case(["demo", "--db", ""]),
    Case(["demo", "--db", ":memory:"]),
    Case(["demo", "--db", "{tmp}/lib.db"], setup=dir_db),
    Case(["demo", "--out", "{tmp}/out"], setup=out_is_file),
]

# Every count has an upper bound (core/limits.py): these would otherwise run until killed.
CLASSES["unbounded_counts"] = [
    Case(["train", "--env", "craftworld", "--task", "plank", "--seeds", "1000000"]),
    Case(["train", "--env", "craftworld", "--task", "plank", "--steps", "1000000000000"]),
    Case([*TRAIN, "--no-store", "--set", "total_steps=1000000000000"]),
    Case([*TRAIN, "--no-store", "--set", "num_envs=10000000"]),
    Case([*TRAIN, "--no-store", "--set", "eval_episodes=1000000000"]),
    Case(STREAM, setup=stream_file("steps = 1000000000000\n")),
    Case(STREAM, setup=stream_file("eval_episodes = 1000000000\n")),
    Case(["stream", "demo-stream", "--seeds", "1000000"]),
    Case(["stream", "demo-stream", "--workers", "100000"]),
    Case(["index", "scale", "--env", "craftworld", "--sizes", HUGE]),
    Case(["index", "scale", "--env", "craftworld", "--sizes", "15,1000000000"]),
    Case(["index", "scale", "--env", "craftworld", "--epochs", "1000000000"]),
    Case(["index", "fit", "--env", "craftworld", "--tasks", "1000000000"]),
    Case(["index", "fit", "--env", "craftworld", "--epochs", "1000000000"]),
    Case(["index", "fit", "--env", "craftworld", "--dim", "1000000000"]),
    Case(["envs", "returns", "--env", "craftworld", "--episodes", "1000000000"]),
    Case(["envs", "optimum", "--env", "craftworld", "--episodes", "1000000000"]),
    Case(["bench", "env", "--steps", "1000000000000"]),
    Case(["bench", "env", "--sizes", "1,1000000000"]),
    Case(["bench", "train", "--steps", "1000000000000"]),
    Case(["experiment", "table2", "--seeds", "1000000"]),
    Case(["experiment", "table2", "--steps", "1000000000000"]),
    Case(["experiment", "kitchen", "--seeds", "1000000"]),
    Case(["annex", "1", "--worlds", "1000000000"]),
]

# Controls: what the checks must still let through (small budgets).
CLASSES["controls"] = [
    Case([*TRAIN, *FAST], expect="ok"),
    Case([*TRAIN, *FAST, "--seed-start", "2147483647"], expect="ok"),
    Case(
        [*TRAIN, "--steps", "100", "--set", "eval_episodes=0", "--db", "{tmp}/lib.db"],
        setup=init_db,
        expect="ok",
    ),
    Case(["envs", "plan", "--env", "craftworld", "--task", "plank", "--seed", "7"], expect="ok"),
    Case(["bench", "env", "--steps", "100", "--sizes", "1", "--json"], expect="ok"),
    Case(["demo", "--help"], expect="ok"),
]


# -- running ----------------------------------------------------------------------------------


def _snapshot(d: Path) -> dict[str, str]:
    out = {}
    for p in sorted(d.rglob("*")):
        rel = str(p.relative_to(d))
        if p.is_symlink() or not p.is_file():
            out[rel] = "dir" if p.is_dir() else "other"
        elif not p.name.endswith(("-wal", "-shm")):  # SQLite's side files come and go
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _error_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith(("optlib: error:", "Error:"))]


def run_case(case: Case, root: Path, seconds: float = CASE_SECONDS) -> tuple[str, str]:
    """Run one case in this process; return (outcome, detail). Outcomes: clean, accepted,
    other, wrote, traceback, hang (refusals) and ok, failed (controls)."""
    from optlib.cli.main import main

    d = Path(tempfile.mkdtemp(dir=root))
    if case.setup is not None:
        case.setup(d)
    before = _snapshot(d)
    argv = [a.format(tmp=d) for a in case.argv]
    saved_env = dict(os.environ)
    os.environ.pop("OPTLIB_DB", None)
    os.environ.update({"OPTLIB_QUIET": "1", "CI": "1", **case.env})
    cwd = os.getcwd()
    os.chdir(d)
    out, err = io.StringIO(), io.StringIO()

    def alarm(signum, frame):
        # The case's own worker processes go first: a pool's shutdown would wait for them. The
        # timer repeats, so a wait that swallowed one alarm is interrupted again.
        for child in multiprocessing.active_children():
            child.kill()
        raise Hang

    seconds *= sweep.load_stretch()  # a deadline for hangs, not a timing
    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds, 2.0)
    t0 = time.monotonic()
    try:
        with redirect_stdout(out), redirect_stderr(err):
            rc = main(argv)
    except Hang:
        return "hang", f"{argv}: still running after {seconds:.0f} s"
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    except Exception:
        return "traceback", f"{argv}:\n{traceback.format_exc()}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        os.chdir(cwd)
        os.environ.clear()
        os.environ.update(saved_env)
    took = time.monotonic() - t0
    text = err.getvalue()
    detail = f"{argv}: exit {rc} after {took:.1f} s; stderr: {text.strip()[-600:]}"
    if case.expect == "ok":
        return ("ok" if rc == 0 else "failed"), detail
    if "Traceback" in text:
        return "traceback", detail
    if rc == 0:
        return "accepted", detail
    if rc != 2 or len(_error_lines(text)) != 1:
        return "other", detail
    if _snapshot(d) != before:
        return "wrote", f"{detail}; files before {sorted(before)}, after {sorted(_snapshot(d))}"
    return "clean", detail


def sweep_class(name: str) -> Counts:
    """Run one class in a child process (this file as a script), under a timeout."""
    cases = CLASSES[name]
    return sweep.sweep_class(__file__, name, len(cases), 120 + len(cases) * (CASE_SECONDS + 5))


def run_sweep(classes: list[str] | None = None) -> dict[str, Counts]:
    """Counts per class and ``"total"`` (the controls are counted apart)."""
    return sweep.run_sweep(classes or list(CLASSES), sweep_class)


def _child(name: str) -> None:
    root = Path(tempfile.mkdtemp(prefix=f"sweep-{name}-"))
    try:
        for case in CLASSES[name]:
            outcome, detail = run_case(case, root)
            print("CASE " + json.dumps([outcome, detail]), flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)


# -- the tests: one per class -----------------------------------------------------------------


@pytest.mark.parametrize(
    "name",
    [
        "stream_name_is_a_path",
        "numbers_out_of_range",
        "validation_after_the_work",
        "unbounded_counts",
    ],
)
def test_bad_input_is_refused_in_one_line(name):
    c = sweep_class(name)
    print(c.summary(name))
    assert c.clean_exit_2 == c.tried, "\n\n".join(c.failures)
    assert c.tracebacks == c.hangs == c.accepted == c.other == c.wrote == 0


def test_controls_still_pass():
    c = sweep_class("controls")
    print(c.summary("controls"))
    assert c.ok == c.tried, "\n\n".join(c.failures)


# -- the classes that are missing behaviour, not bad input ----------------------------------


def _stream_runs(db: Path) -> tuple[int, int]:
    """(options, train runs) of a library."""
    from optlib.library import OptionLibrary

    with OptionLibrary.open(db, readonly=True) as lib:
        return lib.count(), len(lib.runs(kind="train"))


@pytest.mark.parametrize("how", ["--db", "optlib --db", "OPTLIB_DB"])
def test_stream_grows_the_named_library_and_never_replaces_it(tmp_path, monkeypatch, capsys, how):
    from optlib.cli.main import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("OPTLIB_DB", raising=False)
    stream_file()(tmp_path)
    db = tmp_path / "mine.db"
    _init(db)
    options, runs = _stream_runs(db)
    argv = ["stream", "s.toml", "--out", "out", "--json"]
    if how == "--db":
        argv += ["--db", str(db)]
    elif how == "optlib --db":
        argv = ["--db", str(db), *argv]
    else:
        monkeypatch.setenv("OPTLIB_DB", str(db))
    assert main(argv) == 0, capsys.readouterr().err
    assert _stream_runs(db) == (options, runs + 1)  # grown in place: same options, one more run
    assert not (tmp_path / "out" / "seed-0.db").exists()
    # seed 1's library is the stream's own: a rerun replaces it, and only it
    assert main([*argv, "--seeds", "2"]) == 0
    assert main([*argv, "--seeds", "2"]) == 0
    assert _stream_runs(tmp_path / "out" / "seed-1.db")[1] == 1
    assert _stream_runs(db) == (options, runs + 3)


def test_stream_without_a_db_uses_its_own_library(tmp_path, monkeypatch, capsys):
    from optlib.cli.main import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("OPTLIB_DB", raising=False)
    stream_file()(tmp_path)
    assert main(["stream", "s.toml", "--json"]) == 0, capsys.readouterr().err
    assert (tmp_path / "runs" / "stream" / "tiny" / "seed-0.db").is_file()
    assert not (tmp_path / "optlib.db").exists()  # ./optlib.db is not grown unasked


def test_a_tuning_stream_runs_on_seeds_from_seed_start(tmp_path, monkeypatch, capsys):
    """--seed-start 100: the seeds a tuning run uses (100 and up), each on its own library;
    the same seed gives the same result as a run that reaches it from seed 99."""
    from optlib.cli.main import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("OPTLIB_DB", raising=False)
    stream_file()(tmp_path)
    argv = ["stream", "s.toml", "--json", "--seed-start", "100", "--out", "a"]
    assert main(argv) == 0, capsys.readouterr().err
    one = json.loads(capsys.readouterr().out)
    (row,) = one["results"][0]["tasks"]
    assert row["seed"] == 100 and (tmp_path / "a" / "seed-100.db").is_file()
    assert not (tmp_path / "a" / "seed-0.db").exists()
    argv = ["stream", "s.toml", "--json", "--seed-start", "99", "--seeds", "2", "--out", "b"]
    assert main(argv) == 0, capsys.readouterr().err
    two = json.loads(capsys.readouterr().out)
    assert [r["tasks"][0]["seed"] for r in two["results"]] == [99, 100]
    again = two["results"][1]["tasks"][0]
    assert (again["eval_success"], again["curve"]) == (row["eval_success"], row["curve"])


def test_shipped_streams_are_package_data(tmp_path, monkeypatch, capsys):
    from optlib.cli.main import main
    from optlib.streams.spec import STREAMS_DIR, packaged_streams, resolve_stream_file

    checkout = Path(__file__).resolve().parents[2]
    names = {"craftworld-stream", "craftworld-reuse-stream", "demo-stream", "kitchen-stream"}
    assert names <= set(packaged_streams())
    for link in (checkout / "experiments").glob("*-stream.toml"):  # one copy, linked
        assert link.is_symlink() and link.resolve().parent == STREAMS_DIR, link
    monkeypatch.chdir(tmp_path)  # outside the checkout: no experiments/ folder here
    assert resolve_stream_file("experiments/craftworld-stream.toml").parent == STREAMS_DIR
    assert resolve_stream_file("craftworld-stream").parent == STREAMS_DIR
    for arg in ("experiments/craftworld-stream.toml", "craftworld-stream"):
        # found and parsed: the refusal is about the library, not the stream file
        assert main(["stream", arg, "--db", str(tmp_path / "lib.db")]) == 2
        assert "lib.db does not exist (create it with `optlib init`)" in capsys.readouterr().err
    assert main(["stream", "elsewhere/craftworld-stream.toml"]) == 2
    assert "does not exist (shipped streams:" in capsys.readouterr().err


def test_index_fit_shows_progress_on_a_terminal(tmp_path):
    import fcntl
    import pty
    import struct
    import termios

    db = tmp_path / "lib.db"
    _init(db)
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "OPTLIB_QUIET")}
    master, slave = pty.openpty()
    # a terminal 100 columns wide (a fresh pty has none, and tqdm draws nothing in 0 columns)
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    argv = ["index", "fit", "--env", "craftworld", "--tasks", "40", "--epochs", "2"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "optlib.cli.main", *argv, "--eval-tasks", "5", "--db", str(db)],
        stdout=subprocess.DEVNULL,
        stderr=slave,
        env=env,
    )
    os.close(slave)
    seen = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        seen += chunk
    os.close(master)
    assert proc.wait(timeout=300) == 0, seen[-2000:]
    assert b"fit index craftworld" in seen and b"craftworld epochs" in seen


def test_bench_env_defaults_to_craftworld(capsys):
    from optlib.cli.main import main

    assert main(["bench", "env", "--steps", "100", "--sizes", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["env"] == "craftworld"


@pytest.mark.slow(seconds=47)
def test_demo_is_make_demo_in_one_command(tmp_path, monkeypatch, capsys):
    from optlib.cli.main import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("OPTLIB_DB", raising=False)
    assert main(["demo", "--json"]) == 0, capsys.readouterr().err
    doc = json.loads(capsys.readouterr().out)
    assert [r["task"] for r in doc["summary"]] == ["plank", "hammer", "bed"]
    assert [r["retrieval"] for r in doc["summary"]] == ["index"] * 3
    assert [r["learner"] for r in doc["summary"]] == ["rl"] * 3  # no imitation in the main job
    assert _stream_runs(tmp_path / "optlib.db")[0] >= 57  # initialised: every built-in option
    for png in ("transfer.png", "curves.png", "library.png", "report.md"):
        assert (tmp_path / "runs" / "demo" / png).is_file()
    # the whole loop (docs/streams.md, "The demo"): plank's base network, learnt by RL, annexed
    # as make_plank, whose lineage is that run; hammer and bed are offered it and use it
    plank, hammer, bed = doc["results"][0]["tasks"]
    assert plank["annex"]["status"] == "annexed", plank["annex"]
    assert "make_plank" in [o["name"] for o in plank["annex"]["options"]]
    for row in (hammer, bed):
        assert "make_plank" in row["annexed_offered"] and "make_plank" in row["options_used"]
        offered = set(row["annexed_offered"])
        assert row["baseline"]["options"] == [n for n in row["options"] if n not in offered]
    assert main(["lineage", "make_plank", "--db", "optlib.db"]) == 0
    assert f"run_id={plank['run']}" in (out := capsys.readouterr().out), out
    assert "learnt by rl (train run, 40000 steps)" in out


if __name__ == "__main__":
    if len(sys.argv) == 2 and sys.argv[1] in CLASSES:
        _child(sys.argv[1])
    else:
        for cls, counts in run_sweep().items():
            print(counts.summary(cls))
