"""The agent's networks: tanh MLPs ``in x 64 x 64 x out`` (the thesis's architecture)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch
from torch import nn


class MLP(nn.Module):
    """``in x hidden x hidden x out`` with tanh, orthogonal init as Stable-Baselines3's A2C."""

    def __init__(
        self,
        n_in: int,
        n_out: int,
        hidden: int = 64,
        out_gain: float = 1.0,
        input_major: bool = False,
    ) -> None:
        super().__init__()
        self.n_in, self.n_out, self.hidden = int(n_in), int(n_out), int(hidden)
        self.net = nn.Sequential(
            nn.Linear(n_in, hidden),
            nn.Tanh(),
            nn.Linear(hidden, hidden),
            nn.Tanh(),
            nn.Linear(hidden, n_out),
        )
        # Orthogonal init: sqrt(2) on hidden layers, small on the policy head so that the first
        # policy is near uniform (SB3 uses 0.01 for actors, 1 for critics).
        for i, layer in enumerate(m for m in self.net if isinstance(m, nn.Linear)):
            gain = out_gain if i == 2 else np.sqrt(2)
            nn.init.orthogonal_(layer.weight, gain=gain)
            nn.init.zeros_(layer.bias)
        if input_major:
            # The first layer's weight [hidden, in] stored input-major (each input's weights
            # contiguous), for the fused flat A2C (adaptation.fused), which gathers and updates
            # the rows of the inputs a rollout touched in place. Values, shape and state dict
            # are a plain nn.Linear's; only float rounding of the products differs, so it is
            # not the default (every other run reproduces its recorded figures).
            first = self.net[0]
            first.weight = nn.Parameter(first.weight.detach().t().contiguous().t())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    @torch.inference_mode()
    def act_forward(self, x: torch.Tensor, cache: bool = True) -> torch.Tensor:
        """``forward`` without autograd, for acting: the same function, computed faster.

        At acting batch sizes (one row per env) ``x @ W1.T`` with the 2091-wide first layer is
        about twice as fast against a contiguous copy of ``W1.T`` as against ``W1`` itself; with
        ``cache`` the copy is kept and rebuilt whenever the optimizer has changed ``W1`` (its
        version counter), which pays off when a network acts several times per update. Equal to
        ``forward`` up to float rounding.
        """
        l1, l2, l3 = (m for m in self.net if isinstance(m, nn.Linear))
        w1 = l1.weight
        if w1.t().is_contiguous():  # input-major: the product is already the fast one
            h = torch.addmm(l1.bias, x, w1.t()).tanh_()
        elif cache:
            key = (id(w1), w1._version)
            if getattr(self, "_w1t_key", None) != key:
                self._w1t = w1.detach().t().contiguous()
                self._w1t_key = key
            h = torch.addmm(l1.bias, x, self._w1t).tanh_()
        else:
            h = torch.addmm(l1.bias, x, w1.t()).tanh_()
        h = torch.addmm(l2.bias, h, l2.weight.t()).tanh_()
        return torch.addmm(l3.bias, h, l3.weight.t())

    def architecture(self) -> dict[str, Any]:
        """What it takes to rebuild the network from its numpy state dict."""
        return {
            "type": "mlp",
            "layers": [self.n_in, self.hidden, self.hidden, self.n_out],
            "activation": "tanh",
        }


class SymmetricMLP(MLP):
    """An :class:`MLP` made equivariant under an env's symmetries (e.g. CraftWorld's 8
    reflections and rotations, ``envs.craftworld.symmetry``): the output averages the network
    over every transformed view of the input, with the outputs mapped back (an actor's
    actions permuted, a critic's value as it is):
    ``f_sym(x)[a] = mean_g f(x[obs_perms[g]])[out_perms[g][a]]``.

    Why: navigation learnt in one direction is then learnt in all eight at once (each sample
    trains every view), at 8x the compute per row. The state dict is the plain MLP's; the
    architecture names the env family whose symmetries rebuild it."""

    def __init__(
        self,
        n_in: int,
        n_out: int,
        hidden: int,
        out_gain: float,
        family: str,
        obs_perms: np.ndarray,
        out_perms: np.ndarray | None,
    ) -> None:
        super().__init__(n_in, n_out, hidden, out_gain)
        self.family = family
        self.obs_perms = torch.as_tensor(np.asarray(obs_perms), dtype=torch.int64)
        self.out_perms = (
            None if out_perms is None else torch.as_tensor(np.asarray(out_perms), dtype=torch.int64)
        )
        if self.obs_perms.shape[1] != n_in:
            raise ValueError(f"symmetries permute {self.obs_perms.shape[1]} inputs, not {n_in}")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        G, B = self.obs_perms.shape[0], x.shape[0]
        out = self.net(self.views(x)).reshape(G, B, -1)
        if self.out_perms is not None:
            out = torch.gather(out, 2, self.out_perms[:, None, :].expand(G, B, -1))
        return out.mean(0)

    def views(self, x: torch.Tensor) -> torch.Tensor:
        """The ``G`` transformed views of rows ``x [B, in]``, view-major: ``[G * B, in]``, row
        ``g * B + b`` = ``x[b, obs_perms[g]]``. ``index_select`` rather than advanced indexing
        (``x[:, idx]``, a slow generic path): 3-5x faster at the update's sizes, and the same
        values, so the network's output is bit for bit what it was."""
        memo = None if torch.is_inference_mode_enabled() else getattr(self, "_memo", None)
        key = (id(x), self.family)
        if memo is not None and key in memo:
            return memo[key][1]
        G, D = self.obs_perms.shape
        B = x.shape[0]
        cols = x.index_select(1, self._flat_perms())  # [B, G * in]
        views = cols.reshape(B, G, D).transpose(0, 1).reshape(G * B, D)
        if memo is not None:
            memo[key] = (x, views)  # x kept alive: its id names no other tensor meanwhile
        return views

    def _flat_perms(self) -> torch.Tensor:
        flat = getattr(self, "_flat", None)
        if flat is None or flat.numel() != self.obs_perms.numel():
            flat = self._flat = self.obs_perms.reshape(-1).contiguous()
        return flat

    @torch.inference_mode()
    def act_forward(self, x: torch.Tensor, cache: bool = True) -> torch.Tensor:
        return self.forward(x)

    def architecture(self) -> dict[str, Any]:
        return {
            **super().architecture(),
            "symmetries": self.family,
            "equivariant_outputs": self.out_perms is not None,
        }


@contextmanager
def shared_views(*nets: nn.Module) -> Iterator[None]:
    """Within the block, the :class:`SymmetricMLP` s among ``nets`` gather the views of one
    input tensor once between them (an update evaluates the actor and the critic, in every
    pass, on the same rows). Only for inputs that the block does not change in place; acting
    (``inference_mode``) never shares."""
    memo: dict[tuple[int, str], tuple[torch.Tensor, torch.Tensor]] = {}
    sym = [n for n in nets if isinstance(n, SymmetricMLP)]
    for n in sym:
        n._memo = memo
    try:
        yield
    finally:
        for n in sym:
            n._memo = None


def symmetric(net: MLP, family: str, equivariant_outputs: bool) -> SymmetricMLP:
    """``net`` (its weights) as a :class:`SymmetricMLP` over ``family``'s symmetries; the
    outputs are permuted with the actions when ``equivariant_outputs`` (an actor)."""
    from optlib.envs.catalog import symmetries

    obs_perms, act_perms = symmetries(family)
    out = SymmetricMLP(
        net.n_in,
        net.n_out,
        net.hidden,
        1.0,
        family,
        obs_perms,
        act_perms if equivariant_outputs else None,
    )
    out.load_state_dict(net.state_dict())
    return out


def actor(n_in: int, n_actions: int, hidden: int = 64, input_major: bool = False) -> MLP:
    """A policy head: logits over ``n_actions``."""
    return MLP(n_in, n_actions, hidden, out_gain=0.01, input_major=input_major)


def critic(n_in: int, hidden: int = 64, input_major: bool = False) -> MLP:
    """A state-value head."""
    return MLP(n_in, 1, hidden, out_gain=1.0, input_major=input_major)


def numpy_state_dict(module: nn.Module) -> dict[str, np.ndarray]:
    """Weights as float32 numpy arrays (what the library stores as an artifact)."""
    return {k: v.detach().cpu().numpy().astype(np.float32) for k, v in module.state_dict().items()}


def mlp_from_numpy(state: dict[str, np.ndarray], architecture: dict[str, Any]) -> MLP:
    """Rebuild an :class:`MLP` from :func:`numpy_state_dict` output and its architecture."""
    n_in, hidden, _, n_out = architecture["layers"]
    net = MLP(n_in, n_out, hidden)
    net.load_state_dict({k: torch.as_tensor(np.asarray(v)) for k, v in state.items()})
    if architecture.get("symmetries"):
        return symmetric(
            net, architecture["symmetries"], bool(architecture.get("equivariant_outputs"))
        )
    return net
