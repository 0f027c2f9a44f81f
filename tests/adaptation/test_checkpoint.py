"""The checkpoint format: plain data in, the same plain data out; atomic files; options' state."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from optlib.adaptation import checkpoint as ckpt
from optlib.adaptation.conditions import Condition
from optlib.adaptation.neural_option import NeuralOption
from optlib.core.errors import InvalidInputError
from optlib.envs.craftworld import api


def test_encode_decode_keeps_values_and_types():
    state = {
        "ints": [0, -3, 2**64 + 1],
        "floats": [0.1, -0.0, math.inf, -math.inf, 1e-310],
        "nan": math.nan,
        "tuple": (1, ("a", None), True),
        "int_keys": {0: "zero", 7: {"__array__": "not a tag"}},
        "scalars": [np.float32(0.1), np.int64(5), np.bool_(True)],
        "arrays": {
            "f16": np.arange(6, dtype=np.float16).reshape(2, 3),
            "bool": np.array([True, False]),
            "empty": np.zeros((0, 4), np.float32),
            "u32": np.array([2**32 - 1], np.uint32),
        },
        "tensors": [torch.zeros(()), torch.arange(4, dtype=torch.int64), torch.get_rng_state()],
    }
    tree, arrays = ckpt.encode(state)
    json.dumps(tree, allow_nan=False)  # strict JSON
    back = ckpt.from_bytes(ckpt.to_bytes(state))
    assert back["ints"] == state["ints"] and back["tuple"] == state["tuple"]
    assert [repr(x) for x in back["floats"]] == [repr(x) for x in state["floats"]]
    assert math.isnan(back["nan"]) and back["int_keys"] == state["int_keys"]
    for a, b in zip(back["scalars"], state["scalars"], strict=True):
        assert type(a) is type(b) and a == b
    for k, a in state["arrays"].items():
        b = back["arrays"][k]
        assert b.dtype == a.dtype and b.shape == a.shape and np.array_equal(a, b)
        assert b.flags.writeable
    for a, b in zip(state["tensors"], back["tensors"], strict=True):
        assert isinstance(b, torch.Tensor) and b.dtype == a.dtype and b.shape == a.shape
        assert torch.equal(a, b)


def test_objects_are_not_stored():
    with pytest.raises(InvalidInputError, match="'envs.0' is a CraftWorldEnv"):
        ckpt.encode({"envs": [api.make_env("plank")]})
    with pytest.raises(InvalidInputError, match="dtype <U1"):
        ckpt.encode({"names": np.array(["a"])})


def test_a_learned_options_generator_and_memory_come_along():
    rng = np.random.default_rng(0)
    actor = {
        "net.0.weight": rng.normal(size=(8, api.OBS_DIM)).astype(np.float32),
        "net.0.bias": np.zeros(8, np.float32),
        "net.2.weight": rng.normal(size=(api.N_ACTIONS, 8)).astype(np.float32),
        "net.2.bias": np.zeros(api.N_ACTIONS, np.float32),
    }

    def option(seed: int) -> NeuralOption:
        always = Condition([])
        return NeuralOption(
            "learned",
            actor,
            initiation=always,
            termination=always,
            seed=seed,
            mask_repeated_noop=True,
            temperature=5.0,
        )

    env = api.make_env("plank")
    env.reset(seed=1)
    a = option(seed=3)
    for _ in range(7):
        env.step(a.policy(env.state))
    saved = ckpt.from_bytes(ckpt.to_bytes(ckpt.option_state(a)))
    b = option(seed=99)  # another history: the state must replace all of it
    ckpt.load_option_state(b, saved)
    assert b._last is not None and np.array_equal(b._last[0], a._last[0])
    assert [a.policy(env.state) for _ in range(20)] == [b.policy(env.state) for _ in range(20)]
    assert ckpt.option_state(api.make_option("get_wood")) == {}


CHILD = textwrap.dedent(
    """
    import sys
    import numpy as np
    from optlib.adaptation.checkpoint import write_checkpoint

    big = np.zeros(4_000_000, np.float32)
    for step in range(10**6):
        big[:] = step
        write_checkpoint(sys.argv[1], {"step": step, "big": big})
        print(step, flush=True)
    """
)


def test_sigkill_mid_write_leaves_a_whole_checkpoint(tmp_path):
    path = tmp_path / ckpt.CHECKPOINT
    for delay in (0.05, 0.2):
        proc = subprocess.Popen(
            [sys.executable, "-c", CHILD, str(path)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert proc.stdout.readline().strip().isdigit(), proc.stderr.read()
            try:
                proc.wait(timeout=delay)  # let it get some way into a later write
            except subprocess.TimeoutExpired:
                pass
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
        state = ckpt.read_checkpoint(path)
        assert (state["big"] == state["step"]).all()
