"""The minigrid family's env: the contract, gymnasium's and SB3's env checks on every level, the
view equal to minigrid's own, same seed same result, snapshots and checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("minigrid")

from optlib.core.errors import InvalidInputError, NotFoundError  # noqa: E402
from optlib.envs.catalog import families, family  # noqa: E402
from optlib.envs.contract import check_family  # noqa: E402
from optlib.envs.minigrid import api  # noqa: E402
from optlib.envs.minigrid.env import OBS_DIM, BabyAIEnv  # noqa: E402


def _walk(env: BabyAIEnv, seed: int, n: int) -> list[np.ndarray]:
    """Observations of ``n`` random steps (a reset at each episode's end)."""
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs]
    for _ in range(n):
        obs, _, term, trunc, _ = env.step(int(rng.choice([0, 1, 2, 2, 2, 3, 4, 5])))
        out.append(obs)
        if term or trunc:
            out.append(env.reset()[0])
    return out


def test_the_family_fulfils_the_contract():
    assert "minigrid" in families() and families()[:2] == ["craftworld", "kitchen"]
    fam = family("minigrid")
    check_family(fam, "'minigrid'")
    assert fam is api and len(api.task_names()) == 8 and len(api.option_names()) == 67
    specs = api.option_specs()
    assert [s["name"] for s in specs] == api.option_names()
    json.dumps(specs)  # library rows: JSON fields
    assert len(api.obs_feature_names()) == OBS_DIM == api.OBS_DIM
    assert api.persistent_features().shape == (OBS_DIM,)
    goals = np.stack([api.goal_descriptor(t) for t in api.task_names()])
    assert goals.shape == (8, api.GOAL_DIM) and len({g.tobytes() for g in goals}) == 8
    with pytest.raises(NotFoundError):
        api.make_env("BossLevel")
    with pytest.raises(NotFoundError):
        api.make_option("fly")


@pytest.mark.parametrize("task", api.task_names())
def test_gymnasiums_check_on_every_level(task):
    from gymnasium.utils.env_checker import check_env

    check_env(BabyAIEnv(task), skip_render_check=True)


@pytest.mark.parametrize("task", api.task_names())
def test_sb3s_check_on_every_level(task):
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    sb3.check_env(BabyAIEnv(task), warn=True)


@pytest.mark.parametrize("task", ["PutNextLocal", "BlockedUnlockPickup", "KeyCorridorS3R1"])
def test_the_view_is_minigrids_own(task):
    env = BabyAIEnv(task)
    level = env.level
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(120):
        ref = type(level).gen_obs(level)  # the level's own drawing (switched off on it)
        assert np.array_equal(env.view(), ref["image"])
        _, _, term, trunc, _ = env.step(int(rng.choice([0, 1, 2, 2, 2, 3, 4, 5])))
        if term or trunc:
            env.reset()


def test_same_seed_same_result_and_the_docs_sections():
    a, b = _walk(BabyAIEnv("UnlockPickup"), 5, 60), _walk(BabyAIEnv("UnlockPickup"), 5, 60)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    c = _walk(BabyAIEnv("UnlockPickup"), 6, 0)
    assert not np.array_equal(a[0], c[0])
    for section in ("Action Space", "Observation Space", "Rewards", "Starting State"):
        assert f"## {section}" in BabyAIEnv.__doc__
    assert "## Episode End" in BabyAIEnv.__doc__


def test_snapshot_restore_and_checkpoint_state():
    env = BabyAIEnv("BlockedUnlockPickup")
    env.reset(seed=1)
    for name in api.plan("BlockedUnlockPickup", env)[0][:2]:  # move the ball off the door
        env.teleport(api.make_option(name))
    snap, obs, t = env.snapshot(), env.state.obs, env.t
    env.teleport(api.make_option(api.plan("BlockedUnlockPickup", env)[0][0]))
    assert env.t > t
    assert np.array_equal(env.restore(snap), obs) and env.t == t
    state = json.loads(json.dumps(env.state_dict()))  # plain data
    other = BabyAIEnv("BlockedUnlockPickup")
    assert np.array_equal(other.load_state_dict(state), obs) and other.t == t
    assert other.pose == env.pose and other.level.carrying is None
    env.relocate_agent(np.random.default_rng(0))
    assert env.level.grid.get(*env.pose[:2]) is None
    with pytest.raises(InvalidInputError):
        BabyAIEnv("GoToObj").load_state_dict(state)


def test_bad_input_is_refused():
    env = BabyAIEnv("GoToObj")
    with pytest.raises(InvalidInputError):
        env.step(0)  # before reset
    env.reset(seed=0)
    for bad in (7, -1, "x"):
        with pytest.raises(InvalidInputError):
            env.step(bad)
    with pytest.raises(InvalidInputError):
        BabyAIEnv("GoToObj", max_steps=0)


def test_the_state_descriptor_names_the_key_the_instance_needs():
    """The descriptor of a level's first world holds the colour of the key the planner picks up
    (the test's oracle) and of the locked door, and the mission's object as a (type, colour)
    pair; what the agent carries shows after a pick-up."""
    n = len(api.OBJ_TYPES) + 1  # key, ball, box, door: the present block
    env = api.make_env("UnlockLocal")
    seen = set()
    for seed in range(6):
        env.reset(seed=seed)
        d = api.state_descriptor(env.unwrapped.state)
        assert d.shape == (api.STATE_DIM,) == (118,) and d.dtype == np.float32
        (plan, *_) = api.plan("UnlockLocal", env.unwrapped.state)
        key = next(o for o in plan if o.startswith("pick_up_") and o.endswith("_key"))
        colour = key.removeprefix("pick_up_").removesuffix("_key")
        c = api.COLORS.index(colour)
        assert d[c] == 1.0  # a key of that colour on the grid
        assert d[n * api.N_COLORS + c] == 1.0  # and the locked door of that colour
        assert d[n * api.N_COLORS : (n + 1) * api.N_COLORS].sum() == 1.0
        assert d[(n + 1) * api.N_COLORS : (n + 4) * api.N_COLORS].sum() == 0.0  # nothing carried
        # the mission ("open the door": no colour) as one (type, colour) pair, "any" colour
        mission = d[(n + 4) * api.N_COLORS :].reshape(2, len(api.DESC_TYPES) + 1, api.N_COLORS + 1)
        assert mission[0, api.DESC_TYPES.index("door"), api.N_COLORS] == 1.0
        assert mission.sum() == 1.0  # no second object
        seen.add(colour)
        out = env.unwrapped.teleport(api.make_option(key))
        assert not out.terminated
        held = api.state_descriptor(env.unwrapped.state)
        assert held[(n + 1) * api.N_COLORS + c] == 1.0  # the key is carried...
        assert held[c] == 0.0  # ...and no longer on the grid
    assert len(seen) >= 2  # the colour varies, so the query needs the descriptor
    env = api.make_env("PutNextLocal")  # "put the <colour> <type> next to the <colour> <type>"
    env.reset(seed=0)
    instrs = env.unwrapped.level.instrs
    mission = api.state_descriptor(env.unwrapped.state)[(n + 4) * api.N_COLORS :]
    mission = mission.reshape(2, len(api.DESC_TYPES) + 1, api.N_COLORS + 1)
    for k, desc in enumerate((instrs.desc_move, instrs.desc_fixed)):
        t, c = api.DESC_TYPES.index(desc.type), api.COLORS.index(desc.color)
        assert mission[k, t, c] == 1.0 and mission[k].sum() == 1.0
