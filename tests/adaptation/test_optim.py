"""Our RMSprop is torch.optim.RMSprop's update with a correctly rounded square root."""

import copy

import pytest
import torch

from optlib.adaptation.networks import actor
from optlib.adaptation.optim import RMSprop


class ReferenceRMSprop(torch.optim.Optimizer):
    """torch's single-tensor RMSprop step, with the square root taken in float64 and rounded."""

    def __init__(self, params, lr: float, alpha: float, eps: float) -> None:
        super().__init__(params, dict(lr=lr, alpha=alpha, eps=eps))

    @torch.no_grad()
    def step(self, closure=None):
        for group in self.param_groups:
            for p in group["params"]:
                sq = self.state[p].setdefault("square_avg", torch.zeros_like(p))
                sq.mul_(group["alpha"]).addcmul_(p.grad, p.grad, value=1 - group["alpha"])
                avg = sq.double().sqrt().float().add_(group["eps"])
                p.addcdiv_(p.grad, avg, value=-group["lr"])


def _train(make_opt, steps: int = 30) -> list[torch.Tensor]:
    torch.manual_seed(0)
    net = actor(40, 5, 16)
    opt = make_opt(net.parameters())
    g = torch.Generator().manual_seed(1)
    for _ in range(steps):
        x = (torch.rand(8, 40, generator=g) < 0.2).float()
        x[:, 30:] = 0  # inputs that never occur: their square averages stay exactly 0
        loss = net(x).logsumexp(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return [p.detach().clone() for p in net.parameters()]


SETTINGS = dict(lr=3e-4, alpha=0.99, eps=1e-5)


def test_bitwise_equal_to_torch_update_with_exact_sqrt() -> None:
    ours = _train(lambda ps: RMSprop(ps, **SETTINGS))
    ref = _train(lambda ps: ReferenceRMSprop(ps, **SETTINGS))
    for a, b in zip(ours, ref, strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("foreach", [False, True])
def test_matches_torch_rmsprop_to_rounding(foreach: bool) -> None:
    ours = _train(lambda ps: RMSprop(ps, **SETTINGS))
    ref = _train(lambda ps: torch.optim.RMSprop(ps, foreach=foreach, **SETTINGS))
    for a, b in zip(ours, ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
    untrained = _train(lambda ps: RMSprop(ps, lr=0.0))
    moved = [not torch.equal(a, b) for a, b in zip(ours, untrained, strict=True)]
    assert any(moved)  # the comparison is not between two untrained networks


def test_state_dict_round_trip_continues_identically() -> None:
    torch.manual_seed(0)
    net = actor(10, 3, 8)
    opt = RMSprop(net.parameters(), lr=1e-3, alpha=0.9, eps=1e-5)
    x = torch.rand(4, 10)
    for _ in range(3):
        opt.zero_grad()
        net(x).sum().backward()
        opt.step()
    state = copy.deepcopy(opt.state_dict())  # as a checkpoint file holds it
    assert set(state["state"][0]) == {"step", "square_avg"}
    twin = actor(10, 3, 8)
    twin.load_state_dict(net.state_dict())
    opt2 = RMSprop(twin.parameters(), lr=1e-3, alpha=0.9, eps=1e-5)
    opt2.load_state_dict(state)
    for o, n in ((opt, net), (opt2, twin)):
        o.zero_grad()
        n(x).sum().backward()
        o.step()
    for a, b in zip(net.parameters(), twin.parameters(), strict=True):
        assert torch.equal(a, b)


def test_rejects_bad_settings() -> None:
    with pytest.raises(ValueError):
        RMSprop(actor(4, 2, 4).parameters(), lr=-1.0)
