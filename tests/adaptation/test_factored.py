"""The factored base network (``base_factored``): its weight is the product of the factors,
slot by slot; it learns through them; the library stores the plain layer it computes (an
annexed option is the same function); envs without slots refuse it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optlib.adaptation.agent import AugmentedAgent
from optlib.adaptation.config import for_env
from optlib.adaptation.networks import (
    FactoredLinear,
    SymmetricMLP,
    mlp_from_numpy,
    numpy_state_dict,
)
from optlib.core.errors import InvalidInputError
from optlib.envs.craftworld import api

OBS_PERMS, ACT_PERMS = api.symmetries()


def agent(**extra) -> AugmentedAgent:
    torch.manual_seed(0)
    cfg = for_env("craftworld", options=["get_wood"], base_factored=True, **extra)
    return AugmentedAgent(cfg, api.OBS_DIM, api.N_ACTIONS)


def observations(n: int = 4) -> torch.Tensor:
    env = api.make_env("bridge")
    rows = [env.reset(seed=seed)[0] for seed in range(n)]
    return torch.from_numpy(np.stack(rows).astype(np.float32))


def test_the_weight_is_the_product_of_the_factors_slot_by_slot():
    kinds, groups, rest = api.obs_slots()
    assert kinds * sum(groups) + rest == api.OBS_DIM
    layer = agent().base_actor.net[0]
    assert isinstance(layer, FactoredLinear)
    w = layer.w_in.detach()
    # local cell 7, kind 3: the local group's embedding of kind 3 through cell 7's mix
    want = layer.embed[0][3] @ layer.mix[7]
    torch.testing.assert_close(w[7 * kinds + 3], want.detach())
    # pooled block 2 (slot 27), kind 40: the pooled group's embedding
    want = layer.embed[1][40] @ layer.mix[groups[0] + 2]
    torch.testing.assert_close(w[(groups[0] + 2) * kinds + 40], want.detach())
    torch.testing.assert_close(w[sum(groups) * kinds :], layer.mix_rest.detach())  # inventory
    # the network is the plain MLP with that weight as its first layer
    a = agent()
    x = observations(2)
    first = a.base_actor.net[0]
    with torch.no_grad():
        plain = a.base_actor.net[1:](x @ first.w_in + first.bias)
        torch.testing.assert_close(a.base_actor(x), plain)


def test_it_stays_symmetric_and_learns_through_the_factors():
    from optlib.adaptation.trainer import Trainer

    t = Trainer(
        for_env(
            "craftworld",
            options=["get_wood"],
            base_symmetric=True,
            base_factored=True,
            total_steps=400,
            eval_episodes=0,
            log_every=400,
            checkpoint_every=0,
        )
    )
    layer = t.agent.base_actor.net[0]
    before = [p.detach().clone() for p in layer.parameters()]
    t.run()
    after = list(layer.parameters())
    assert all(not torch.equal(b, p) for b, p in zip(before, after, strict=True))
    assert isinstance(t.agent.base_actor, SymmetricMLP)
    x = observations(2)
    with torch.no_grad():
        xg = x[:, torch.from_numpy(OBS_PERMS[6])]
        torch.testing.assert_close(t.agent.base_actor(xg)[:, ACT_PERMS[6]], t.agent.base_actor(x))


def test_the_cached_weight_follows_an_optimizer_step():
    a = agent()
    x = observations(3)
    with torch.no_grad():
        first = a.base_actor.act_forward(x).clone()
    a.base_actor(x).sum().backward()
    torch.optim.SGD(a.base_actor.parameters(), lr=0.5).step()
    with torch.no_grad():
        moved = a.base_actor.act_forward(x)
        torch.testing.assert_close(moved, a.base_actor(x))
    assert not torch.allclose(first, moved)


@pytest.mark.parametrize("symmetric", [False, True])
def test_the_library_stores_the_plain_layer_it_computes(symmetric):
    from optlib.adaptation.conditions import Condition
    from optlib.adaptation.neural_option import NeuralOption

    a = agent(base_symmetric=symmetric)
    state = numpy_state_dict(a.base_actor)
    assert set(state) == {f"net.{i}.{p}" for i in (0, 2, 4) for p in ("weight", "bias")}
    assert state["net.0.weight"].shape == (64, api.OBS_DIM)
    back = mlp_from_numpy(state, a.base_actor.architecture())
    x = observations(3)
    with torch.no_grad():
        torch.testing.assert_close(back(x), a.base_actor(x), rtol=1e-5, atol=1e-6)
    always = Condition.from_spec({"type": "conjunction"}, obs_dim=api.OBS_DIM)
    opt = NeuralOption(
        "o",
        state,
        initiation=always,
        termination=always,
        symmetries="craftworld" if symmetric else None,
    )
    with torch.no_grad():
        want = a.base_actor(x).numpy()
    np.testing.assert_allclose(opt.logits(x.numpy()), want, rtol=1e-5, atol=1e-6)


def test_a_checkpoint_resumes_the_factors_exactly(tmp_path):
    from optlib.adaptation.trainer import CHECKPOINT, Trainer

    cfg = for_env(
        "craftworld",
        options=["get_wood"],
        base_factored=True,
        total_steps=300,
        eval_episodes=0,
        log_every=300,
        checkpoint_every=0,
    )
    t = Trainer(cfg, out_dir=tmp_path)
    t.run()
    path = t.save_checkpoint()
    assert path is not None and path.name == CHECKPOINT
    back = Trainer.resume(path)
    for p, q in zip(
        t.agent.base_actor.parameters(), back.agent.base_actor.parameters(), strict=True
    ):
        assert torch.equal(p, q)


def test_an_env_without_slots_refuses_it():
    cfg = for_env("kitchen", options=[], base_factored=True)
    with pytest.raises(InvalidInputError, match="no observation slots"):
        AugmentedAgent(cfg, 10, 4)
    with pytest.raises(InvalidInputError, match="factored.width"):
        for_env("craftworld", base_factored=True, base_factored_width=0).validate()
