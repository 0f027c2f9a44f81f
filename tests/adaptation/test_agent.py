"""The agent's update on hand-made rollouts: who learns from which steps, and the bootstraps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optlib.adaptation.agent import AugmentedAgent, sample_categorical
from optlib.adaptation.buffer import OptionTrace, RolloutBuffer
from optlib.adaptation.config import AgentConfig, for_env

D, A = 6, 3


def make(**kw) -> AugmentedAgent:
    torch.manual_seed(0)
    cfg = AgentConfig.from_dict(dict(options=["a", "b"], base=True, num_envs=2, rollout=3, **kw))
    return AugmentedAgent(cfg, D, A)


def rollout(choices: np.ndarray) -> RolloutBuffer:
    rng = np.random.default_rng(0)
    buf = RolloutBuffer(3, 2, D)
    for t in range(3):
        base = choices[t] == 2
        buf.add(
            rng.random((2, D)).astype(np.float32),
            choices[t],
            np.where(base, 1, -1),
            rng.random(2).astype(np.float32),
            np.array([0.99, 0.99**4], dtype=np.float32),
            rng.random((2, D)).astype(np.float32),
            np.zeros(2),
            np.zeros(2),
        )
    return buf


def params(m: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in m.parameters()]


def changed(before: list[torch.Tensor], m: torch.nn.Module) -> bool:
    return any(not torch.equal(b, p) for b, p in zip(before, m.parameters(), strict=True))


def test_base_learns_only_when_picked():
    agent = make()
    buf = rollout(np.array([[0, 1], [1, 0], [0, 0]]))  # base (index 2) never picked
    before = params(agent.base_actor)
    stats = agent.update(buf)
    assert stats["base_frac"] == 0.0
    assert not changed(before, agent.base_actor)
    buf = rollout(np.array([[2, 1], [1, 0], [0, 0]]))
    agent.update(buf)
    assert changed(before, agent.base_actor)


def test_segment_bootstrap_under_shaping():
    # env 0: base at t=0,1, option at t=2 -> only t=0 bootstraps V_base (t=1's next is not base).
    # env 1: base at t=2 (the last step) -> bootstraps weighted by pi_high(base | s').
    agent = make()
    buf = rollout(np.array([[2, 0], [2, 1], [0, 2]]))
    vb_next = np.ones((3, 2), dtype=np.float32)
    nv = agent._base_next_values(buf, vb_next)
    with torch.no_grad():
        p = torch.softmax(agent.high_actor(torch.from_numpy(buf.next_obs[2])), -1)[:, 2].numpy()
    np.testing.assert_allclose(nv[:, 0], [1.0, 0.0, p[0]], rtol=1e-6)
    np.testing.assert_allclose(nv[2, 1], p[1], rtol=1e-6)  # t=0,1 of env 1 are masked out


def test_thesis_rule_bootstraps_through_breaks():
    agent = make(base_reward="thesis", base_missing_last=False)
    buf = rollout(np.array([[2, 0], [2, 1], [0, 2]]))
    nv = agent._base_next_values(buf, np.ones((3, 2), np.float32))
    np.testing.assert_allclose(nv, np.ones((3, 2)))


def test_offpolicy_traces_train_the_base_with_truncated_ratios():
    agent = make(mode="primitive", offpolicy=True)
    buf = rollout(np.array([[0, 1], [1, 0], [0, 0]]))
    rng = np.random.default_rng(3)
    buf.traces = [
        OptionTrace(
            obs=rng.random((4, D)).astype(np.float32),
            actions=np.array([0, 1, 2, 1]),
            behaviour_probs=np.ones(4, np.float32),
            end_obs=rng.random(D).astype(np.float32),
            reward=1.0,
            terminated=True,
        )
    ]
    before = params(agent.base_actor)
    stats = agent.update(buf)
    assert changed(before, agent.base_actor)
    assert stats["off_n"] == 4.0
    assert 0.0 < stats["off_rho"] <= 1.0  # pi(a|s)/1 truncated at rho_bar = 1


def test_sampling_is_reproducible_and_follows_probs():
    probs = np.tile(np.array([[0.1, 0.6, 0.3]]), (20000, 1))
    a = sample_categorical(probs, np.random.default_rng(5))
    b = sample_categorical(probs, np.random.default_rng(5))
    assert np.array_equal(a, b)
    np.testing.assert_allclose(np.bincount(a, minlength=3) / len(a), [0.1, 0.6, 0.3], atol=0.02)


def chained_rollout(end_at: tuple[int, int] | None = None) -> RolloutBuffer:
    """next_obs[t] == obs[t + 1] everywhere, except where an episode ends at ``end_at``: there
    next_obs is the ended episode's final observation (truncated)."""
    rng = np.random.default_rng(1)
    obs = rng.random((4, 2, D)).astype(np.float32)
    buf = RolloutBuffer(3, 2, D)
    for t in range(3):
        nxt = obs[t + 1].copy()
        trunc = np.zeros(2)
        if end_at is not None and end_at[0] == t:
            nxt[end_at[1]] = rng.random(D)
            trunc[end_at[1]] = 1
        buf.add(obs[t], np.zeros(2), -np.ones(2), np.zeros(2), np.ones(2), nxt, 0, trunc)
    return buf


def test_next_values_reuse_equals_evaluating_every_next_obs():
    from optlib.adaptation.agent import critic_values

    agent = make()
    buf = chained_rollout(end_at=(1, 0))
    reuse = buf.next_is_next_obs()
    assert reuse.tolist() == [[True, True], [False, True], [False, False]]
    obs = torch.from_numpy(buf.obs.reshape(6, D))
    _, v, v_next = critic_values(agent.high_critic, obs, buf, reuse)
    with torch.no_grad():
        full = agent.high_critic(torch.from_numpy(buf.next_obs.reshape(6, D))).numpy()
        here = agent.high_critic(obs).numpy()
    np.testing.assert_allclose(v_next.reshape(-1), full[:, 0], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(v.reshape(-1), here[:, 0], rtol=1e-6, atol=1e-7)


def test_base_entropy_schedule_is_linear_in_progress():
    constant = make(base_ent_coef=0.03)
    constant.progress = 0.7
    assert constant.base_ent_coef() == 0.03
    agent = make(base_ent_coef=0.03, base_ent_coef_final=0.01)
    for progress, want in ((0.0, 0.03), (0.5, 0.02), (1.0, 0.01), (1.5, 0.01)):
        agent.progress = progress
        assert abs(agent.base_ent_coef() - want) < 1e-12


def test_base_learning_rate_schedule_reaches_the_optimizer():
    from optlib.adaptation.trainer import Trainer

    cfg = for_env(
        "craftworld",
        task="plank",
        options=["get_wood"],
        base_lr=1e-3,
        base_lr_final=3e-4,
        total_steps=100,
        eval_episodes=0,
        checkpoint_every=0,
    )
    t = Trainer(cfg)
    for progress, want in ((0.0, 1e-3), (0.5, 6.5e-4), (1.0, 3e-4)):
        t.agent.progress = progress
        assert abs(t.agent.base_lr() - want) < 1e-12
        t.collect()
        t.agent.update(t.buf)
        assert t.agent.base_opt.param_groups[0]["lr"] == t.agent.base_lr()
    assert make(base_lr=1e-3).base_lr() == 1e-3  # no schedule: constant


@pytest.mark.parametrize(
    "env,kw",
    [
        ("craftworld", dict(task="plank", options=["get_wood"], relocate_after_option=True)),
        ("craftworld", dict(task="plank", options=[], base_reward="true", batched=True)),
        ("kitchen", dict(task="put_egg_on_countertop-v000", options=["pickup_egg"])),
    ],
)
def test_collectors_keep_the_buffer_contract(env, kw):
    """next_is_next_obs reads the contract off the episode ends; the collectors must keep it:
    next_obs[t] is obs[t + 1] wherever the episode went on."""
    from optlib.adaptation.config import for_env
    from optlib.adaptation.trainer import Trainer

    batched = kw.pop("batched", False)
    cfg = for_env(env, total_steps=1000, num_envs=4, eval_episodes=0, **kw)
    trainer = Trainer(cfg, batched=batched)
    checked = 0
    for _ in range(60):
        trainer.collect()
        buf = trainer.buf
        reuse = buf.next_is_next_obs()
        assert (buf.next_obs[:-1][reuse[:-1]] == buf.obs[1:][reuse[:-1]]).all()
        checked += int(reuse.sum())
        trainer.agent.update(buf)
    assert checked > 0


def test_the_thesis_preset_shares_the_high_level_critic():
    """``--preset thesis``: the base network's advantages come from the high level's critic,
    which only the high level's update trains (the base optimizer holds the base actor alone)."""
    import torch

    from optlib.adaptation.config import DEFAULT_PRESET, for_env, preset
    from optlib.adaptation.trainer import Trainer
    from optlib.core.errors import InvalidInputError

    cfg = for_env("craftworld", options=["get_wood"], **preset("thesis"), seed=3)
    assert (
        cfg.base_shared_critic
        and not for_env("craftworld", **preset(DEFAULT_PRESET)).base_shared_critic
    )
    t = Trainer(cfg)
    agent = t.agent
    assert agent.base_critic is agent.high_critic
    base_params = {id(p) for g in agent.base_opt.param_groups for p in g["params"]}
    assert base_params == {id(p) for p in agent.base_actor.parameters()}
    before = [p.detach().clone() for p in agent.high_critic.parameters()]
    actor_before = [p.detach().clone() for p in agent.base_actor.parameters()]
    t.collect()
    stats = agent.update(t.buf)
    assert stats["base_frac"] > 0
    assert any(
        not torch.equal(a, p) for a, p in zip(before, agent.high_critic.parameters(), strict=True)
    )
    assert any(
        not torch.equal(a, p)
        for a, p in zip(actor_before, agent.base_actor.parameters(), strict=True)
    )
    with pytest.raises(InvalidInputError, match="base_shared_critic"):
        cfg.replace(base_sil=True).validate()


def test_offpolicy_ratios_divide_by_the_options_behaviour_probabilities():
    # before: every trace came with mu = 1 (the SMDP layer never recorded it), so a sampling
    # option's traces were weighted as if it had been sure of every action
    agent = make(mode="primitive", offpolicy=True)
    agent.config.offpolicy.rho_bar = 100.0  # no truncation: the ratios as they are
    buf = rollout(np.array([[0, 1], [1, 0], [0, 0]]))
    rng = np.random.default_rng(3)
    obs, acts = rng.random((4, D)).astype(np.float32), np.array([0, 1, 2, 1])
    mu = np.array([0.5, 0.25, 0.8, 0.1], np.float32)
    buf.traces = [
        OptionTrace(
            obs=obs, actions=acts, behaviour_probs=mu, end_obs=obs[0], reward=1.0, terminated=True
        )  # fmt: skip
    ]
    with torch.no_grad():
        pi = torch.softmax(agent.base_actor(torch.from_numpy(obs)), -1).numpy()
    want = (pi[np.arange(4), acts] / mu).mean()
    stats = agent.update(buf)
    assert stats["off_rho"] == pytest.approx(float(want), rel=1e-5)
