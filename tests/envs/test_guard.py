"""A plugin family behind a guard (envs/guard.py): the corridor example, broken one way at a
time and installed into a temporary folder, meets the real CLI. Each mistake a plugin author
makes ends in one line naming the family and the mistake, with exit status 2: never a
traceback, never a silent fallback, and no library file left behind by a failed ``init``."""

from __future__ import annotations

import pytest

from tests.envs.test_plugins import EXAMPLE, _fake_install, _optlib

SOURCE = (EXAMPLE / "optlib_corridor.py").read_text()
PLAN_RETURN = "    return [steps]\n"


def _broken(old: str, new: str, count: int = 1) -> str:
    assert SOURCE.count(old) >= count, old
    return SOURCE.replace(old, new, count).replace('FAMILY = "corridor"', 'FAMILY = "bent"')


def _added(code: str) -> str:
    """The corridor with ``code`` (a hook) appended."""
    return _broken("import numpy as np\n", "import numpy as np\n") + "\n\n" + code + "\n"


STEP_RAISES = _broken(
    "        s.t += 1\n        terminated = self._goal()",
    "        s.t += 1\n        if s.t > 20:\n            raise RuntimeError('sensor lost')\n"
    "        terminated = self._goal()",
)
TRAIN = ["train", "--env", "bent", "--task", "open_door", "--options", "get_key", "--steps",
         "2000", "--no-store"]  # fmt: skip
STEP_LINE = "step() raised RuntimeError: sensor lost (bent_env.py, line"

CASES = {
    # the plugin's own code raises: the call and what it raised, not a traceback
    "make_env raises": (
        _broken("    return CorridorEnv(task, **kwargs)", "    raise RuntimeError('no display')"),
        ["init"],
        "make_env() raised RuntimeError: no display (bent_env.py, line",
    ),
    "option_specs raises": (
        _broken(
            "def option_specs() -> list[dict[str, Any]]:\n", "def option_specs():\n    {}['x']\n"
        ),
        ["init"],
        "option_specs() raised KeyError: 'x' (bent_env.py, line",
    ),
    # values that break the contract, found when the family loads
    "a goal descriptor whose size varies": (
        _broken(
            "    out = np.zeros(len(TASKS), dtype=np.float32)",
            "    out = np.zeros(len(TASKS) + TASKS.index(task), dtype=np.float32)",
        ),
        ["init"],
        "goal_descriptor() gives vectors of shapes",
    ),  # fmt: skip
    "an observation outside its space": (
        _broken(
            "        out = np.zeros(OBS_DIM, dtype=np.float32)",
            "        out = np.zeros(OBS_DIM + 1, dtype=np.float32)",
        ),
        ["init"],
        "reset() gives an observation of shape (9,), float32, outside its observation_space",
    ),  # fmt: skip
    "feature names of another size": (
        _broken('"has_key", "door_open"]', '"has_key"]'),
        ["init"],
        "obs_feature_names() has 7 values for an observation of 8",
    ),
    "a task name the store would refuse": (
        _broken('TASKS = ("get_key", "open_door")', 'TASKS = ("get_key", "open door")'),
        ["envs", "tasks", "--env", "bent"],
        "task_names() has the name 'open door', which breaks the name rule",
    ),
    "task names as one string": (
        _broken("    return list(TASKS)", "    return 'get_key'"),
        ["envs", "tasks", "--env", "bent"],
        "task_names() returned str, not a list",
    ),
    "a spec with no option behind it": (
        _broken(
            "        for name, opt in _OPTIONS.items()\n    ]",
            "        for name, opt in _OPTIONS.items()\n    ] + [{'name': 'phantom'}]",
        ),
        ["init"],
        "option 'phantom' is in only one of option_names() and option_specs()",
    ),  # fmt: skip
    "a family name with a space": (
        SOURCE.replace('FAMILY = "corridor"', 'FAMILY = "be nt"'),
        ["init"],
        "FAMILY 'be nt' is not an env name",
    ),
    "a spec field the store refuses": (
        _broken('"tags": ["pre-encoded", FAMILY],', '"tags": "pre-encoded",'),
        ["init"],
        "bent option 'get_key': tags must be",
    ),
    # found by the sweep of a plugin author's mistakes: before, each was a traceback, a hang
    # or a silently split library
    "a FAMILY commands fold to another name": (
        SOURCE.replace('FAMILY = "corridor"', 'FAMILY = "Bent"'),
        ["init"],
        "FAMILY 'Bent' is not written as commands read it: write 'bent'",
    ),
    "a goal descriptor holding NaN": (
        _broken("    out[TASKS.index(task)] = 1.0", "    out[TASKS.index(task)] = np.nan"),
        ["init"],
        "goal_descriptor('get_key') is not finite numbers",
    ),  # before: index fit looped for ever
    "the old gym step of 4 values": (
        _broken(
            "        return s.obs, float(terminated), terminated, truncated, {}",
            "        return s.obs, float(terminated), terminated, {}",
        ),
        ["init"],
        "step() returns 4 values, not gymnasium's 5",
    ),  # fmt: skip
    "a reset without seed": (
        _broken(
            "    def reset(self, *, seed: int | None = None, options: dict | None = None):\n"
            "        super().reset(seed=seed)",
            "    def reset(self):\n        super().reset()",
        ),
        ["init"],
        "reset() got an unexpected keyword argument 'seed'",
    ),
    "make_option giving no option": (
        _broken("        return _OPTIONS[name]", "        return None"),
        ["init"],
        "make_option('get_key') gives NoneType, not an Option",
    ),
    "a persistent mask of indices": (
        _broken(
            "    mask = np.zeros(OBS_DIM, dtype=bool)", "    mask = np.zeros(OBS_DIM, dtype=int)"
        ),
        ["init"],
        "persistent_features() has 8 values of int64 for an observation of 8 (a bool mask)",
    ),  # fmt: skip
    "feature names that are not names": (
        _broken(
            '    return [*(f"agent_at[{i}]" for i in range(LENGTH)), "has_key", "door_open"]',
            "    return list(range(OBS_DIM))",
        ),
        ["init"],
        "obs_feature_names() is not a list of names",
    ),  # fmt: skip
    "presets as a list": (
        _added("def agent_presets():\n    return ['default']"),
        ["init"],
        "agent_presets() is not a table of presets",
    ),
    "an index budget with a typo": (
        _added("def index_defaults():\n    return {'taskz': 60}"),
        ["init"],
        "index_defaults() has the unknown key 'taskz'",
    ),
    "an index recall outside (0, 1]": (
        _added("def index_defaults():\n    return {'target_recall': 7.0}"),
        ["init"],
        "index_defaults(): target_recall must be a recall in (0, 1], got 7.0",
    ),
    # a failure inside the plugin's env, in the middle of training (here, or in a worker)
    "an env step that raises mid-run": (STEP_RAISES, TRAIN, STEP_LINE),
    "an env step that raises in a worker process": (
        STEP_RAISES,
        [*TRAIN, "--seeds", "2", "--workers", "2"],
        STEP_LINE,
    ),
    "an observation that changes size mid-run": (
        _broken(
            "        return s.obs, float(terminated), terminated, truncated, {}",
            "        o = s.obs if s.t <= 20 else np.zeros(OBS_DIM + 1, dtype=np.float32)\n"
            "        return o, float(terminated), terminated, truncated, {}",
        ),
        TRAIN,
        "bent_env.CorridorEnv.step() gave an observation of shape (9,), not its "
        "observation_space's (8,)",
    ),  # before: a traceback from the collector's buffers
    # values checked where they are used
    "a plan naming an unknown option": (
        _broken(PLAN_RETURN, "    return [steps + ['fly_home']]\n"),
        ["envs", "plan", "--env", "bent", "--task", "open_door"],
        "plan('open_door', ...) names unknown option 'fly_home'",
    ),
    "a flat plan": (
        _broken(PLAN_RETURN, "    return steps\n"),
        ["envs", "plan", "--env", "bent", "--task", "open_door"],
        "as a plan, not a list of option names",
    ),
}


@pytest.mark.parametrize("case", CASES)
def test_a_plugin_mistake_is_one_line_and_exit_2(case, tmp_path):
    source, argv, expected = CASES[case]
    site = tmp_path / "site"
    name = "be nt" if "be nt" in source else "Bent" if '"Bent"' in source else "bent"
    _fake_install(site, "bent_env", source, name)
    if argv[0] == "train":  # a library to train from
        assert _optlib(site, tmp_path, "init").returncode == 0
    p = _optlib(site, tmp_path, *argv)
    assert p.returncode == 2, (p.stdout, p.stderr)
    (line,) = p.stderr.strip().splitlines()
    assert "Traceback" not in p.stderr and expected in line, line
    assert "bent" in line.lower() or "be nt" in line  # the family is named
    if argv[0] == "init":
        assert not (tmp_path / "lib.db").exists()  # a failed init leaves no library file


def test_a_plugin_may_not_take_the_name_of_an_optional_built_in(tmp_path, monkeypatch):
    from optlib.envs import catalog

    site = tmp_path / "site"
    _fake_install(site, "mg_env", SOURCE.replace('FAMILY = "corridor"', 'FAMILY = "minigrid"'),
                  "minigrid")  # fmt: skip
    monkeypatch.delitem(catalog.BUILTINS, "minigrid", raising=False)  # as if not installed
    monkeypatch.syspath_prepend(str(site))
    with pytest.raises(catalog.InvalidInputError, match="is the built-in one's"):
        catalog.family("minigrid")


def test_a_plugin_env_without_state_dict_is_refused_before_training(tmp_path):
    source = _broken("    def state_dict(self)", "    def _no_state_dict(self)")
    site = tmp_path / "site"
    _fake_install(site, "bent_env", source, "bent")
    assert _optlib(site, tmp_path, "init").returncode == 0
    argv = ["train", "--env", "bent", "--task", "open_door", "--options", "get_key", "--steps"]
    p = _optlib(site, tmp_path, *argv, "200000", "--out", "run")
    assert p.returncode == 2, p.stderr
    assert "cannot be checkpointed" in p.stderr and not (tmp_path / "run" / "seed0").exists()
    assert _optlib(site, tmp_path, *argv, "300", "--no-store").returncode == 0  # without --out
