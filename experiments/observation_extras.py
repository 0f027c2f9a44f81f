"""Experiment only: does the base network learn better if it sees more than the 2091 values?

Appends to every CraftWorld observation (for this process only; the product keeps the thesis's
2091-value observation) one of:

* ``facing``: a one-hot of the agent's facing (4 values);
* ``last``: a one-hot of the last primitive action the world applied (5 values; all zero at an
  episode's start);
* ``last+facing``: both (9 values).

then trains the augmented agent once and prints the mean episode reward and success over the
last 10k steps as JSON (docs/experiments.md, the sweep behind the tuned preset).

Usage: python experiments/observation_extras.py MODE TASK OPTIONS STEPS PRESET [SEED] ['{json}']
e.g.   python experiments/observation_extras.py last plank get_wood 200000 tuned
The optional JSON holds further config overrides (after the preset).
"""

from __future__ import annotations

import json
import sys

import numpy as np

import optlib.envs.craftworld.env as craft_env
import optlib.envs.craftworld.world as craft_world
from optlib.adaptation.config import for_env, preset
from optlib.adaptation.trainer import Trainer

MODES = {"facing": (False, True), "last": (True, False), "last+facing": (True, True)}


def patch(mode: str) -> None:
    """Make ``World.observe`` append the extras and the env's observation space match."""
    last_on, facing_on = MODES[mode]
    extra = (5 if last_on else 0) + (4 if facing_on else 0)
    observe, apply = craft_world.World.observe, craft_world.World.apply
    last: dict[int, int] = {}  # World has __slots__: keep each world's last action by id

    def apply_and_remember(self, a):
        last[id(self)] = int(a)
        return apply(self, a)

    def observe_more(self):
        o = observe(self)
        f = np.zeros(extra, dtype=o.dtype)
        if last_on and last.get(id(self), -1) >= 0:
            f[last[id(self)]] = 1
        if facing_on:
            f[(5 if last_on else 0) + self.facing] = 1
        return np.concatenate([o, f])

    def reset_forgets(world_init):
        def init(self, *args, **kwargs):
            world_init(self, *args, **kwargs)
            last.pop(id(self), None)  # a new world reusing an old one's id starts fresh

        return init

    craft_world.World.apply = apply_and_remember
    craft_world.World.observe = observe_more
    craft_world.World.__init__ = reset_forgets(craft_world.World.__init__)
    obs_dim = craft_env.obs_dim
    craft_env.obs_dim = lambda n: obs_dim(n) + extra


def main() -> None:
    mode, task, options, steps, preset_name = sys.argv[1:6]
    if mode not in MODES:
        raise SystemExit(f"MODE must be one of {', '.join(MODES)}")
    seed = int(sys.argv[6]) if len(sys.argv) > 6 else 0
    overrides = preset(preset_name, "craftworld")
    overrides.update(json.loads(sys.argv[7]) if len(sys.argv) > 7 else {})
    patch(mode)
    cfg = for_env(
        "craftworld",
        task=task,
        options=options.split(","),
        total_steps=int(steps),
        seed=seed,
        eval_episodes=0,
        **overrides,
    )
    trainer = Trainer(cfg)
    trainer.run()
    reward, success, episodes = trainer.mean_reward()
    print(
        json.dumps(
            {
                "mode": mode,
                "task": task,
                "options": cfg.options,
                "seed": seed,
                "obs_dim": trainer.obs_dim,
                "mean_reward": round(reward, 3),
                "success": round(success, 3),
                "episodes": episodes,
            }
        )
    )


if __name__ == "__main__":
    main()
