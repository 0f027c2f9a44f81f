"""The repeated-no-op mask: which action it blocks, and that training and annexed options use it."""

from __future__ import annotations

import numpy as np

from optlib.adaptation.config import for_env
from optlib.adaptation.noop import RepeatedNoop, mask_probs
from optlib.adaptation.trainer import Trainer


def test_blocks_only_an_action_that_left_the_observation_unchanged():
    noop = RepeatedNoop(4, 5)
    before = np.zeros((4, 3))
    after = before.copy()
    after[1, 0] = 1.0  # env 1's action changed the observation
    noop.update(np.array([2, 2, -1, 4]), before, after, np.array([False, False, False, True]))
    # env 0: blocked 2; env 1: moved; env 2: an option ran; env 3: its episode ended
    assert noop.last.tolist() == [2, -1, -1, -1]
    m = noop.masks()
    assert m[0].tolist() == [True, True, False, True, True] and m[1:].all()


def test_mask_probs_renormalises():
    p = np.array([0.5, 0.25, 0.25])
    np.testing.assert_allclose(mask_probs(p, 0), [0.0, 0.5, 0.5])
    assert mask_probs(p, -1) is p
    np.testing.assert_allclose(mask_probs(np.array([1.0, 0.0]), 0), [1.0, 0.0])  # nothing left


def test_training_never_repeats_a_no_op_and_learns_from_the_masked_policy():
    cfg = for_env(
        "craftworld",
        task="plank",
        options=["get_wood"],
        total_steps=400,
        num_envs=4,
        eval_episodes=0,
        mask_repeated_noop=True,
    )
    trainer = Trainer(cfg)
    repeats = 0
    for _ in range(8):
        trainer.collect()
        buf = trainer.buf
        base = buf.choices == trainer.agent.base_index
        # a masked action is never played
        played = buf.base_actions[base]
        assert buf.base_masks[base][np.arange(len(played)), played].all()
        repeats += int((~buf.base_masks).any(-1).sum())
        trainer.agent.update(buf)
    assert repeats > 0  # the situation occurs (blocked moves, USE on nothing)
