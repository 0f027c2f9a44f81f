"""Diagnostic: where CraftWorld's base network spends its steps, by distance to its target.

Trains plank [get_wood] + base with the ``tuned`` preset (seed 0, ``diagnose_loops.train``), then

1. plays evaluation world 30,000 step by step and prints each base step: the agent's cell, the
   action it played and the base policy's probabilities (DOWN UP LEFT RIGHT USE);
2. plays evaluation worlds 30,000-30,199 and counts the base network's steps taken with wood in
   hand by how far the agent then is from crafting (``use_workshop0``'s run length from there:
   1 = facing the workshop, 2 = next to it, 6 = six or more), with the solved episodes' shortest
   base part and the failed count.

Both play as in training (sampling, the no-op mask). Usage: python experiments/base_distance.py
STEPS. Prints JSON (docs/experiments.md, "The tuned preset").
"""

from __future__ import annotations

import collections
import json
import os
import sys

import numpy as np
import torch

from optlib.adaptation.collector import SingleEnvs
from optlib.adaptation.noop import RepeatedNoop
from optlib.adaptation.trainer import Trainer
from optlib.envs.craftworld.options import build_options

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from diagnose_loops import episode_count, train  # noqa: E402  (the sibling experiment script)

WOOD = 8  # kind index of wood


def episodes(trainer: Trainer, seeds: range):
    """Yield per episode ``(solved, steps)``; a step is ``(world before, smdp action, base
    probabilities or None)``. Fresh generator, the no-op mask, as in training."""
    env, agent = trainer.envs[0], trainer.agent
    rng = np.random.default_rng(5)
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        noop, done, steps, te = RepeatedNoop(1, trainer.n_primitive), False, [], False
        while not done:
            x = np.asarray(obs, np.float32)[None]
            choices, base = agent.act(
                x, rng, SingleEnvs([env], rng).option_masks(agent.n_choices), noop.masks()
            )
            action = int(agent.smdp_actions(choices, base)[0])
            probs = None
            if action >= agent.n_options:
                with torch.no_grad():
                    probs = torch.softmax(agent.base_actor(torch.from_numpy(x)), -1).numpy()[0]
            steps.append((env.state.copy(), action, probs))
            obs, _, te, tr, _ = env.step(action)
            done = bool(te or tr)
            noop.update(base, x, np.asarray(obs, np.float32)[None], [done])
        yield bool(te), steps


def main() -> None:
    trainer = train(int(sys.argv[1]))
    craft = build_options(trainer.envs[0].state.book)["use_workshop0"]
    k = trainer.agent.n_options
    _, trace = next(episodes(trainer, range(30_000, 30_001)))
    lines = [
        f"({w.y},{w.x}) {'DULRX'[a - k]} " + " ".join(f"{q:.2f}" for q in p)
        for w, a, p in trace
        if p is not None
    ]
    by_distance: collections.Counter[int] = collections.Counter()
    solved = failed = shortest = 0
    for ok, steps in episodes(trainer, range(30_000, 30_000 + episode_count(200))):
        first = None
        for w, a, _ in steps:
            if a >= k and w.inv[WOOD] > 0:
                d = craft.distance(w)
                first = d if first is None else first
                by_distance[min(d, 6)] += 1
        solved, failed = solved + ok, failed + (not ok)
        shortest += first if ok and first is not None else 0
    print(
        json.dumps(
            {
                "steps": int(sys.argv[1]),
                "trace_30000": lines,
                "base_steps_with_wood_by_distance": dict(sorted(by_distance.items())),
                "solved": solved,
                "failed": failed,
                "shortest_base_steps_solved": shortest,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
