"""Diagnostic: where the default hierarchical agent's training time goes, by torch operator, and
whether a sparser first layer would be cheaper than the dense product of the touched columns.

* trains [get_wood] + base on plank with the default preset (``optlib bench train``'s
  hierarchical agent) for STEPS steps under ``torch.profiler`` and reports the operators with
  the most CPU time (share, calls, mean microseconds);
* times the symmetric network's first layer, forward and backward, on a rollout's 50
  observations: ``networks.first_layer`` (the touched columns times the 8 views' weights side
  by side) against an embedding bag over each row's nonzero inputs per view (the same sums).

Usage: python experiments/profile_hierarchical.py STEPS
Prints JSON (docs/adaptation.md, "Speed of the hierarchical agent").
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F
from torch.profiler import ProfilerActivity, profile

from optlib.adaptation.bench import EXTENSIONS, HIERARCHICAL_OPTIONS, _trainer
from optlib.adaptation.networks import first_layer
from optlib.envs.catalog import symmetries


def _us(f, n: int = 100) -> float:
    for _ in range(5):
        f()
    t = time.perf_counter()
    for _ in range(n):
        f()
    return 1e6 * (time.perf_counter() - t) / n


def main() -> None:
    steps = int(sys.argv[1])
    torch.set_num_threads(1)
    trainer = _trainer("plank", steps, HIERARCHICAL_OPTIONS, "shaping", extra=EXTENSIONS)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        trainer.run()
    events = [e for e in prof.key_averages() if not e.key.startswith("autograd::")]
    total = sum(e.self_cpu_time_total for e in events)
    top = sorted(events, key=lambda e: -e.self_cpu_time_total)[:8]
    ops = [
        {
            "op": e.key,
            "share": round(e.self_cpu_time_total / total, 3),
            "calls": e.count,
            "us_per_call": round(e.self_cpu_time_total / max(e.count, 1), 1),
        }
        for e in top
    ]

    # a rollout's observations: 50 random-action steps of one env
    env, rng = trainer.envs[0], np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    rows = []
    for _ in range(50):
        obs, _, te, tr, _ = env.step(int(rng.integers(1, env.action_space.n)))
        rows.append(np.asarray(obs, dtype=np.float32))
        if te or tr:
            obs, _ = env.reset()
    x = torch.from_numpy(np.stack(rows))
    inv = torch.argsort(torch.as_tensor(symmetries("craftworld")[0]), dim=1)
    g = inv.shape[0]
    w = torch.randn(x.shape[1], 64, requires_grad=True)
    b = torch.zeros(64, requires_grad=True)

    def dense() -> torch.Tensor:
        return first_layer(x, w, b, inv)

    def bag() -> torch.Tensor:
        r, c = x.nonzero(as_tuple=True)
        counts = torch.bincount(r, minlength=len(x))
        starts = torch.cumsum(counts, 0) - counts
        offsets = (starts[None, :] + torch.arange(g)[:, None] * len(c)).reshape(-1)
        weights = x[r, c].repeat(g)
        return F.embedding_bag(inv[:, c].reshape(-1), w, offsets, mode="sum",
                               per_sample_weights=weights) + b  # fmt: skip

    def fwd_bwd(f):
        def run() -> None:
            w.grad = None
            f().tanh().sum().backward()

        return run

    with torch.no_grad():
        diff = float((dense() - bag()).abs().max())
    out = {
        "steps": trainer.step,
        "top_ops": ops,
        "first_layer": {
            "rows": len(x),
            "nonzeros_per_row": float((x != 0).sum(1).float().mean()),
            "dense_us": round(_us(fwd_bwd(dense)), 1),
            "embedding_bag_us": round(_us(fwd_bwd(bag)), 1),
            "max_abs_difference": diff,
        },
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
