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
import os
import sys
from collections.abc import Iterator

import numpy as np

from optlib.adaptation.collector import SingleEnvs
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


def train(steps: int, noop_on: bool = True) -> Trainer:
    """plank [get_wood] + base, the ``tuned`` preset (seed 0), with or without the no-op mask."""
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
    return trainer


def play(trainer: Trainer, episodes: int) -> Iterator[list[dict]]:
    """Fresh episodes of the trained agent (sampling, as in training), one list of steps each:
    ``y``, ``x`` (before), ``action`` (SMDP), ``unchanged`` (observation), ``reward`` (env),
    ``terminated`` (on the last step), ``t`` (the world's clock after it: primitive steps)."""
    env, agent = trainer.envs[0], trainer.agent
    rng = np.random.default_rng(5)
    noop_on = trainer.config.masks.repeated_noop
    for ep in range(episodes):
        obs, _ = env.reset(seed=10_000 + ep)
        noop = RepeatedNoop(1, trainer.n_primitive) if noop_on else None
        steps: list[dict] = []
        done = False
        while not done:
            masks = SingleEnvs([env], rng).option_masks(agent.n_choices)
            base_masks = noop.masks() if noop is not None else None
            x = np.asarray(obs, np.float32)[None]
            choices, base_actions = agent.act(x, rng, masks, base_masks)
            action = int(agent.smdp_actions(choices, base_actions)[0])
            world = env.state
            y, xpos = int(world.y), int(world.x)
            new_obs, _, terminated, truncated, info = env.step(action)
            done = bool(terminated or truncated)
            steps.append(
                dict(
                    y=y,
                    x=xpos,
                    action=action,
                    unchanged=bool(np.array_equal(new_obs, obs)),
                    reward=float(info["env_reward"]),
                    terminated=bool(terminated),
                    t=int(env.state.t),
                )
            )
            if noop is not None:
                noop.update(base_actions, x, np.asarray(new_obs, np.float32)[None], [done])
            obs = new_obs
        yield steps


def episode_count(default: int) -> int:
    """How many episodes to play: ``default``, or ``OPTLIB_EXPERIMENT_EPISODES`` (the CI's tiny
    budget, tests/experiments)."""
    return int(os.environ.get("OPTLIB_EXPERIMENT_EPISODES", default))


def main() -> None:
    steps = int(sys.argv[1])
    noop_on = len(sys.argv) > 2 and sys.argv[2] == "noop"
    trainer = train(steps, noop_on)
    kinds: collections.Counter[str] = collections.Counter()
    for episode in play(trainer, episode_count(200)):
        last = [(s["y"], s["x"], s["action"], s["unchanged"]) for s in episode[-12:]]
        kinds["success" if episode[-1]["terminated"] else failure_kind(last)] += 1
    print(json.dumps({"steps": steps, "mask_repeated_noop": noop_on, **kinds}))


if __name__ == "__main__":
    main()
