"""A run killed after a checkpoint and resumed ends exactly where an unbroken run ends."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from optlib.adaptation.checkpoint import (
    LEGACY_CHECKPOINT,
    LegacyCheckpointError,
    from_bytes,
    read_checkpoint,
    to_bytes,
)
from optlib.adaptation.config import DEFAULT_PRESET, for_env, preset
from optlib.adaptation.trainer import CHECKPOINT, LOG_CSV, Trainer, train
from optlib.core.errors import IntegrityError, InvalidInputError, OptlibError


def cfg(env="craftworld", **kw):
    task, options = ("plank", ["get_wood"]) if env == "craftworld" else KITCHEN
    base = dict(
        task=task,
        options=options,
        base=True,
        total_steps=1500,
        log_every=250,
        checkpoint_every=500,
        eval_episodes=4,
        seed=3,
    )
    base.update(kw)
    return for_env(env, **base)


KITCHEN = ("put_egg_on_countertop-v000", ["pickup_egg"])


def weights(t: Trainer) -> dict[str, torch.Tensor]:
    sd = t.agent.state_dict()
    return {
        f"{net}.{k}": v
        for net in ("high_actor", "base_actor", "base_critic")
        for k, v in sd[net].items()
    }


@pytest.mark.parametrize(
    "env,extra",
    [
        ("craftworld", {}),
        ("kitchen", {}),
        # the tuned preset's state across a checkpoint: masks, no-op memory, entropy schedule
        (
            "craftworld",
            dict(mask_unavailable=True, mask_repeated_noop=True, base_ent_coef_final=0.0),
        ),
        # the PPO passes and the falling learning rate of the tuned preset
        ("craftworld", dict(base_epochs=2, base_lr=1e-3, base_lr_final=3e-4)),
        # the move-back mask's memory
        ("craftworld", dict(mask_backtrack=True, mask_repeated_noop=True)),
        # the revisit mask's trails, bumps and lifted rules
        ("craftworld", dict(mask_revisit=8, mask_repeated_noop=True)),
        # the tried-actions mask's memory and its schedule (on from step 600 of 1500)
        ("craftworld", dict(mask_tried=True, mask_tried_after=0.4, mask_repeated_noop=True)),
        ("craftworld", dict(mask_tried=True, mask_tried_after=0.6)),  # switched on after resume
        # the symmetric high level (its networks rebuilt from the config, the plain state dict)
        ("craftworld", dict(high_symmetric=True)),
        # self-imitation: its replay and the replay's own RNG
        ("craftworld", dict(base_sil=True, sil_batch=16)),
        # the default agent: its symmetric base network's update batches (32+ rows) sum over
        # their nonzeros (adaptation.sparse)
        ("craftworld", preset(DEFAULT_PRESET, "craftworld")),
        # the flat agent's fused update: its lazily decayed optimizer state is flushed and reread
        ("craftworld", dict(options=[], base_reward="true", mask_repeated_noop=True)),
    ],
)
def test_resume_matches_unbroken_run(tmp_path, env, extra):
    unbroken = Trainer(cfg(env, **extra), tmp_path / "a")
    unbroken.run()

    killed = Trainer(cfg(env, **extra), tmp_path / "b")
    killed.run(until=700)  # the last checkpoint it leaves is at step 700's rollout boundary
    del killed  # "killed": only the checkpoint file survives
    resumed = Trainer.resume(tmp_path / "b" / CHECKPOINT)
    assert resumed.step == 700
    resumed.run()

    assert resumed.step == unbroken.step == 1500
    wa, wb = weights(unbroken), weights(resumed)
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k
    assert resumed.episodes == unbroken.episodes
    assert np.array_equal(resumed.obs, unbroken.obs)
    ra, rb = unbroken.result(), resumed.result()
    assert ra.metrics["final_mean_reward"] == rb.metrics["final_mean_reward"]
    assert rb.metrics["resumed_from_step"] == 700
    assert rb.window == ra.window  # where the window's episodes began (the steps column)
    if env == "craftworld" and extra.get("options") != []:  # single envs record starts
        assert ra.window and all("start" in w for w in ra.window)
    np.testing.assert_array_equal(
        ra.artifacts["base_segments"]["lengths"], rb.artifacts["base_segments"]["lengths"]
    )
    assert (tmp_path / "b" / LOG_CSV).read_text() == (tmp_path / "a" / LOG_CSV).read_text()


def test_checkpoint_records_versions_and_config(tmp_path):
    t = Trainer(cfg(total_steps=100, checkpoint_every=0), tmp_path)
    t.run()
    state = read_checkpoint(tmp_path / CHECKPOINT)
    assert set(state["versions"]) >= {"optlib", "torch", "numpy", "gymnasium"}
    assert state["config"]["options"] == ["get_wood"]


def test_checkpoint_is_safetensors_with_json_state(tmp_path):
    from safetensors import safe_open

    t = Trainer(cfg(total_steps=100, checkpoint_every=0), tmp_path)
    t.run()
    with safe_open(str(tmp_path / CHECKPOINT), "np") as f:
        meta = f.metadata()
        names = set(f.keys())
    assert meta["format"] == "optlib-checkpoint"
    tree = json.loads(meta["state"])  # strict JSON: no NaN, no objects
    assert tree["step"] == 100 and tree["torch_rng"] == {"__tensor__": "torch_rng"}
    assert {"obs", "torch_rng", "agent.high_actor.net.0.weight", "envs.0.world.grid"} <= names
    assert not list(tmp_path.glob("*.tmp"))


def test_a_legacy_checkpoint_is_refused_unread(tmp_path):
    # A file that would run code if it were unpickled: resume must refuse it, not load it.
    (tmp_path / LEGACY_CHECKPOINT).write_bytes(b"\x80\x04cos\nsystem\n(S'touch ran'\ntR.")
    with pytest.raises(LegacyCheckpointError, match="never loaded") as info:
        train(cfg(total_steps=100), tmp_path, resume=True)
    assert isinstance(info.value, OptlibError) and "\n" not in str(info.value)
    with pytest.raises(LegacyCheckpointError):
        Trainer.resume(tmp_path / LEGACY_CHECKPOINT)
    # the same bytes under the new name are refused too (recognised by their first bytes)
    (tmp_path / CHECKPOINT).write_bytes((tmp_path / LEGACY_CHECKPOINT).read_bytes())
    with pytest.raises(LegacyCheckpointError):
        Trainer.resume(tmp_path / CHECKPOINT)
    assert not (tmp_path / "ran").exists()


def test_a_checkpoint_whose_length_bytes_look_like_a_pickle_loads():
    """A safetensors file begins with its header's length (8 bytes, little-endian): a header of
    0x0380 bytes, as a run's checkpoint of 0x050380 was, begins with a protocol-3 pickle's two
    bytes. Such a checkpoint loads; it is not refused as a pickle."""
    for k in range(4000):
        state = {"note": "x" * k, "w": np.arange(3, dtype=np.float32)}
        data = to_bytes(state)
        if data[0] == 0x80 and 2 <= data[1] <= 5:
            break
    else:
        pytest.fail("no padding gave a header length that begins like a pickle")
    back = from_bytes(data)
    assert back["note"] == state["note"] and np.array_equal(back["w"], state["w"])


def test_a_damaged_checkpoint_is_an_error(tmp_path):
    t = Trainer(cfg(total_steps=100, checkpoint_every=0), tmp_path)
    t.run()
    data = bytearray((tmp_path / CHECKPOINT).read_bytes())
    data[-3] ^= 0xFF  # a flipped bit in the tensors
    (tmp_path / CHECKPOINT).write_bytes(bytes(data))
    with pytest.raises(IntegrityError, match="sha256"):
        Trainer.resume(tmp_path / CHECKPOINT)
    (tmp_path / CHECKPOINT).write_bytes(b"not a checkpoint at all")
    with pytest.raises(InvalidInputError, match="not an optlib checkpoint"):
        Trainer.resume(tmp_path / CHECKPOINT)


def test_train_resume_of_a_finished_run_is_a_no_op(tmp_path):
    a = train(cfg(total_steps=200, checkpoint_every=0), tmp_path)
    b = train(cfg(total_steps=200, checkpoint_every=0), tmp_path, resume=True)
    assert a.metrics["final_mean_reward"] == b.metrics["final_mean_reward"] or (
        np.isnan(a.metrics["final_mean_reward"]) and np.isnan(b.metrics["final_mean_reward"])
    )
    assert b.metrics["resumed_from_step"] == 200


def test_cli_refuses_a_legacy_checkpoint_in_one_line(tmp_path, capsys):
    from optlib.cli.main import main

    seed_dir = tmp_path / "out" / "seed0"
    seed_dir.mkdir(parents=True)
    (seed_dir / LEGACY_CHECKPOINT).write_bytes(b"\x80\x04N.")
    args = ["train", "--env", "craftworld", "--task", "plank", "--options", "get_wood"]
    args += ["--steps", "100", "--out", str(tmp_path / "out"), "--resume", "--no-store"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "checkpoint.pkl is a pickle from an older optlib" in err and "\n" not in err
