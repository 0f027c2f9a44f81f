"""Diagnostic: a digest of what training produced, to show that a speed change moved no bit.

Trains the ``optlib bench train`` agents on plank (the flat A2C for FLAT_STEPS, the default
hierarchical agent, [get_wood] + base, for HIERARCHICAL_STEPS) and prints, per agent, a sha256
over every network parameter, the optimizers' states and the list of episodes. Run it before
and after a change that should not change results (docs/experiments.md: 20000 5000 around
commit 50abd7b): equal digests mean the same weights, optimizer states and episodes.

Usage: python experiments/run_digest.py FLAT_STEPS HIERARCHICAL_STEPS. Prints JSON.
"""

from __future__ import annotations

import hashlib
import json
import sys

import torch

from optlib.adaptation.bench_agents import EXTENSIONS, HIERARCHICAL_OPTIONS, make_trainer

NETWORKS = ("base_actor", "base_critic", "high_actor", "high_critic")
OPTIMIZERS = ("base_opt", "high_opt")


def digest(trainer) -> str:
    h = hashlib.sha256()
    agent = trainer.agent
    for name in NETWORKS:
        net = getattr(agent, name, None)
        for p in [] if net is None else net.parameters():
            h.update(p.detach().numpy().tobytes())
    for name in OPTIMIZERS:
        opt = getattr(agent, name, None)
        for state in [] if opt is None else opt.state.values():
            for key, value in sorted(state.items()):
                h.update(key.encode())
                h.update(value.numpy().tobytes())
    h.update(repr(trainer.episodes).encode())
    return h.hexdigest()[:16]


def main() -> None:
    flat_steps, hier_steps = (int(v) for v in sys.argv[1:3])
    torch.set_num_threads(1)
    flat = make_trainer("plank", flat_steps, [], "true", batched=True)
    flat.run()
    hier = make_trainer("plank", hier_steps, HIERARCHICAL_OPTIONS, "shaping", extra=EXTENSIONS)
    hier.run()
    out = {
        "task": "plank",
        "flat": {"steps": flat.step, "digest": digest(flat)},
        "hierarchical": {"steps": hier.step, "digest": digest(hier)},
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
