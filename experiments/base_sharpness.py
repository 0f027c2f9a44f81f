"""Diagnostic: where plank [get_wood] + base loses reward, and whether a sharper policy helps.

Trains plank [get_wood] + base with the ``tuned`` preset (seed 0), then

* plays 300 fresh episodes (sampling, as in training) and splits the loss: the share solved,
  the mean length and reward of the solved ones, and how many episodes picked up an item the
  goal never needs (-0.3 each);
* evaluates the same agent with its base network's logits divided by a temperature
  (1, 0.5, 0.25, 0.1: sharper and sharper sampling, 300 episodes each).

Usage: python experiments/base_sharpness.py STEPS
Prints JSON (docs/experiments.md, "The tuned preset").
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from diagnose_loops import episode_count, play, train  # noqa: E402  (the sibling experiment script)


def main() -> None:
    steps = int(sys.argv[1])
    trainer = train(steps, noop_on=True)  # the tuned preset as it is
    rows = []
    for episode in play(trainer, episode_count(300)):
        stray = sum(s["reward"] < -0.2 and not s["terminated"] for s in episode)
        total = sum(s["reward"] for s in episode)
        rows.append((episode[-1]["terminated"], total, stray, episode[-1]["t"]))
    solved = [r for r in rows if r[0]]
    report = {
        "steps": steps,
        "solved": len(solved) / len(rows),
        "mean_reward": float(np.mean([r[1] for r in rows])),
        "solved_mean_reward": float(np.mean([r[1] for r in solved])) if solved else None,
        "solved_mean_length": float(np.mean([r[3] for r in solved])) if solved else None,
        "episodes_with_stray_pickups": float(np.mean([r[2] > 0 for r in rows])),
        "temperature": {},
    }
    head = trainer.agent.base_actor.net[4]
    w, b = head.weight.detach().clone(), head.bias.detach().clone()
    for temp in (1.0, 0.5, 0.25, 0.1):
        with torch.no_grad():
            head.weight.copy_(w / temp)
            head.bias.copy_(b / temp)
        metrics, _ = trainer.evaluate(episode_count(300))
        report["temperature"][str(temp)] = {
            "mean_reward": metrics["eval_mean_reward"],
            "success": metrics["eval_success_rate"],
        }
    print(json.dumps(report))


if __name__ == "__main__":
    main()
