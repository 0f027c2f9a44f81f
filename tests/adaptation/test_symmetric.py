"""The symmetric base network (``base_symmetric``): equivariant actor, invariant critic, the
plain MLP's state dict, rebuilt from its architecture; envs without symmetries refuse it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optlib.adaptation.agent import AugmentedAgent
from optlib.adaptation.config import for_env
from optlib.adaptation.networks import SymmetricMLP, mlp_from_numpy, numpy_state_dict
from optlib.core.errors import InvalidInputError
from optlib.envs.craftworld import api

OBS_PERMS, ACT_PERMS = api.symmetries()


def agent() -> AugmentedAgent:
    torch.manual_seed(0)
    cfg = for_env("craftworld", options=["get_wood"], base_symmetric=True)
    return AugmentedAgent(cfg, api.OBS_DIM, api.N_ACTIONS)


def observations(n: int = 6) -> torch.Tensor:
    rows = []
    for seed in range(n):
        env = api.make_env("bridge")
        obs, _ = env.reset(seed=seed)
        rows.append(obs)
    return torch.from_numpy(np.stack(rows).astype(np.float32))


def test_the_actor_is_equivariant_and_the_critic_invariant():
    a = agent()
    assert isinstance(a.base_actor, SymmetricMLP) and a.fused is None
    x = observations()
    with torch.no_grad():
        logits, value = a.base_actor(x), a.base_critic(x)
        for g in range(8):
            xg = x[:, torch.from_numpy(OBS_PERMS[g])]
            # action a in the world is action ACT_PERMS[g][a] in its image
            torch.testing.assert_close(a.base_actor(xg)[:, ACT_PERMS[g]], logits)
            torch.testing.assert_close(a.base_critic(xg), value)
    torch.testing.assert_close(a.base_actor.act_forward(x), logits)


def test_state_dict_is_the_plain_mlps_and_the_architecture_rebuilds_it():
    a = agent()
    arch = a.base_actor.architecture()
    assert arch["symmetries"] == "craftworld" and arch["equivariant_outputs"] is True
    state = numpy_state_dict(a.base_actor)
    assert set(state) == {f"net.{i}.{p}" for i in (0, 2, 4) for p in ("weight", "bias")}
    back = mlp_from_numpy(state, arch)
    x = observations(3)
    with torch.no_grad():
        torch.testing.assert_close(back(x), a.base_actor(x))
    critic = mlp_from_numpy(numpy_state_dict(a.base_critic), a.base_critic.architecture())
    assert critic.out_perms is None


def test_an_update_learns_and_keeps_it_symmetric():
    from optlib.adaptation.trainer import Trainer

    t = Trainer(
        for_env(
            "craftworld",
            options=["get_wood"],
            base_symmetric=True,
            total_steps=500,
            eval_episodes=0,
            log_every=500,
            checkpoint_every=0,
        )
    )
    before = [p.detach().clone() for p in t.agent.base_actor.parameters()]
    t.run()
    after = list(t.agent.base_actor.parameters())
    assert any(not torch.equal(b, p) for b, p in zip(before, after, strict=True))
    x = observations(2)
    with torch.no_grad():
        xg = x[:, torch.from_numpy(OBS_PERMS[5])]
        torch.testing.assert_close(t.agent.base_actor(xg)[:, ACT_PERMS[5]], t.agent.base_actor(x))


def test_an_env_without_symmetries_refuses_it():
    cfg = for_env("kitchen", options=[], base_symmetric=True)
    with pytest.raises(InvalidInputError, match="no symmetries"):
        AugmentedAgent(cfg, 10, 4)
