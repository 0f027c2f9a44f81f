"""Diagnostic: why the base network does not learn CraftWorld's plank [get_wood] + base.

Two changes that the product does NOT make, each switched on from the command line, to see
which part of the problem stops learning (see docs/experiments.md, "Why the base rows stay at 0"):

* ``mask``: the high level may not pick ``get_wood`` while wood is held, so after one
  ``get_wood`` the base network has control until the episode ends (it gets every decision);
* ``nopen``: as ``mask``, and the -0.3 penalty for unneeded pick-ups is switched off.

Usage: python experiments/diagnose_base_trap.py mask|nopen STEPS ['{"base_lr": 0.001}']
Prints (training step, mean episode reward, success rate) over training and the last 10k steps.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import torch

from optlib.adaptation import agent as agent_mod
from optlib.adaptation.config import for_env
from optlib.adaptation.trainer import Trainer
from optlib.envs.craftworld import api


def main() -> None:
    variant, steps = sys.argv[1], int(sys.argv[2])
    extra = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
    if variant not in ("mask", "nopen"):
        raise SystemExit("variant must be mask or nopen")
    if variant == "nopen":
        import optlib.envs.craftworld.world as world

        world.PENALTY = 0.0
    wood = api.obs_feature_names().index("inventory.wood")

    @torch.no_grad()
    def act(self, obs, rng):  # the high level with get_wood (choice 0) masked while wood is held
        x = torch.from_numpy(obs)
        logits = self.high_actor(x)
        logits[torch.from_numpy(obs[:, wood] > 0), 0] = -1e9
        choices = agent_mod.sample_categorical(torch.softmax(logits, -1).numpy(), rng)
        base_actions = np.full(len(obs), -1, dtype=np.int64)
        picked = choices == self.base_index
        if picked.any():
            bp = torch.softmax(self.base_actor(x[torch.from_numpy(picked)]), -1).numpy()
            base_actions[picked] = agent_mod.sample_categorical(bp, rng)
        return choices, base_actions

    agent_mod.AugmentedAgent.act = act
    cfg = for_env("craftworld", task="plank", options=["get_wood"], total_steps=steps, **extra)
    trainer = Trainer(cfg)
    trainer.run()
    eps = trainer.episodes
    for k in range(0, len(eps), max(1, len(eps) // 10)):
        window = eps[k : k + 200]
        print(
            window[0][0],
            round(float(np.mean([e[1] for e in window])), 3),
            round(float(np.mean([e[2] for e in window])), 3),
        )
    print("last 10k steps (mean reward, success, episodes):", trainer.mean_reward())


if __name__ == "__main__":
    main()
