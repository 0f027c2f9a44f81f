"""Experiment only: does forbidding an immediate step back cut the base network's loops?

The tuned preset's no-op mask (``adaptation.noop``) removes the action that just left the
observation unchanged. Most failed episodes then end going back and forth between a few cells.
This patch also masks, after a move that changed the observation, the move straight back (UP
after DOWN, LEFT after RIGHT), for one decision. It never traps the agent: a bump into a
dead end's walls changes nothing, so the next decision may step back. Trains once with
``--preset tuned`` plus the JSON overrides and prints the last-10k mean reward as JSON.

Usage: python experiments/backtrack_mask.py TASK OPTIONS STEPS [SEED] ['{json}']
e.g.   python experiments/backtrack_mask.py plank get_wood 200000 0 '{"base_symmetric": true}'
"""

from __future__ import annotations

import json
import sys

import numpy as np

from optlib.adaptation import noop as noop_mod
from optlib.adaptation.config import for_env, preset
from optlib.adaptation.trainer import Trainer

BACK = np.array([1, 0, 3, 2, -1, -1])
"""The move back from each action (DOWN, UP, LEFT, RIGHT, USE; index -1 = none)."""


def update(self, actions, before, after, ended):
    a = np.asarray(actions, dtype=np.int64)
    same = (np.asarray(before) == np.asarray(after)).all(axis=-1)
    live = (a >= 0) & ~np.asarray(ended, dtype=bool)
    self.last = np.where(live & same, a, np.where(live & ~same, BACK[a], -1))


def main() -> None:
    task, options, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
    seed = int(sys.argv[4]) if len(sys.argv) > 4 else 0
    overrides = preset("tuned", "craftworld")
    overrides.update(json.loads(sys.argv[5]) if len(sys.argv) > 5 else {})
    noop_mod.RepeatedNoop.update = update
    cfg = for_env(
        "craftworld",
        task=task,
        options=options.split(","),
        total_steps=steps,
        seed=seed,
        eval_episodes=0,
        **overrides,
    )
    trainer = Trainer(cfg)
    trainer.run()
    reward, success, episodes = trainer.mean_reward()
    out = {"task": task, "options": cfg.options, "seed": seed, "overrides": sys.argv[5:]}
    out.update(mean_reward=round(reward, 3), success=round(success, 3), episodes=episodes)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
