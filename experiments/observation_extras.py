"""Experiment only: does the base network learn better if it sees more than the 2091 values?

Appends to every CraftWorld observation (for this process only; the product keeps the thesis's
2091-value observation) one of:

* ``facing``: a one-hot of the agent's facing (4 values);
* ``last``: a one-hot of the last primitive action the world applied (5 values; all zero at an
  episode's start);
* ``last+facing``: both (9 values);
* ``stuck``: the primitive actions tried since the observation last changed (5 bits);
* ``visits``: how often the agent has stood on its cell this episode (3 thermometer bits);
* ``windowR`` (R = 1..11): the exact cells of the (2R+1) x (2R+1) window around the agent, a
  one-hot of each cell's kind (cells outside the grid all zero). ``window11`` sees the whole
  grid from anywhere, where the 2091 values blur all but the 5 x 5 cells around the agent.

then trains the augmented agent once and prints the mean episode reward and success over the
last 10k steps as JSON (docs/experiments.md, the sweep behind the tuned preset).

Usage: python experiments/observation_extras.py MODE TASK OPTIONS STEPS PRESET [SEED] ['{json}']
e.g.   python experiments/observation_extras.py last plank get_wood 200000 tuned
The optional JSON holds further config overrides (after the preset).
"""

from __future__ import annotations

import copy as copy_module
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
VISITS = "visits"
"""A fifth mode: 3 bits, a thermometer of how often the agent has stood on its cell this episode
(at least 2, 3, 4 times): the memory that a cycle needs to be noticed."""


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
    symmetric_extras(last_on, facing_on)


def symmetric_extras(last_on: bool, facing_on: bool) -> None:
    """Extend the family's symmetries (``base_symmetric``) over the appended values: a one-hot of
    an action or of the facing turns with the world as the actions do (``act_perms``)."""
    import optlib.envs.craftworld.api as craft_api

    symmetries = craft_api.symmetries

    def extended() -> tuple[np.ndarray, np.ndarray]:
        obs_perms, act_perms = symmetries()
        blocks = []
        start = obs_perms.shape[1]
        for on, n in ((last_on, 5), (facing_on, 4)):
            if on:
                block = np.empty((len(act_perms), n), dtype=obs_perms.dtype)
                for g, acts in enumerate(act_perms):
                    block[g, acts[:n]] = start + np.arange(n)  # x_g[acts[a]] = x[a]
                blocks.append(block)
                start += n
        return np.concatenate([obs_perms, *blocks], axis=1), act_perms

    craft_api.symmetries = extended


def patch_memory(extra: int, remember, features) -> None:
    """A per-world memory appended to the observation: after each primitive step
    ``memory = remember(world, action, obs_before, obs_after, memory)`` (None at a world's
    start), and ``World.observe`` appends ``features(world, memory)`` (``extra`` values). Copies
    of a world (the options' simulations) carry the memory; the no-op mask compares only the
    2091 values of the world itself."""
    from optlib.adaptation import noop as noop_mod

    observe, apply = craft_world.World.observe, craft_world.World.apply
    world_copy, world_init = craft_world.World.copy, craft_world.World.__init__
    memory: dict[int, object] = {}  # World has __slots__: keep each world's memory by id

    def apply_and_remember(self, a):
        before = observe(self)
        out = apply(self, a)
        memory[id(self)] = remember(self, int(a), before, observe(self), memory.get(id(self)))
        return out

    def observe_more(self):
        o = observe(self)
        return np.concatenate([o, np.asarray(features(self, memory.get(id(self))), o.dtype)])

    def copy(self):
        w = world_copy(self)
        memory[id(w)] = copy_module.deepcopy(memory.get(id(self)))
        return w

    def init(self, *args, **kwargs):
        memory.pop(id(self), None)  # a new world reusing an old one's id starts fresh
        world_init(self, *args, **kwargs)

    update = noop_mod.RepeatedNoop.update
    n_world = craft_env.obs_dim(41)

    def update_on_the_world(self, actions, before, after, ended):
        cut = lambda x: np.asarray(x)[..., :n_world]  # noqa: E731
        return update(self, actions, cut(before), cut(after), ended)

    craft_world.World.apply = apply_and_remember
    craft_world.World.observe = observe_more
    craft_world.World.copy = copy
    craft_world.World.__init__ = init
    noop_mod.RepeatedNoop.update = update_on_the_world
    obs_dim = craft_env.obs_dim
    craft_env.obs_dim = lambda n: obs_dim(n) + extra


def _tried(world, a, before, after, bits):
    return ((bits or 0) | (1 << a)) if np.array_equal(before, after) else 0


def _counted(world, a, before, after, cells):
    cells = cells or {}
    cells[(world.y, world.x)] = cells.get((world.y, world.x), 0) + 1
    return cells


MEMORIES = {
    STUCK: (5, _tried, lambda w, bits: [((bits or 0) >> i) & 1 for i in range(5)]),
    VISITS: (
        3,
        _counted,
        lambda w, cells: [(cells or {}).get((w.y, w.x), 0) >= k for k in (2, 3, 4)],
    ),
}


def window(radius: int, n_kinds: int = 41) -> tuple[int, object, object]:
    """``patch_memory`` arguments for mode ``window<radius>`` (no memory: the world itself)."""
    side = 2 * radius + 1
    size = craft_world.SIZE

    def features(w, _memory):
        pad = np.zeros((size + 2 * radius, size + 2 * radius), dtype=np.int64)
        pad[radius : radius + size, radius : radius + size] = w.grid
        codes = pad[w.y : w.y + side, w.x : w.x + side].ravel()
        out = np.zeros((side * side, n_kinds + 1), dtype=np.uint8)
        out[np.arange(side * side), codes] = 1
        return out[:, 1:].ravel()

    return side * side * n_kinds, lambda *a: None, features


def main() -> None:
    mode, task, options, steps, preset_name = sys.argv[1:6]
    if mode.startswith("window") and mode[6:].isdigit():
        MEMORIES[mode] = window(int(mode[6:]))
    if mode not in MODES and mode not in MEMORIES:
        raise SystemExit(f"MODE must be one of {', '.join([*MODES, *MEMORIES])}")
    seed = int(sys.argv[6]) if len(sys.argv) > 6 else 0
    overrides = preset(preset_name, "craftworld")
    overrides.update(json.loads(sys.argv[7]) if len(sys.argv) > 7 else {})
    if mode in MEMORIES:
        patch_memory(*MEMORIES[mode])
    else:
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
    stats = trainer.window_stats()
    print(
        json.dumps(
            {
                "mode": mode,
                "task": task,
                "options": cfg.options,
                "seed": seed,
                "obs_dim": trainer.obs_dim,
                "mean_reward": round(reward, 3),
                "rav": round(stats["mean_rav"], 4),
                "success": round(success, 4),
                "solved_steps": round(stats["solved_steps"], 2),
                "episodes": episodes,
            }
        )
    )


if __name__ == "__main__":
    main()
