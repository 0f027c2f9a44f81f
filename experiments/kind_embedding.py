"""Experiment only: a base network whose first layer shares its weights across kinds.

The 2091 inputs are 50 cells (25 local, 25 pooled) x 41 kinds plus the inventory. A plain first
layer learns a separate weight for every (cell, kind, unit); an obstacle learnt as wood is not
learnt as iron. Here the first layer of the base actor and critic is factored as
``W[h, cell, kind] = sum_j U[h, cell, j] E[group(cell), kind, j]`` with a kind embedding ``E`` of
width D (one for the local cells, one for the pooled ones) and the inventory columns dense, so
what a kind means is learnt once for every cell. Trains plank-style rows with ``--preset tuned``
(the plain network, not the symmetric one) and prints the last-10k mean reward as JSON.

Usage: python experiments/kind_embedding.py D TASK OPTIONS STEPS [SEED]
e.g.   python experiments/kind_embedding.py 8 plank get_wood 200000 0
"""

from __future__ import annotations

import json
import sys

import numpy as np
import torch
from torch import nn

import optlib.adaptation.agent as agent_mod
from optlib.adaptation.config import for_env, preset
from optlib.adaptation.networks import MLP
from optlib.adaptation.optim import RMSprop
from optlib.adaptation.trainer import Trainer

N_KINDS, N_CELLS = 41, 50


class FactoredLinear(nn.Module):
    """``x @ W.T + b`` with ``W`` rebuilt from the factors on every call."""

    def __init__(self, dense: nn.Linear, width: int, seed: int) -> None:
        super().__init__()
        h, n = dense.weight.shape
        assert n == N_CELLS * N_KINDS + N_KINDS
        g = torch.Generator().manual_seed(1234 + seed)
        self.E = nn.Parameter(torch.randn(2, N_KINDS, width, generator=g))
        # the same scale per weight as the dense layer's orthogonal init (gain sqrt 2)
        self.U = nn.Parameter(torch.randn(h, N_CELLS, width, generator=g) * np.sqrt(2 / n / width))
        self.V = nn.Parameter(dense.weight.detach()[:, N_CELLS * N_KINDS :].clone())
        self.bias = dense.bias

    @property
    def weight(self) -> torch.Tensor:
        half = N_CELLS // 2
        per_cell = torch.cat([self.E[0].expand(half, -1, -1), self.E[1].expand(half, -1, -1)])
        w = torch.einsum("hsj,skj->hsk", self.U, per_cell).reshape(self.U.shape[0], -1)
        return torch.cat([w, self.V], 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.linear(x, self.weight, self.bias)


def main() -> None:
    width, task, options, steps = int(sys.argv[1]), sys.argv[2], sys.argv[3], int(sys.argv[4])
    seed = int(sys.argv[5]) if len(sys.argv) > 5 else 0
    init = agent_mod.AugmentedAgent.__init__

    def factored_init(self, config, obs_dim, n_primitive, **kwargs):
        init(self, config, obs_dim, n_primitive, **kwargs)
        for net in (self.base_actor, self.base_critic):
            net.net[0] = FactoredLinear(net.net[0], width, config.run.seed)
        params = list(self.base_actor.parameters()) + list(self.base_critic.parameters())
        self.base_opt = RMSprop(
            params, lr=config.base_lr, alpha=config.rms_alpha, eps=config.rms_eps
        )

    agent_mod.AugmentedAgent.__init__ = factored_init
    # MLP.act_forward reads nn.Linear layers; the factored one goes through forward
    MLP.act_forward = torch.inference_mode()(lambda self, x, cache=True: self.forward(x))
    cfg = for_env(
        "craftworld",
        task=task,
        options=options.split(","),
        total_steps=steps,
        seed=seed,
        eval_episodes=0,
        **preset("tuned", "craftworld"),
    )
    trainer = Trainer(cfg)
    trainer.run()
    reward, success, episodes = trainer.mean_reward()
    out = {"width": width, "task": task, "options": cfg.options, "seed": seed}
    out.update(mean_reward=round(reward, 3), success=round(success, 3), episodes=episodes)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
