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
import sys

import numpy as np
import torch

from optlib.adaptation.config import for_env, preset
from optlib.adaptation.noop import RepeatedNoop
from optlib.adaptation.trainer import Trainer


def episodes(trainer: Trainer, n: int) -> list[tuple[bool, float, int, int]]:
    """(solved, env reward, stray pick-ups, length) of ``n`` fresh episodes."""
    env, agent = trainer.envs[0], trainer.agent
    rng = np.random.default_rng(5)
    out = []
    for ep in range(n):
        obs, _ = env.reset(seed=10_000 + ep)
        noop = RepeatedNoop(1, trainer.n_primitive)
        done = terminated = False
        total, stray = 0.0, 0
        while not done:
            x = np.asarray(obs, np.float32)[None]
            choices, base_actions = agent.act(x, rng, trainer.choice_masks([env]), noop.masks())
            action = int(agent.smdp_actions(choices, base_actions)[0])
            obs_next, _, terminated, truncated, info = env.step(action)
            reward = float(info["env_reward"])
            stray += int(reward < -0.2 and not terminated)
            total += reward
            done = bool(terminated or truncated)
            noop.update(base_actions, x, np.asarray(obs_next, np.float32)[None], [done])
            obs = obs_next
        out.append((bool(terminated), total, stray, int(env.state.t)))
    return out


def main() -> None:
    steps = int(sys.argv[1])
    cfg = for_env(
        "craftworld",
        task="plank",
        options=["get_wood"],
        total_steps=steps,
        eval_episodes=0,
        **preset("tuned", "craftworld"),
    )
    trainer = Trainer(cfg)
    trainer.run()
    rows = episodes(trainer, 300)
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
        metrics, _ = trainer.evaluate(300)
        report["temperature"][str(temp)] = {
            "mean_reward": metrics["eval_mean_reward"],
            "success": metrics["eval_success_rate"],
        }
    print(json.dumps(report))


if __name__ == "__main__":
    main()
