"""Self-imitation of the base network: the replay's returns and what one step of it does."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optlib.adaptation.agent import AugmentedAgent
from optlib.adaptation.config import for_env
from optlib.adaptation.config import preset as preset_overrides
from optlib.adaptation.sil import SelfImitationBuffer
from optlib.adaptation.trainer import Trainer
from optlib.core.errors import InvalidInputError

D, A = 6, 5


def _obs(k: int) -> np.ndarray:
    o = np.zeros(D, dtype=np.float32)
    o[k] = 1.0
    return o


def test_returns_follow_the_smdp_discounts_and_only_base_decisions_are_kept():
    buf = SelfImitationBuffer(2, D, A, capacity=8, seed=0)
    # env 0: an option (reward 0.2, 3 steps), then the base twice, the second finishes (1.0)
    buf.record(0, _obs(0), -1, None, 0.2, 0.99**3)
    buf.record(0, _obs(1), 3, None, 0.0, 0.99)
    mask = np.array([True, True, False, True, True])
    buf.record(0, _obs(2), 4, mask, 1.0, 0.99)
    buf.end_episode(0, terminated=True)
    assert buf.size == 2
    np.testing.assert_allclose(buf.returns[:2], [0.99 * 1.0, 1.0], rtol=1e-6)
    assert buf.actions[:2].tolist() == [3, 4]
    assert buf.masks[1].tolist() == mask.tolist() and buf.masks[0].all()
    np.testing.assert_array_equal(buf.obs[1], _obs(2))


def test_a_truncated_episode_is_dropped_and_envs_keep_their_own_episodes():
    buf = SelfImitationBuffer(2, D, A, capacity=8, seed=0)
    buf.record(0, _obs(0), 1, None, 0.0, 0.99)
    buf.record(1, _obs(1), 2, None, 0.5, 0.99)
    buf.end_episode(0, terminated=False)
    assert buf.size == 0
    buf.end_episode(1, terminated=True)
    assert buf.size == 1 and buf.actions[0] == 2 and buf.returns[0] == pytest.approx(0.5)


def test_the_ring_keeps_the_newest_and_sampling_is_seeded():
    buf = SelfImitationBuffer(1, D, A, capacity=3, seed=7)
    for k in range(5):
        buf.record(0, _obs(k), k % A, None, float(k), 0.99)
        buf.end_episode(0, terminated=True)
    assert buf.size == 3
    assert sorted(buf.returns.tolist()) == [2.0, 3.0, 4.0]
    again = SelfImitationBuffer(1, D, A, capacity=3, seed=7)
    for k in range(5):
        again.record(0, _obs(k), k % A, None, float(k), 0.99)
        again.end_episode(0, terminated=True)
    for x, y in zip(buf.sample(16), again.sample(16), strict=True):
        np.testing.assert_array_equal(x, y)
    assert SelfImitationBuffer(1, D, A, capacity=3, seed=7).sample(4) is None


def test_a_checkpoint_keeps_zero_one_observations_as_bits_and_others_as_they_are():
    for values, stored in ((np.eye(D)[[0, 3, 5]], "obs_bits"), (np.full((3, D), 0.5), "obs")):
        buf = SelfImitationBuffer(1, D, A, capacity=4, seed=0)
        for row in values:
            buf.record(0, row.astype(np.float32), 1, None, 1.0, 0.99)
        buf.end_episode(0, terminated=True)
        state = buf.state_dict()
        other = ({"obs", "obs_bits"} - {stored}).pop()
        assert stored in state and other not in state
        back = SelfImitationBuffer(1, D, A, capacity=4, seed=0)
        back.load_state_dict(state)
        np.testing.assert_array_equal(back.obs, buf.obs)
        assert back.obs.dtype == np.float16


def _agent(**kw) -> AugmentedAgent:
    torch.manual_seed(0)
    cfg = for_env("craftworld", options=["get_wood"], base_sil=True, sil_batch=8, **kw)
    return AugmentedAgent(cfg, D, A)


def _replay(ret: float) -> SelfImitationBuffer:
    buf = SelfImitationBuffer(1, D, A, capacity=4, seed=0)
    buf.record(0, _obs(1), 4, None, ret, 0.99)
    buf.end_episode(0, terminated=True)
    return buf


def _p_use(agent: AugmentedAgent) -> float:
    with torch.no_grad():
        return float(torch.softmax(agent.base_actor(torch.from_numpy(_obs(1)[None])), -1)[0, 4])


@pytest.mark.parametrize("rule", ["shaping", "true"])
def test_a_better_than_expected_return_is_imitated(rule):
    agent = _agent(base_reward=rule)
    before = _p_use(agent)
    stats = agent.sil_update(_replay(5.0))
    assert stats["sil_active"] == 1.0
    assert _p_use(agent) > before


def test_a_worse_than_expected_return_changes_nothing():
    agent = _agent(base_reward="true")
    with torch.no_grad():  # make the base critic expect far more than the replayed return
        agent.base_critic.net[-1].bias.fill_(10.0)
    params = [p.detach().clone() for p in agent.base_actor.parameters()]
    stats = agent.sil_update(_replay(0.5))
    assert stats["sil_active"] == 0.0
    for p, q in zip(params, agent.base_actor.parameters(), strict=True):
        assert torch.equal(p, q)


def test_sil_refuses_what_it_cannot_serve():
    with pytest.raises(InvalidInputError, match="base_sil"):
        for_env("craftworld", base_sil=True, base_reward="thesis")
    # the default agent has it on: the one line says so and what to do instead
    default = preset_overrides("default", "craftworld")
    assert default["sil.enabled"] is True
    with pytest.raises(InvalidInputError, match="on in the default agent") as e:
        for_env("craftworld", **{**default, "base_reward": "thesis"})
    assert "--set base_sil=false" in str(e.value) and "--preset thesis" in str(e.value)
    for_env("craftworld", **{**default, "base_reward": "thesis", "base_sil": False})  # both
    for_env("craftworld", **{**preset_overrides("thesis", "craftworld"), "base_reward": "thesis"})
    flat = for_env("craftworld", options=[], base_sil=True, **{"sil.batch": 8})
    with pytest.raises(InvalidInputError, match="base_sil"):
        Trainer(flat, batched=True)  # refused before any env is made


def test_without_the_base_network_it_does_nothing():
    # Table 2's --set reaches every row, the options-only ones too
    cfg = for_env("craftworld", options=["get_wood"], base=False, base_sil=True)
    assert Trainer(cfg).sil is None


def test_the_replay_discounts_base_steps_as_the_base_critic_does():
    # before: the env's gamma**d on every step, while the base critic (and the returns it
    # learns) used base_gamma on its own steps
    cfg = for_env(
        "craftworld", task="plank", options=["get_wood"], base_sil=True, num_envs=2,
        rollout=5, base_gamma=0.5, total_steps=10,
    )  # fmt: skip
    t = Trainer(cfg)
    t.collect()
    steps = [s for env in t.sil._pending for s in env]
    assert steps
    for _, base_action, _, _, discount in steps:
        assert discount == 0.5 if base_action >= 0 else discount < 0.999
    assert any(b >= 0 for _, b, *_ in steps) and any(b < 0 for _, b, *_ in steps)
