"""Why learnt options stay on single envs: their network on a batch of worlds is not the same bits.

The batched SMDP layer (``envs/craftworld/smdp_vector.py``) is used only where it changes
nothing that is learnt (``Trainer(smdp_batched=...)``). A learnt option
(:class:`~optlib.adaptation.neural_option.NeuralOption`) runs in the single envs one world after
the other, one row per primitive step. Run in batch, its logits would come from one product over
the rows of several worlds. This script measures, on the default agent's architecture (the
symmetric base network over CraftWorld's 8 views, freshly initialised with seed 0; a plain one
beside it) and on the observations of real worlds (``WORLDS`` resets of hammer, each walked a
few random steps):

* whether the batched logits equal the one-row logits, bit for bit, at batches of 2, 8, 10 and
  64 rows (the rows that differ, the largest difference): a batch adds in the BLAS kernel's
  order for its shape, so the last bits move, and every later sample of the option may with
  them;
* what batching would buy: the forward pass's microseconds per row, one row at a time and in
  batches (the best of ``REPEATS`` timings).

Usage: python experiments/neural_batch.py WORLDS REPEATS
Prints JSON.
"""

from __future__ import annotations

import json
import os
import sys
import time

# numpy's OpenBLAS would start threads of its own for the 64-row products (oversubscribing the
# cores, 17 ms a batch here); the trainer keeps its own products on one thread too
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from optlib.adaptation.conditions import Condition  # noqa: E402
from optlib.adaptation.networks import MLP  # noqa: E402
from optlib.adaptation.neural_option import NeuralOption  # noqa: E402
from optlib.envs.catalog import family  # noqa: E402

SIZES = (2, 8, 10, 64)


def observations(worlds: int) -> np.ndarray:
    api = family("craftworld")
    rng = np.random.default_rng(0)
    rows = []
    for seed in range(worlds):
        env = api.make_env("hammer")
        env.reset(seed=seed)
        for _ in range(int(rng.integers(0, 6))):
            env.step(int(rng.integers(0, 4)))
        rows.append(np.asarray(env.unwrapped.state.obs, dtype=np.float32))
    return np.stack(rows)


def option(symmetric: bool, in_dim: int, n_actions: int) -> NeuralOption:
    torch.manual_seed(0)
    actor = {k: v.numpy() for k, v in MLP(in_dim, n_actions, 64, 0.01).state_dict().items()}
    return NeuralOption(
        "probe",
        actor,
        initiation=Condition([]),
        termination=Condition([]),
        symmetries="craftworld" if symmetric else None,
    )


def best_us(fn, repeats: int, rows: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e6 * min(times) / rows


def measure(opt: NeuralOption, x: np.ndarray, repeats: int) -> dict:
    single = np.stack([opt.logits(row) for row in x])
    out: dict = {
        "single_us_per_row": round(best_us(lambda: [opt.logits(r) for r in x], repeats, len(x)), 1)
    }
    for m in SIZES:
        if m > len(x):
            continue
        n = len(x) // m * m
        batched = np.concatenate([opt.logits(x[i : i + m]) for i in range(0, n, m)])
        differ = (batched != single[:n]).any(axis=1)
        out[f"batch_{m}"] = {
            "identical": bool(not differ.any()),
            "rows_differing": f"{int(differ.sum())}/{n}",
            "max_abs_difference": float(np.abs(batched - single[:n]).max()),
            "us_per_row": round(
                best_us(
                    lambda m=m, n=n: [opt.logits(x[i : i + m]) for i in range(0, n, m)], repeats, n
                ),
                1,
            ),
        }
    return out


def main(worlds: int, repeats: int) -> dict:
    x = observations(worlds)
    n_actions = int(family("craftworld").make_env("hammer").action_space.n)
    return {
        "task": "hammer",
        "worlds": worlds,
        "repeats": repeats,
        "symmetric": measure(option(True, x.shape[1], n_actions), x, repeats),
        "plain": measure(option(False, x.shape[1], n_actions), x, repeats),
    }


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__.strip().splitlines()[-2])
    print(json.dumps(main(int(sys.argv[1]), int(sys.argv[2])), indent=2))
