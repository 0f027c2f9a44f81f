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
STUCK = "stuck"
"""A fourth mode: 5 bits, the primitive actions applied since the observation last changed
(all zero right after it changed): the agent's memory of what it already tried where it stands."""


def patch_stuck() -> None:
    """``World.observe`` appends the ``stuck`` bits; the no-op mask compares the 2091 values."""
    from optlib.adaptation import noop as noop_mod

    observe, apply = craft_world.World.observe, craft_world.World.apply
    tried: dict[int, int] = {}  # id(world) -> bitmask of actions tried since the obs changed

    def apply_and_remember(self, a):
        before = observe(self)
        out = apply(self, a)
        same = np.array_equal(before, observe(self))
        tried[id(self)] = (tried.get(id(self), 0) | (1 << int(a))) if same else 0
        return out

    def observe_more(self):
        o = observe(self)
        bits = tried.get(id(self), 0)
        f = np.array([(bits >> i) & 1 for i in range(5)], dtype=o.dtype)
        return np.concatenate([o, f])

    def copy_forgets(world_copy):
        def copy(self):
            w = world_copy(self)
            tried[id(w)] = tried.get(id(self), 0)
            return w

        return copy

    def reset_forgets(world_init):
        def init(self, *args, **kwargs):
            tried.pop(id(self), None)
            world_init(self, *args, **kwargs)

        return init

    update = noop_mod.RepeatedNoop.update

    def update_on_the_world(self, actions, before, after, ended):
        n = craft_env.obs_dim(41) - 5
        return update(self, actions, np.asarray(before)[..., :n], np.asarray(after)[..., :n], ended)

    craft_world.World.apply = apply_and_remember
    craft_world.World.observe = observe_more
    craft_world.World.copy = copy_forgets(craft_world.World.copy)
    craft_world.World.__init__ = reset_forgets(craft_world.World.__init__)
    noop_mod.RepeatedNoop.update = update_on_the_world
    obs_dim = craft_env.obs_dim
    craft_env.obs_dim = lambda n: obs_dim(n) + 5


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
    if mode not in MODES and mode != STUCK:
        raise SystemExit(f"MODE must be one of {', '.join([*MODES, STUCK])}")
    seed = int(sys.argv[6]) if len(sys.argv) > 6 else 0
    overrides = preset(preset_name, "craftworld")
    overrides.update(json.loads(sys.argv[7]) if len(sys.argv) > 7 else {})
    patch_stuck() if mode == STUCK else patch(mode)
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
