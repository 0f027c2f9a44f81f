"""Every registered optlib env passes gymnasium's env checker and is deterministic by seed."""

from __future__ import annotations

import importlib

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from optlib.envs.registration import REGISTERED_IDS


def _make(env_id: str) -> gym.Env:
    # a broken entry point is a failure, never a skip
    importlib.import_module(gym.spec(env_id).entry_point.split(":")[0])
    return gym.make(env_id)


@pytest.mark.parametrize("env_id", REGISTERED_IDS)
def test_passes_env_checker(env_id):
    env = _make(env_id)
    check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", REGISTERED_IDS)
def test_same_seed_same_episode(env_id):
    runs = []
    for _ in range(2):
        env = _make(env_id)
        obs, _ = env.reset(seed=123)
        env.action_space.seed(5)
        trace = [np.asarray(obs).tobytes()]
        for _ in range(50):
            obs, r, term, trunc, _ = env.step(env.action_space.sample())
            trace.append((np.asarray(obs).tobytes(), float(r), term, trunc))
            if term or trunc:
                obs, _ = env.reset()
                trace.append(np.asarray(obs).tobytes())
        runs.append(trace)
    assert runs[0] == runs[1]


SECTIONS = ("## Action Space", "## Observation Space", "## Rewards", "## Starting State",
            "## Episode End")  # fmt: skip


def _entry(point: str) -> type:
    module, name = point.split(":")
    return getattr(importlib.import_module(module), name)


@pytest.mark.parametrize("env_id", REGISTERED_IDS)
def test_every_env_class_documents_its_spaces_rewards_and_episodes(env_id):
    """Gymnasium's docstring sections on each registered env, its vector env and the SMDP
    layer over them (before: the vector envs and SMDPEnv had none or some)."""
    from optlib.envs.smdp import SMDPEnv

    spec = gym.spec(env_id)
    for cls in (_entry(spec.entry_point), _entry(spec.vector_entry_point), SMDPEnv):
        missing = [s for s in SECTIONS if s not in (cls.__doc__ or "")]
        assert not missing, (cls.__name__, missing)
