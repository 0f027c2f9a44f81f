"""The symmetric base network (``base_symmetric``): equivariant actor, invariant critic, the
plain MLP's state dict, rebuilt from its architecture; envs without symmetries refuse it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optlib.adaptation.agent import AugmentedAgent
from optlib.adaptation.config import for_env
from optlib.adaptation.networks import (
    MLP,
    SymmetricMLP,
    first_layer,
    mlp_from_numpy,
    numpy_state_dict,
)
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


def test_the_annexed_option_computes_the_trained_networks_logits():
    """NeuralOption's numpy forward (the touched inputs only, all views in one product) is the
    SymmetricMLP it was packaged from, for one observation and a batch."""
    from optlib.adaptation.conditions import Condition
    from optlib.adaptation.neural_option import NeuralOption

    a = agent()
    always = Condition.from_spec({"type": "conjunction"}, obs_dim=api.OBS_DIM)
    opt = NeuralOption(
        "o",
        numpy_state_dict(a.base_actor),
        initiation=always,
        termination=always,
        symmetries="craftworld",
    )
    x = observations(4)
    with torch.no_grad():
        want = a.base_actor(x).numpy()
    np.testing.assert_allclose(opt.logits(x.numpy()), want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(opt.logits(x[1].numpy()), want[1], rtol=1e-5, atol=1e-6)
    assert opt.logits(np.zeros(api.OBS_DIM, np.float32)).shape == (api.N_ACTIONS,)  # touches none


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


@pytest.mark.parametrize("key", ["base_symmetric", "high_symmetric"])
def test_an_env_without_symmetries_refuses_it(key):
    cfg = for_env("kitchen", options=[], **{key: True})
    with pytest.raises(InvalidInputError, match="no symmetries"):
        AugmentedAgent(cfg, 10, 4)


def test_the_symmetric_high_level_is_invariant():
    """``high_symmetric``: the high level's choice and value are the same in every view (an
    option is no direction); the base network stays plain unless asked (resuming it:
    tests/adaptation/test_resume.py)."""
    torch.manual_seed(0)
    cfg = for_env("craftworld", options=["get_wood"], high_symmetric=True)
    a = AugmentedAgent(cfg, api.OBS_DIM, api.N_ACTIONS)
    assert isinstance(a.high_actor, SymmetricMLP) and isinstance(a.high_critic, SymmetricMLP)
    assert not isinstance(a.base_actor, SymmetricMLP)
    x = observations()
    with torch.no_grad():
        logits, value = a.high_actor(x), a.high_critic(x)
        for g in range(8):
            xg = x[:, torch.from_numpy(OBS_PERMS[g])]
            torch.testing.assert_close(a.high_actor(xg), logits)
            torch.testing.assert_close(a.high_critic(xg), value)


def reference_forward(net: MLP, x: torch.Tensor) -> torch.Tensor:
    """The network as first written: every view of every row by advanced indexing, dense
    products over all 2,091 inputs (the oracle for the touched-columns product)."""
    if not isinstance(net, SymmetricMLP):
        return net.net(x)
    G, B = net.obs_perms.shape[0], x.shape[0]
    views = x[:, net.obs_perms.reshape(-1)].reshape(B, G, -1).transpose(0, 1)
    out = net.net(views.reshape(G * B, -1)).reshape(G, B, -1)
    if net.out_perms is not None:
        out = torch.gather(out, 2, net.out_perms[:, None, :].expand(G, B, -1))
    return out.mean(0)


@pytest.mark.parametrize("which", ["base_actor", "base_critic", "high_actor", "high_critic"])
def test_outputs_and_gradients_are_the_dense_reference(which):
    """Only the columns a batch touches enter the products: same function, same gradients
    (to float rounding: the sums run in another order)."""
    net = getattr(agent(), which)
    x = observations(7)
    grads = []
    for forward in (net.forward, lambda x, net=net: reference_forward(net, x)):
        net.zero_grad(set_to_none=True)
        out = forward(x)
        (out * torch.linspace(-1, 1, out.numel()).reshape(out.shape)).sum().backward()
        grads.append((out.detach(), [p.grad.clone() for p in net.parameters()]))
    torch.testing.assert_close(grads[0][0], grads[1][0], rtol=1e-5, atol=1e-6)
    for g, h in zip(grads[0][1], grads[1][1], strict=True):
        torch.testing.assert_close(g, h, rtol=1e-5, atol=1e-6)


def test_first_layer_skips_exactly_the_untouched_columns():
    """Columns no row touches contribute exactly nothing, and their weights get no gradient;
    negative and fractional inputs count as touched (a nonzero test, not a sum)."""
    torch.manual_seed(1)
    w = torch.randn(6, 3, requires_grad=True)
    b = torch.zeros(3)
    x = torch.tensor([[0.0, -1.5, 0.0, 0.0, 2.0, 0.0], [0.0, 0.5, 0.0, 0.0, 0.0, 0.0]])
    out = first_layer(x, w, b)
    torch.testing.assert_close(out, x @ w)
    out.sum().backward()
    assert torch.count_nonzero(w.grad[[0, 2, 3, 5]]) == 0
    assert torch.count_nonzero(w.grad[[1, 4]]) == 6
    x2 = x.clone()
    x2[0, 0] = 1.0  # same shape, a new tensor: its own columns, not the cached ones
    torch.testing.assert_close(first_layer(x2, w, b), x2 @ w)
