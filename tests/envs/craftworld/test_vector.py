"""CraftWorldVectorEnv: the same transitions as the single env, autoreset modes, bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from optlib.core.errors import InvalidInputError
from optlib.envs.craftworld import api
from optlib.envs.craftworld.vector import CraftWorldVectorEnv


def _singles(task, n, seed):
    envs = [api.make_env(task) for _ in range(n)]
    return envs, np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])


def _compare(task, n, seed, steps, choose):
    """Step vector and singles with the same actions (NEXT_STEP autoreset on both sides)."""
    vec = CraftWorldVectorEnv(n, task=task)
    vobs, _ = vec.reset(seed=seed)
    singles, sobs = _singles(task, n, seed)
    assert (vobs == sobs).all()
    done = [False] * n
    ends = wins = 0
    for _ in range(steps):
        actions = np.array([choose(e) for e in singles])
        vobs, vr, vterm, vtrunc, vinfo = vec.step(actions)
        for i, env in enumerate(singles):
            if done[i]:
                obs, _ = env.reset()
                r, term, trunc = 0.0, False, False
            else:
                obs, r, term, trunc, info = env.step(int(actions[i]))
                assert vinfo["goal_reached"][i] == info["goal_reached"]
                picked = -1 if info["picked"] is None else env.book.index[info["picked"]]
                assert vinfo["picked"][i] == picked
            assert (obs == vobs[i]).all()
            assert (r, term, trunc) == (vr[i], vterm[i], vtrunc[i])
            done[i] = term or trunc
            ends += done[i]
            wins += term
    return ends, wins


def test_same_transitions_as_single_envs_under_random_actions():
    rng = np.random.default_rng(0)
    ends, _ = _compare("bridge", 6, 10, 250, lambda env: int(rng.integers(5)))
    assert ends >= 6  # every world went through an autoreset


def test_same_transitions_when_options_craft_and_use_tools():
    """Actions from the planner's options: crafting, bridges over water, axes on stone."""
    for task in ("sword", "goldbar"):
        plans = {}

        def choose(env, plans=plans, task=task):
            key = id(env)
            state = env.state
            if key not in plans or plans[key][0] is not state or not plans[key][1]:
                seq = api.plan(task, state)
                plans[key] = [state, [api.make_option(n) for n in (seq[0] if seq else [])]]
            opts = plans[key][1]
            while opts and not opts[0].can_start(state):
                opts.pop(0)
            if not opts:
                return 0
            a = opts[0].policy(state)
            if a == 4 and opts[0].kind == state.grid[state.faced()] - 1:
                opts.pop(0)
            return a

        _, wins = _compare(task, 4, 20, 150, choose)
        assert wins >= 4  # the goal was made in every world


def test_spaces_and_metadata():
    vec = CraftWorldVectorEnv(3, task="plank")
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert vec.observation_space.shape == (3, 2091) and vec.single_action_space.n == 5
    obs, info = vec.reset(seed=0)
    assert obs.dtype == np.uint8 and vec.observation_space.contains(obs)
    assert set(info) >= {"goal_reached", "picked", "t"}


def test_make_vec_uses_the_vector_entry_point():
    vec = gym.make_vec("optlib/CraftWorld-v0", num_envs=2, task="bridge")
    assert isinstance(vec.unwrapped, CraftWorldVectorEnv) and vec.num_envs == 2
    obs, _ = vec.reset(seed=1)
    assert obs.shape == (2, 2091)


def test_same_step_autoreset_returns_final_obs():
    vec = CraftWorldVectorEnv(2, task="plank", max_steps=3, autoreset_mode="same_step")
    assert vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    vec.reset(seed=0)
    for _ in range(2):
        _, _, _, trunc, info = vec.step(np.array([0, 1]))
        assert not trunc.any() and "final_obs" not in info
    obs, _, _, trunc, info = vec.step(np.array([0, 1]))
    assert trunc.all() and info["_final_obs"].all() and info["_final_info"].all()
    assert (info["final_info"]["t"] == 3).all() and (info["t"] == 0).all()  # already reset
    assert not (obs[0] == info["final_obs"][0]).all()


def test_bad_input():
    with pytest.raises(InvalidInputError, match="num_envs"):
        CraftWorldVectorEnv(0)
    with pytest.raises(InvalidInputError, match="autoreset_mode"):
        CraftWorldVectorEnv(2, autoreset_mode="sometimes")
    vec = CraftWorldVectorEnv(2, task="plank")
    with pytest.raises(InvalidInputError, match="before reset"):
        vec.step(np.array([0, 0]))
    vec.reset(seed=0)
    with pytest.raises(InvalidInputError, match="out of range"):
        vec.step(np.array([0, 7]))
    with pytest.raises(InvalidInputError, match="2 integers"):
        vec.step(np.array([0, 1, 2]))
    with pytest.raises(InvalidInputError, match="2 integers"):
        vec.step(np.array([0.5, 1.0]))
    with pytest.raises(InvalidInputError, match="2 seeds"):
        vec.reset(seed=[1, 2, 3])


def test_same_step_transitions_match_single_envs():
    n, seed = 4, 30
    vec = CraftWorldVectorEnv(n, task="plank", max_steps=20, autoreset_mode="same_step")
    vobs, _ = vec.reset(seed=seed)
    singles = [api.make_env("plank", max_steps=20) for _ in range(n)]
    sobs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)])
    assert (vobs == sobs).all()
    rng = np.random.default_rng(1)
    for _ in range(70):
        actions = rng.integers(0, 5, n)
        vobs, vr, vterm, vtrunc, info = vec.step(actions)
        for i, env in enumerate(singles):
            obs, r, term, trunc, _ = env.step(int(actions[i]))
            assert (r, term, trunc) == (vr[i], vterm[i], vtrunc[i])
            if term or trunc:
                assert (info["final_obs"][i] == obs).all()
                obs, _ = env.reset()
            assert (obs == vobs[i]).all()


@pytest.mark.parametrize("mode", ["ansi", "rgb_array"])
def test_render_matches_the_single_envs(mode):
    """Each world renders as the single env with the same seed renders, also after steps that
    pick things up (inventory) and move the agent."""
    n, seed = 3, 11
    vec = CraftWorldVectorEnv(n, task="plank", render_mode=mode)
    vec.reset(seed=seed)
    singles = [api.make_env("plank", render_mode=mode) for _ in range(n)]
    for i, e in enumerate(singles):
        e.reset(seed=seed + i)
    rng = np.random.default_rng(0)
    for _ in range(30):
        frames = vec.render()
        for i, e in enumerate(singles):
            assert np.array_equal(np.asarray(frames[i]), np.asarray(e.render()))
            w = vec.world(i)
            assert np.array_equal(w.obs, e.unwrapped.state.obs)  # a faithful copy
        actions = rng.integers(0, 5, size=n)
        _, _, term, trunc, _ = vec.step(actions)
        for i, e in enumerate(singles):
            e.step(int(actions[i]))
        if (term | trunc).any():
            break
    assert CraftWorldVectorEnv(2).render() is None
    with pytest.raises(InvalidInputError, match="render_mode"):
        CraftWorldVectorEnv(2, render_mode="human")
