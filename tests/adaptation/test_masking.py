"""Masking unavailable options (their initiation sets) out of the high-level policy."""

from __future__ import annotations

import numpy as np
import torch

from optlib.adaptation.agent import AugmentedAgent, masked_logits
from optlib.adaptation.config import for_env
from optlib.adaptation.trainer import Trainer
from optlib.envs.craftworld import api
from optlib.envs.smdp import SMDPEnv


def test_craftworld_availability_follows_the_inventory():
    names = ["get_wood", "use_workshop0"]
    env = SMDPEnv(api.make_env("plank"), [api.make_option(n) for n in names])
    env.reset(seed=3)
    assert env.option_mask().tolist() == [True, False]  # nothing to craft yet
    env.step(0)  # get_wood
    assert env.option_mask().tolist() == [False, True]  # wood held: craft, don't fetch more


def test_masked_choices_are_never_sampled_and_an_empty_mask_is_ignored():
    cfg = for_env("craftworld", options=["get_wood", "get_iron"], mask_unavailable=True)
    agent = AugmentedAgent(cfg, 8, 5)
    obs = np.random.default_rng(0).random((64, 8), dtype=np.float32)
    mask = np.ones((64, 3), dtype=bool)
    mask[:, 0] = False
    mask[::2, 1] = False
    choices, _ = agent.act(obs, np.random.default_rng(1), mask)
    assert mask[np.arange(64), choices].all()
    logits = masked_logits(torch.zeros(2, 3), np.zeros((2, 3), dtype=bool))
    assert torch.isfinite(logits).all()  # nothing available: left unmasked, never NaN


def test_masked_training_updates_stay_finite():
    cfg = for_env(
        "craftworld",
        task="plank",
        options=["get_wood"],
        mask_unavailable=True,
        total_steps=500,
        num_envs=4,
        eval_episodes=4,
        log_every=100,
    )
    trainer = Trainer(cfg)
    trainer.run()
    assert trainer.buf.masks.shape == (cfg.rollout, 4, 2) and trainer.buf.masks[:, :, 1].all()
    assert trainer.log_rows, "the run logged nothing to check"
    losses = [v for row in trainer.log_rows for k, v in row.items() if "loss" in k]
    assert losses and all(np.isfinite(v) for v in losses)
    for p in trainer.agent.high_actor.parameters():
        assert torch.isfinite(p).all()


def test_no_masking_without_the_base_network():
    cfg = for_env(
        "craftworld",
        task="plank",
        options=["get_wood", "get_iron"],
        base=False,
        mask_unavailable=True,
        total_steps=200,
        num_envs=4,
    )
    trainer = Trainer(cfg)
    trainer.run()
    assert trainer.buf.masks.all()  # idling on get_wood stays possible: nothing harmful forced


def _bootstrap_last_row(bootstrap: bool) -> tuple[Trainer, np.ndarray, np.ndarray]:
    cfg = for_env("craftworld", options=["get_wood"], mask_unavailable=True, num_envs=4,
                  rollout=3, total_steps=1000, mask_bootstrap=bootstrap, seed=3)  # fmt: skip
    tr = Trainer(cfg)
    for _ in range(6):  # a few rollouts in: some envs hold wood, where get_wood is masked
        tr.collect()
    buf, agent = tr.buf, tr.agent
    nv = agent._base_next_values(buf, np.ones(buf.choices.shape, np.float32))
    with torch.no_grad():
        logits = agent.high_actor.act_forward(torch.from_numpy(buf.next_obs[-1]))
    masks = tr.collector.option_masks() if bootstrap else None
    p = torch.softmax(masked_logits(logits, masks), -1)[:, agent.base_index].numpy()
    return tr, nv[-1], (1.0 - buf.episode_ends[-1]) * p


def test_the_rollout_end_bootstrap_weights_by_the_policy_the_high_level_uses():
    # mask_bootstrap: by the masked policy (before, and still by default: the unmasked one,
    # which late in training gives the base ~0.87 too little there, experiments/bootstrap_terms)
    tr, got, want = _bootstrap_last_row(True)
    assert tr.buf.last_masks is not None and tr.buf.last_masks.shape == (4, 2)
    np.testing.assert_allclose(got, want, rtol=1e-6)
    held = ~tr.buf.last_masks[:, 0] & (tr.buf.episode_ends[-1] == 0)  # get_wood masked there
    assert held.any() and np.all(got[held] == 1.0)  # only the base is left: it is picked
    off, got_off, want_off = _bootstrap_last_row(False)
    assert off.buf.last_masks is None
    np.testing.assert_allclose(got_off, want_off, rtol=1e-6)


def test_without_the_unavailable_mask_the_bootstrap_rules_are_one():
    # the policy the high level acts with is then the unmasked one: nothing to weight by
    cfg = for_env("craftworld", options=["get_wood"], num_envs=2, rollout=3, total_steps=1000,
                  mask_bootstrap=True, seed=3)  # fmt: skip
    tr = Trainer(cfg)
    tr.collect()
    assert tr.buf.last_masks is None
