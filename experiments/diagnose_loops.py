"""Diagnostic: how CraftWorld's base network fails - loops on an unchanged observation.

Trains plank [get_wood] + base with the ``tuned`` preset, with or without the repeated-no-op mask
(``mask_repeated_noop``), then plays 200 fresh episodes with the trained agent (sampling, as in
training) and sorts the failed ones by how their last 12 decisions look:

* ``repeat``: the same primitive action, leaving the observation unchanged, at least 6 times
  in a row (pushing into a wall, USE on nothing);
* ``oscillate``: the agent only visits 1-3 cells;
* ``other``: anything else (wandering, stray pick-ups).

Usage: python experiments/diagnose_loops.py STEPS [noop]
Prints the success count and the failure kinds as JSON (docs/adaptation.md, "Masks").
"""

from __future__ import annotations

import collections
import json
import sys

import numpy as np

from optlib.adaptation.config import for_env, preset
from optlib.adaptation.noop import RepeatedNoop
from optlib.adaptation.trainer import Trainer


def failure_kind(steps: list[tuple[int, int, int, bool]]) -> str:
    """``steps``: (y, x, smdp action, observation unchanged) of an episode's last decisions."""
    run = 0
    for i in range(len(steps) - 1, 0, -1):
        if steps[i][2] == steps[i - 1][2] and steps[i - 1][3]:
            run += 1
        else:
            break
    if run >= 5:
        return "repeat"
    if len({(y, x) for y, x, _, _ in steps}) <= 3:
        return "oscillate"
    return "other"


def main() -> None:
    steps = int(sys.argv[1])
    noop_on = len(sys.argv) > 2 and sys.argv[2] == "noop"
    overrides = preset("tuned", "craftworld")
    overrides["mask_repeated_noop"] = noop_on
    cfg = for_env(
        "craftworld",
        task="plank",
        options=["get_wood"],
        total_steps=steps,
        eval_episodes=0,
        **overrides,
    )
    trainer = Trainer(cfg)
    trainer.run()
    env, agent = trainer.envs[0], trainer.agent
    rng = np.random.default_rng(5)
    kinds: collections.Counter[str] = collections.Counter()
    for ep in range(200):
        obs, _ = env.reset(seed=10_000 + ep)
        noop = RepeatedNoop(1, trainer.n_primitive) if noop_on else None
        last: collections.deque = collections.deque(maxlen=12)
        done = terminated = False
        while not done:
            masks = trainer.choice_masks([env])
            base_masks = noop.masks() if noop is not None else None
            x = np.asarray(obs, np.float32)[None]
            choices, base_actions = agent.act(x, rng, masks, base_masks)
            action = int(agent.smdp_actions(choices, base_actions)[0])
            world = env.state
            y, xpos = int(world.y), int(world.x)
            new_obs, _, terminated, truncated, _ = env.step(action)
            unchanged = bool(np.array_equal(new_obs, obs))
            last.append((y, xpos, action, unchanged))
            done = bool(terminated or truncated)
            if noop is not None:
                noop.update(base_actions, x, np.asarray(new_obs, np.float32)[None], [done])
            obs = new_obs
        kinds["success" if terminated else failure_kind(list(last))] += 1
    print(json.dumps({"steps": steps, "mask_repeated_noop": noop_on, **kinds}))


if __name__ == "__main__":
    main()
