"""Env families as plugins: examples/corridor installed into a temporary folder is discovered
through its entry point and goes through the whole loop in the real CLI (a subprocess with that
folder on PYTHONPATH); a plugin that breaks the contract is refused with one line."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "corridor"


def _optlib(site: Path, cwd: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site), "OPTLIB_QUIET": "1", "OPTLIB_DB": "lib.db"}
    code = "import sys; from optlib.cli.main import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _json(p: subprocess.CompletedProcess) -> dict:
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


@pytest.fixture(scope="module")
def corridor_site(tmp_path_factory) -> Path:
    """examples/corridor pip-installed (its own pyproject.toml) into a fresh folder."""
    tmp = tmp_path_factory.mktemp("corridor")
    src = tmp / "src"
    shutil.copytree(EXAMPLE, src)  # the build leaves build/ and *.egg-info beside the source
    site = tmp / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation"]
        + ["--target", str(site), str(src)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    assert (site / "optlib_corridor.py").is_file()
    return site


@pytest.fixture
def corridor(corridor_site, monkeypatch):
    """The installed corridor on this process's path (for in-process checks)."""
    monkeypatch.syspath_prepend(str(corridor_site))
    yield corridor_site
    sys.modules.pop("optlib_corridor", None)


def test_the_example_env_passes_gymnasiums_check(corridor):
    import optlib_corridor as c
    from gymnasium.utils.env_checker import check_env

    for task in c.task_names():
        check_env(c.make_env(task), skip_render_check=True)
    doc = c.CorridorEnv.__doc__
    for section in ("Action Space", "Observation Space", "Rewards", "Starting State"):
        assert f"## {section}" in doc
    assert "## Episode End" in doc


def test_the_plugin_is_discovered_and_checked(corridor):
    from optlib.envs.catalog import families, family

    assert families()[:2] == ["craftworld", "kitchen"]
    assert "corridor" in families()
    api = family("corridor")
    assert api.FAMILY == "corridor" and api.option_names() == ["get_key", "open_door"]
    env = api.make_env("open_door")
    env.reset(seed=0)
    assert api.plan("open_door", env) == [["get_key", "open_door"]]


@pytest.mark.slow(seconds=38)
def test_the_whole_loop_runs_on_the_plugin_family(corridor_site, tmp_path):
    run = lambda *a: _optlib(corridor_site, tmp_path, *a)  # noqa: E731
    for cmd in (["train", "--help"], ["index", "fit", "--help"], ["ls", "--help"]):
        assert "corridor" in run(*cmd).stdout or cmd == ["ls", "--help"]
    init = _json(run("init", "--json"))
    assert init["options_by_env"]["corridor"] == 2
    rows = _json(run("ls", "--env", "corridor", "--json"))
    assert sorted(r["ref"] for r in rows) == ["get_key@1", "open_door@1"]
    fit = _json(run("index", "fit", "--env", "corridor", "--tasks", "100", "--epochs", "3",
                    "--eval-tasks", "10", "--json"))  # fmt: skip
    assert fit["index"] == "corridor" and fit["val"]["recall"] >= 0.9
    got = _json(run("retrieve", "--env", "corridor", "--task", "open_door", "--json"))
    assert {o["name"] for o in got["retrieved"]} == {"get_key", "open_door"}
    # open_door missing: the base network has to learn it (20k steps are plenty in a corridor)
    train = _json(run("train", "--env", "corridor", "--task", "open_door", "--options",
                      "get_key", "--base", "--steps", "20000", "--json"))  # fmt: skip
    seed = train["seeds"][0]
    assert seed["eval_success_rate"] >= 0.9, seed
    rid = str(seed["run_id"])
    # What it learnt is what the pre-encoded open_door does: annex refuses the near-duplicate,
    # and --force adds it as open_door's next version.
    dup = run("annex", rid, "--worlds", "10")
    assert dup.returncode == 2 and "near-duplicate" in dup.stderr and "open_door@1" in dup.stderr
    assert len(dup.stderr.strip().splitlines()) == 1
    rep = _json(run("annex", rid, "--worlds", "10", "--force", "--json"))
    (opt,) = rep["options"]
    assert opt["ref"] == "open_door@2" and opt["effect"] == "door_open 0->1"
    assert opt["success_training_starts"] >= 0.9
    rows = _json(run("ls", "--env", "corridor", "--json"))
    assert {r["ref"]: r["kind"] for r in rows}["open_door@2"] == "neural"


def _fake_install(site: Path, module: str, source: str, name: str) -> None:
    """A package's installed traces without pip: the module and its dist-info."""
    site.mkdir(parents=True, exist_ok=True)
    (site / f"{module}.py").write_text(source)
    info = site / f"{module}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[optlib.envs]\n{name} = {module}\n")


def test_a_plugin_that_breaks_the_contract_is_refused(corridor_site, tmp_path):
    src = (corridor_site / "optlib_corridor.py").read_text()
    broken = src.replace('FAMILY = "corridor"', 'FAMILY = "broken"').replace(
        "def make_env(", "def _not_make_env("
    )
    site = tmp_path / "site"
    _fake_install(site, "broken_env", broken, "broken")
    for args in (["init"], ["index", "fit", "--env", "broken"], ["train", "--env", "broken",
                 "--task", "open_door", "--options", "get_key"]):  # fmt: skip
        if args != ["init"]:  # the failed init left no file: one made without the plugin
            assert _optlib(tmp_path / "nothing", tmp_path, "init").returncode == 0
        p = _optlib(site, tmp_path, *args)
        assert p.returncode == 2, (args, p.stderr)
        (line,) = p.stderr.strip().splitlines()
        assert "broken" in line and "make_env" in line, line


def test_a_plugin_that_cannot_be_imported_is_refused(tmp_path):
    site = tmp_path / "site"
    _fake_install(site, "bad_import", "import no_such_module_here\n", "badimport")
    p = _optlib(site, tmp_path, "index", "fit", "--help")
    assert p.returncode == 0 and "badimport" in p.stdout  # listing names loads nothing
    p = _optlib(site, tmp_path, "init")
    assert p.returncode == 2
    (line,) = p.stderr.strip().splitlines()
    assert "badimport" in line and "no_such_module_here" in line


def test_a_name_taken_twice_is_refused(tmp_path):
    site = tmp_path / "site"
    _fake_install(site, "other_craft", "FAMILY = 'craftworld'\n", "craftworld")
    p = _optlib(site, tmp_path, "init")
    assert p.returncode == 2
    assert "already built-in" in p.stderr


def test_the_docs_page_shows_the_example_as_it_is():
    page = (ROOT / "docs" / "envs" / "plugins.md").read_text()
    for name, lang in (("pyproject.toml", "toml"), ("optlib_corridor.py", "python")):
        block = page.split(f"`examples/corridor/{name}`:\n\n```{lang}\n", 1)[1].split("\n```", 1)[0]
        assert block == (EXAMPLE / name).read_text().rstrip(), name


def test_the_envs_commands_take_the_plugin(corridor, capsys):
    from optlib.cli.main import main

    assert main(["envs", "tasks", "--env", "corridor", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out == {"env": "corridor", "gym_id": None, "tasks": ["get_key", "open_door"]}
    assert main(["envs", "plan", "--env", "corridor", "--task", "open_door", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["plans"] == [["get_key", "open_door"]]
    assert main(["envs", "options", "--env", "corridor", "--json"]) == 0
    assert [r["name"] for r in json.loads(capsys.readouterr().out)] == ["get_key", "open_door"]
    # optional hooks the corridor lacks: one line each, exit 2
    for argv in (["envs", "render", "--env", "corridor", "--task", "open_door"],
                 ["bench", "env", "--env", "corridor", "--sizes", "4"]):  # fmt: skip
        assert main(argv) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert "corridor env family has no" in line
    # without a bench hook, `bench env` times the single env
    assert main(["bench", "env", "--env", "corridor", "--steps", "500", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task"] == "get_key" and out["single"]["steps"] == 500 and out["batched"] == []


def test_the_protocol_and_the_check_agree():
    from optlib.envs.catalog import family
    from optlib.envs.contract import REQUIRED, EnvFamily

    members = {n for n in vars(EnvFamily) if not n.startswith("_")}
    assert members | set(EnvFamily.__annotations__) == set(REQUIRED)
    for name in ("craftworld", "kitchen"):
        assert isinstance(family(name), EnvFamily)


STREAM = """name = "corridor-stream"
env = "corridor"
remove = ["open_door"]

[defaults]
steps = 20000
eval_episodes = 30
# no random relocation after options: with it, the base network's segments also start before
# the key is fetched and annex packages a "door_open 0->1" that succeeds from 20 % of its
# starts on an AVX2 CPU (refused at the 50 % gate); without it, "has_key=1 and door_open=0"
# from 97 %
relocate_after_option = false

[index]                 # the stream retrieves through the index (the default), fitted first
tasks = 100
epochs = 3
eval_tasks = 10

[[task]]
task = "open_door"

[[task]]
task = "get_key"
"""


@pytest.mark.slow(seconds=11)
def test_a_stream_runs_on_the_plugin_family_from_python(corridor_site, tmp_path):
    """optlib.run_stream: open_door is left out of the stream's library, so the base network's
    open_door is annexed (no near-duplicate) and offered to the next task."""
    (tmp_path / "corridor-stream.toml").write_text(STREAM)
    code = (
        "import json, optlib; "
        "out = optlib.run_stream('corridor-stream.toml', out='out'); "
        "print(json.dumps([out['summary'], out['results'][0]['tasks'][1]['options']], default=str))"
    )
    env = {**os.environ, "PYTHONPATH": str(corridor_site), "OPTLIB_QUIET": "1"}
    p = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    (first, second), offered = json.loads(p.stdout.strip().splitlines()[-1])
    assert first["task"] == "open_door" and first["annexed"] == 1
    # offered to get_key; its learnt initiation (has_key=1, door_open=0) never holds there, so
    # the agent cannot use it in that task
    assert "make_door_open" in offered and second["task"] == "get_key"


def test_the_docs_page_names_every_optional_hook():
    from optlib.envs.contract import OPTIONAL

    page = (ROOT / "docs" / "envs" / "plugins.md").read_text()
    assert [hook for hook in OPTIONAL if f"`{hook}" not in page] == []
