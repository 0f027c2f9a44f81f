"""Diagnostic: where the default hierarchical agent's training time goes, by torch operator, and
which form of the symmetric first layer's sums is cheapest.

* trains [get_wood] + base on plank with the default preset (``optlib bench train``'s
  hierarchical agent) for STEPS steps under ``torch.profiler`` and reports the operators with
  the most CPU time (share, calls, mean microseconds, milliseconds per rollout);
* times the symmetric network's first layer, forward and backward through autograd, on a
  rollout's 50 observations, in three forms of the same sums: the dense product of the touched
  columns with the 8 views' weights side by side (``dense_us``), ``networks.first_layer``
  (since 293a508 those 512-wide rows summed over each row's nonzeros, ``adaptation.sparse``;
  ``first_layer_us``) and an embedding bag over each row's nonzeros per view, 64 wide
  (``embedding_bag_us``, the form measured before 293a508);
* times S = 5 seeds' symmetric base actors, forward and backward on each seed's own rollout of
  50 observations: five separate networks (as five processes train them) against one stacked
  computation (the weights stacked, ``bmm`` over the seeds, each seed's touched columns padded
  to the widest), the issue's "seeds batched" choice; outputs and gradients compared.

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

from optlib.adaptation.bench_agents import EXTENSIONS, HIERARCHICAL_OPTIONS, make_trainer
from optlib.adaptation.networks import actor, first_layer, symmetric, touched_columns
from optlib.envs.catalog import symmetries


def _us(f, n: int = 100) -> float:
    for _ in range(5):
        f()
    t = time.perf_counter()
    for _ in range(n):
        f()
    return 1e6 * (time.perf_counter() - t) / n


def _rollout(env, seed: int, envs: int = 10, steps: int = 5) -> torch.Tensor:
    """A rollout's observations, as training sees them: ``steps`` random actions in each of
    ``envs`` fresh episodes (seeds ``seed``, ``seed + 1``, ...), ``[envs * steps, D]``."""
    rng = np.random.default_rng(seed)
    rows = []
    for e in range(envs):
        obs, _ = env.reset(seed=seed + e)
        for _ in range(steps):
            rows.append(np.asarray(obs, dtype=np.float32))
            obs, _, te, tr, _ = env.step(int(rng.integers(1, env.action_space.n)))
            if te or tr:
                obs, _ = env.reset()
    return torch.from_numpy(np.stack(rows))


def stacked_seeds(env, n_seeds: int = 5) -> dict[str, float]:
    """Separate vs stacked forward and backward of ``n_seeds`` symmetric base actors."""
    nets = []
    for s in range(n_seeds):
        torch.manual_seed(s)
        nets.append(
            symmetric(actor(env.observation_space.shape[0], env.n_primitive), "craftworld", True)
        )
    xs = [_rollout(env, 1000 + 100 * s) for s in range(n_seeds)]
    acts = [
        torch.as_tensor(np.random.default_rng(s).integers(0, env.n_primitive, len(x)))
        for s, x in enumerate(xs)
    ]
    inv, out_perms = nets[0].inv_perms, nets[0].out_perms
    G = inv.shape[0]
    # input-major weights [S, in, out] and biases [S, out] of the three layers, stacked
    leaves = [
        torch.stack([n.net[i].weight.detach().t() for n in nets]).requires_grad_()
        for i in (0, 2, 4)
    ]
    biases = [
        torch.stack([n.net[i].bias.detach() for n in nets]).requires_grad_() for i in (0, 2, 4)
    ]

    def separate() -> list[torch.Tensor]:
        outs = []
        for net, x, a in zip(nets, xs, acts, strict=True):
            net.zero_grad()
            logp = torch.log_softmax(net(x), -1)
            logp.gather(1, a[:, None]).sum().backward()
            outs.append(logp)
        return outs

    cols = [touched_columns(x) for x in xs]
    width = max(len(c) for c in cols)
    idx = torch.zeros(n_seeds, width, dtype=torch.int64)
    keep = torch.zeros(n_seeds, 1, width)
    for s, c in enumerate(cols):
        idx[s, : len(c)], keep[s, 0, : len(c)] = c, 1.0
    xg = (
        torch.stack([x.index_select(1, i) for x, i in zip(xs, idx, strict=True)]) * keep
    )  # [S, B, c]
    rows = inv[:, idx].permute(1, 2, 0).reshape(n_seeds, -1)  # [S, c * G]
    a_all = torch.stack(acts)

    def stacked() -> torch.Tensor:
        for t in (*leaves, *biases):
            t.grad = None
        w1, w2, w3 = leaves
        b1, b2, b3 = biases
        S, B, H = n_seeds, xg.shape[1], w1.shape[2]
        w = w1[torch.arange(S)[:, None], rows].reshape(S, width, G * H)
        h = torch.tanh(torch.bmm(xg, w).reshape(S, B, G, H) + b1[:, None, None, :])
        h = torch.tanh(torch.bmm(h.reshape(S, B * G, H), w2) + b2[:, None, :])
        out = (torch.bmm(h, w3) + b3[:, None, :]).reshape(S, B, G, -1)
        out = torch.gather(out, 3, out_perms[None, None].expand(S, B, G, -1)).mean(2)
        logp = torch.log_softmax(out, -1)
        logp.gather(2, a_all[..., None]).sum().backward()
        return logp

    ref, got = separate(), stacked()
    diff = max(float((r.detach() - g).abs().max()) for r, g in zip(ref, got.detach(), strict=True))
    grad = max(
        float((n.net[0].weight.grad.t() - leaves[0].grad[s]).abs().max())
        for s, n in enumerate(nets)
    )
    sep, stk = _us(separate, 50), _us(stacked, 50)
    return {
        "seeds": n_seeds,
        "padded_columns": width,
        "separate_us_per_seed": round(sep / n_seeds, 1),
        "stacked_us_per_seed": round(stk / n_seeds, 1),
        "stacked_speedup": round(sep / stk, 2),
        "max_abs_difference": max(diff, grad),
    }


def main() -> None:
    steps = int(sys.argv[1])
    torch.set_num_threads(1)
    trainer = make_trainer("plank", steps, HIERARCHICAL_OPTIONS, "shaping", extra=EXTENSIONS)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        trainer.run()
    cfg = trainer.config
    rollouts = trainer.step / (cfg.num_envs * cfg.rollout)  # rollouts of 50 decisions
    events = [e for e in prof.key_averages() if not e.key.startswith("autograd::")]
    total = sum(e.self_cpu_time_total for e in events)
    top = sorted(events, key=lambda e: -e.self_cpu_time_total)[:8]
    ops = [
        {
            "op": e.key,
            "share": round(e.self_cpu_time_total / total, 3),
            "calls": e.count,
            "us_per_call": round(e.self_cpu_time_total / max(e.count, 1), 1),
            "ms_per_rollout": round(e.self_cpu_time_total / 1000 / rollouts, 3),
        }
        for e in top
    ]

    # a rollout's observations: 50 random-action steps of one env
    env = trainer.envs[0]
    x = _rollout(env, 0)
    inv = torch.argsort(torch.as_tensor(symmetries("craftworld")[0]), dim=1)
    g = inv.shape[0]
    w = torch.randn(x.shape[1], 64, requires_grad=True)
    b = torch.zeros(64, requires_grad=True)

    def dense() -> torch.Tensor:
        cols = touched_columns(x)
        rows = inv.index_select(1, cols).t().reshape(-1)
        side_by_side = w.index_select(0, rows).reshape(len(cols), g * w.shape[1])
        h = torch.mm(x.index_select(1, cols), side_by_side).reshape(len(x), g, -1)
        return h.transpose(0, 1).reshape(g * len(x), -1) + b

    def rows_512() -> torch.Tensor:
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
        diff = max(float((dense() - f()).abs().max()) for f in (bag, rows_512))
    out = {
        "steps": trainer.step,
        "top_ops": ops,
        "first_layer": {
            "rows": len(x),
            "nonzeros_per_row": float((x != 0).sum(1).float().mean()),
            "dense_us": round(_us(fwd_bwd(dense)), 1),
            "first_layer_us": round(_us(fwd_bwd(rows_512)), 1),
            "embedding_bag_us": round(_us(fwd_bwd(bag)), 1),
            "max_abs_difference": diff,
        },
        "stacked_seeds": stacked_seeds(env),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
