"""KitchenEnv: gymnasium compliance, determinism, rewards, limits, bad input, rendering."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import optlib.envs  # noqa: F401  (registers the ids)
from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.envs.kitchen.env import KitchenEnv
from optlib.envs.kitchen.spec import ACT, N_OBJECTS, OBJ

TASK = "put_egg_on_countertop-v000"


def test_check_env_and_registration():
    # through gym.make so that the checker also renders in both modes (it needs a spec)
    made = gym.make("optlib/Kitchen-v0", task=TASK, render_mode="rgb_array")
    check_env(made.unwrapped)
    env = gym.make("optlib/Kitchen-v0", task="put_egg_on_plate-v000")
    obs, info = env.reset(seed=0)
    assert obs.shape == (680,) and obs.dtype == np.float32
    assert env.unwrapped.task.name == "put_egg_on_plate-v000"


def _rollout(env, seed, n=300):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = [obs]
    for a in rng.integers(0, 44, size=n):
        obs, r, term, trunc, info = env.step(a)
        trace.append(obs * 0 + obs)
        trace.append(np.array([r, term, trunc, info["action_ok"]], dtype=np.float32))
        if term or trunc:
            trace.append(env.reset()[0])
    return np.concatenate([np.ravel(t) for t in trace])


def test_deterministic_per_seed():
    a = _rollout(KitchenEnv(TASK), 7)
    b = _rollout(KitchenEnv(TASK), 7)
    c = _rollout(KitchenEnv(TASK), 8)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_fixed_layout_seed_keeps_the_kitchen():
    env = KitchenEnv(TASK, layout_seed=3)
    env.reset(seed=0)
    cells, key = env.layout.cells.copy(), env.world.key()
    env.reset(seed=1)
    assert (env.layout.cells == cells).all() and env.world.key() == key


def test_observation_rows_follow_visibility():
    env = KitchenEnv(TASK)
    env.reset(seed=2)
    for _ in range(30):
        m = env.state.obs.reshape(N_OBJECTS, 34)
        invisible = m[:, 8] == 0
        assert (m[invisible] == 0).all()
        assert (m[:, 9] <= m[:, 8]).all()
        env.step(2)  # RotateRight
    # absent objects (EggCracked before breaking) are never seen
    assert (env.state.obs.reshape(N_OBJECTS, 34)[OBJ["EggCracked"]] == 0).all()


def test_rewards_success_and_info():
    env = KitchenEnv(TASK)
    env.reset(seed=1)
    obs, r, term, trunc, info = env.step(ACT["PutCounterTop"])  # nothing held
    assert r == pytest.approx(-0.002) and not term
    assert info["action_ok"] is False and info["failure"] and info["success"] is False
    out = env.teleport("pickup_egg")
    assert out.duration == 1 and out.reward == pytest.approx(-0.002)
    out = env.teleport("puton_countertop")
    assert out.terminated and out.info["success"] and out.reward == pytest.approx(0.998)


def test_time_limit_truncates():
    env = KitchenEnv(TASK, max_steps=20)
    env.reset(seed=0)
    for t in range(20):
        _, _, term, trunc, _ = env.step(1)
        assert trunc == (t == 19) and not term


def test_failed_action_changes_nothing():
    env = KitchenEnv(TASK)
    env.reset(seed=4)
    key = env.world.key()
    for _ in range(3):
        _, _, _, _, info = env.step(ACT["LookUp"])
    pose = env.pose
    _, _, _, _, info = env.step(ACT["LookUp"])
    assert not info["action_ok"] and info["failure"] == "horizon limit" and env.pose == pose
    _, _, _, _, info = env.step(ACT["ToggleOffMicrowave"])
    assert not info["action_ok"] and env.world.key() == key and env.pose == pose


@pytest.mark.parametrize("bad", [-1, 44, 1000])
def test_action_out_of_range(bad):
    env = KitchenEnv(TASK)
    env.reset(seed=0)
    with pytest.raises(InvalidInputError, match="out of range"):
        env.step(bad)


def test_unknown_task_and_bad_kwargs():
    with pytest.raises(NotFoundError, match="unknown kitchen task 'put_egg_on_moon'"):
        KitchenEnv("put_egg_on_moon")
    with pytest.raises(NotFoundError, match=r"'pizza' \(77 tasks .*envs tasks --env kitchen"):
        KitchenEnv("pizza")  # no near name: where the list is
    with pytest.raises(InvalidInputError):
        KitchenEnv(TASK, render_mode="human")
    with pytest.raises(InvalidInputError):
        KitchenEnv(TASK, max_steps=0)
    with pytest.raises(InvalidInputError, match="layout_seed"):
        KitchenEnv(TASK, layout_seed=-1)
    with pytest.raises(InvalidInputError, match="reset"):
        KitchenEnv(TASK).step(0)


def test_snapshot_restore_and_relocate():
    env = KitchenEnv(TASK)
    env.reset(seed=5)
    env.teleport("pickup_egg")
    snap = env.snapshot()
    obs = env.state.obs
    env.teleport("puton_countertop")
    env.restore(snap)
    assert np.array_equal(env.state.obs, obs) and env.world.held == OBJ["Egg"]
    key = env.world.key()
    env.relocate_agent(np.random.default_rng(0))
    assert env.world.key() == key


def test_render_text_and_rgb():
    env = KitchenEnv(TASK, render_mode="ansi")
    env.reset(seed=0)
    text = env.render()
    assert "agent (" in text and "Egg" in text
    env = KitchenEnv(TASK, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.std() > 0


def test_closed_microwave_shows_but_keeps_its_contents():
    env = KitchenEnv("serve_microwaved_egg_on_table_countertop-v000")
    env.reset(seed=0)
    for o in ("break_egg", "pickup_eggcracked", "puton_microwave"):
        env.teleport(o)
    ec = OBJ["EggCracked"]
    env.step(ACT["CloseMicrowave"])
    row = env.state.obs.reshape(N_OBJECTS, 34)[ec]
    assert row[8] == 1 and row[9] == 0 and row[1] == 0  # visible, out of reach, raw
    _, _, _, _, info = env.step(ACT["PickupEggCracked"])
    assert not info["action_ok"] and "closed Microwave" in info["failure"]
    env.step(ACT["ToggleOnMicrowave"])
    assert env.state.obs.reshape(N_OBJECTS, 34)[ec, 1] == 1  # cooked, and one can see it
