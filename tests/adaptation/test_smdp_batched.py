"""Training over the batched SMDP layer is the run over single envs, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optlib.adaptation.collector import BatchedSMDPEnvs, SingleEnvs
from optlib.adaptation.config import DEFAULT_PRESET, for_env, preset
from optlib.adaptation.trainer import SMDP_BATCH_FROM, Trainer


def cfg(**kw):
    base = dict(
        task="plank",
        options=["get_wood"],
        base=True,
        total_steps=1500,
        log_every=500,
        checkpoint_every=0,
        eval_episodes=0,
        seed=2,
    )
    base.update(kw)
    return for_env("craftworld", **base)


def fingerprint(t: Trainer):
    sd = t.agent.state_dict()
    weights = [v for net in ("high_actor", "base_actor", "base_critic") for v in sd[net].values()]
    return t.episodes, t.obs, weights, [s for _, s in t.window_starts]


def same(a, b):
    ea, oa, wa, sa = a
    eb, ob, wb, sb = b
    assert ea == eb and len(ea) > 0
    assert np.array_equal(oa, ob)
    assert all(torch.equal(x, y) for x, y in zip(wa, wb, strict=True))
    assert sa == sb


@pytest.mark.parametrize(
    "extra",
    [
        preset(DEFAULT_PRESET, "craftworld"),  # the default agent: masks, SIL, symmetric base
        dict(options=["get_wood", "use_workshop0"], task="plank"),  # options-only solvable
        dict(relocate_after_option=True),  # the trainer's rng moves agents after options
        dict(task="gold", options=["get_wood", "get_iron", "use_workshop2", "get_gold"]),
        dict(mode="primitive"),  # the options' primitive runs, without the traces
    ],
)
def test_batched_smdp_training_is_the_single_envs_run(extra):
    runs = []
    for batched in (False, True):
        t = Trainer(cfg(**extra), smdp_batched=batched)
        assert isinstance(t.collector.envs, BatchedSMDPEnvs if batched else SingleEnvs)
        t.run()
        runs.append(fingerprint(t))
    same(*runs)


def test_the_default_batches_from_SMDP_BATCH_FROM_envs():
    assert isinstance(Trainer(cfg(num_envs=4)).collector.envs, SingleEnvs)
    assert isinstance(Trainer(cfg(num_envs=SMDP_BATCH_FROM)).collector.envs, BatchedSMDPEnvs)
    # what the layer does not make (primitive mode's traces, read off-policy): single envs
    c = cfg(num_envs=SMDP_BATCH_FROM, mode="primitive", offpolicy=True)
    assert isinstance(Trainer(c, smdp_batched=True).collector.envs, SingleEnvs)


def test_checkpoints_cross_between_batched_and_single(tmp_path):
    """A batched run's checkpoint resumes on single envs (and the other way) to the same end."""
    c = cfg(total_steps=1000, **preset(DEFAULT_PRESET, "craftworld"))
    whole = Trainer(c, smdp_batched=False)
    whole.run()
    for first, second in ((True, False), (False, True)):
        head = Trainer(c, smdp_batched=first)
        head.run(until=500)
        state = head.state_dict()
        tail = Trainer(c, smdp_batched=second)
        tail.load_state_dict(state)
        tail.run()
        same(fingerprint(tail), fingerprint(whole))
