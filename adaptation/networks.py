"""The agent's networks: tanh MLPs ``in x 64 x 64 x out`` (the thesis's architecture)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from optlib.adaptation.sparse import row_sums, sparse_enough

if TYPE_CHECKING:
    from optlib.adaptation.extensions import FactoredConfig

_last_touched: list[Any] = [None, -1, None]
"""(tensor, (its version, inference mode), its touched columns): an update passes one observation tensor through
four networks and several epochs; the columns are found once (the tensor is kept alive, so no
other tensor can take its identity meanwhile)."""


def touched_columns(x: torch.Tensor) -> torch.Tensor:
    """The input columns that are nonzero in some row of ``x [B, in]`` (sorted, int64).

    numpy's reduction: torch's ``ne(0).any(0)`` over a [50, 2091] batch takes ~10x longer."""
    # keyed on inference mode too: columns made while acting cannot serve a tracked forward
    key = (x._version, torch.is_inference_mode_enabled())
    if _last_touched[0] is x and _last_touched[1] == key:
        return _last_touched[2]
    cols = torch.from_numpy(np.flatnonzero((x.detach().numpy() != 0).any(0)))
    _last_touched[:] = [x, key, cols]
    return cols


def first_layer(
    x: torch.Tensor,
    w_in: torch.Tensor,
    bias: torch.Tensor,
    inv_perms: torch.Tensor | None = None,
) -> torch.Tensor:
    """``x @ w_in + bias`` over the columns that ``x`` touches only.

    Why: observations are sparse (a CraftWorld one is 40 ones in 2,091 inputs, and a rollout
    of 50 rows touches ~320 columns), so the product over the touched columns is the same
    function (zero inputs add exactly nothing) at a fraction of the work, forward and
    backward (the weight's gradient is nonzero on those rows only). ``w_in`` is the
    weight input-major, ``[in, hidden]``.

    With ``inv_perms [G, in]`` (the inverse input permutations of a :class:`SymmetricMLP`) it
    returns the ``G`` views' first layers at once, view-major ``[G * B, hidden]``: view ``g``
    of a row is ``x[obs_perms[g]]``, whose product with the weight is ``x`` times the weight
    with its rows permuted by ``inv_perms[g]``; one product with the permuted rows side by
    side replaces ``G`` products over the permuted inputs.

    Inputs of other shapes than ``[B, in]`` (one row, or more leading dims) are taken as rows.
    """
    if x.dim() != 2:
        lead = x.shape[:-1]
        h = first_layer(x.reshape(-1, x.shape[-1]), w_in, bias, inv_perms)
        return h.reshape(*lead, h.shape[-1]) if inv_perms is None else h
    cols = touched_columns(x)
    xs = x.index_select(1, cols)  # [B, c]
    xn = xs.detach().numpy()  # the sums adaptation.sparse gives the fused networks, if wide
    if inv_perms is None:
        w = w_in.index_select(0, cols)
        return row_sums(xn, w) + bias if sparse_enough(xn, w.shape[1]) else torch.addmm(bias, xs, w)
    G, B, H = inv_perms.shape[0], x.shape[0], w_in.shape[1]
    rows = inv_perms.index_select(1, cols).t().reshape(-1)  # [c * G]: col-major, then view
    w = w_in.index_select(0, rows).reshape(len(cols), G * H)
    z = row_sums(xn, w) if sparse_enough(xn, G * H) else torch.mm(xs, w)
    h = z.reshape(B, G, H).transpose(0, 1) + bias  # [G, B, H], contiguous
    return h.reshape(G * B, H)


class MLP(nn.Module):
    """``in x hidden x hidden x out`` with tanh, orthogonal init as Stable-Baselines3's A2C."""

    def __init__(
        self,
        n_in: int,
        n_out: int,
        hidden: int = 64,
        out_gain: float = 1.0,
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
        # The first layer's weight [hidden, in] is stored input-major (each input's weights
        # contiguous): the forward pass gathers the rows of the inputs that a batch touches
        # (``first_layer``) and the fused flat A2C (adaptation.fused) updates them in place.
        # Values, shape and state dict are a plain nn.Linear's.
        first = self.net[0]
        first.weight = nn.Parameter(first.weight.detach().t().contiguous().t())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        first = self.net[0]
        return self.above_first(first_layer(x, first.weight.t(), first.bias))

    def above_first(self, h: torch.Tensor) -> torch.Tensor:
        """``self.net[1:](h)``: the same ops called directly (slicing a ``Sequential`` builds a
        new one per call, and every module call has its hooks' overhead)."""
        hidden, out = self.net[2], self.net[4]
        h = torch.tanh(F.linear(torch.tanh(h), hidden.weight, hidden.bias))
        return F.linear(h, out.weight, out.bias)

    @torch.inference_mode()
    def act_forward(self, x: torch.Tensor) -> torch.Tensor:
        """``forward`` without autograd, for acting."""
        return self.forward(x)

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
    trains every view), at 8x the compute of the layers above the first per row. The state dict is the plain MLP's; the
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
        self.inv_perms = torch.argsort(self.obs_perms, dim=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        G, B = self.obs_perms.shape[0], x.shape[0]
        first = self.net[0]
        h = first_layer(x, first.weight.t(), first.bias, self.inv_perms)
        out = self.above_first(h).reshape(G, B, -1)
        if self.out_perms is not None:
            out = torch.gather(out, 2, self.out_perms[:, None, :].expand(G, B, -1))
        return out.mean(0)

    def architecture(self) -> dict[str, Any]:
        return {
            **super().architecture(),
            "symmetries": self.family,
            "equivariant_outputs": self.out_perms is not None,
        }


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


class FactoredLinear(nn.Module):
    """A first layer whose weight is a product over the observation's slots (``factor``):
    ``W[slot s of group g, kind k] = mix[s] . embed_g[k]``, the ``rest`` inputs mixed directly.

    Why: the base network's input is 50 one-hot slots (CraftWorld: cells and pooled blocks) of
    41 kinds, and a plain layer learns each (slot, kind) weight on its own from the rows where
    that pair occurs; with one kind embedding per group, what is learnt about a kind at one
    slot holds at every slot. Taught the shortest paths, a network with this layer walks 1.25x
    the shortest on unseen worlds against 1.29x with the plain one
    (``experiments/base_imitation_bound.py``). The weight is rebuilt from the factors at every
    call (input-major, ``[in, hidden]``, as ``first_layer`` reads it; cached while no factor
    changes and no gradient is taken), so a network with it is a plain :class:`MLP` in every
    other respect, and :func:`numpy_state_dict` stores the product: a library option rebuilt
    from it is the same function, with no factors."""

    def __init__(
        self, kinds: int, groups: tuple[int, ...], rest: int, hidden: int, width: int
    ) -> None:
        super().__init__()
        self.kinds, self.groups, self.rest = int(kinds), tuple(int(g) for g in groups), int(rest)
        self.embed = nn.ParameterList(
            [nn.Parameter(torch.empty(self.kinds, width)) for _ in self.groups]
        )
        slots = sum(self.groups)
        self.mix = nn.Parameter(torch.empty(slots, width, hidden))  # per slot: width -> hidden
        self.mix_rest = nn.Parameter(torch.empty(self.rest, hidden))
        self.bias = nn.Parameter(torch.zeros(hidden))
        for e in self.embed:
            nn.init.orthogonal_(e)
        # the product's scale as a plain layer's: orthogonal mix with the hidden layers' gain
        nn.init.orthogonal_(self.mix.view(slots * width, hidden), gain=float(np.sqrt(2)))
        nn.init.orthogonal_(self.mix_rest, gain=float(np.sqrt(2)))
        self._cache: tuple[tuple[int, ...], torch.Tensor] | None = None

    @property
    def w_in(self) -> torch.Tensor:
        """The weight, input-major ``[in, hidden]``."""
        versions = tuple(p._version for p in self.parameters())
        if not torch.is_grad_enabled() and self._cache and self._cache[0] == versions:
            return self._cache[1]
        parts, start = [], 0
        for e, n in zip(self.embed, self.groups, strict=True):
            block = torch.einsum("kw,swh->skh", e, self.mix[start : start + n])
            parts.append(block.reshape(n * self.kinds, -1))
            start += n
        w = torch.cat([*parts, self.mix_rest])
        if not torch.is_grad_enabled():
            self._cache = (versions, w)
        return w

    @property
    def weight(self) -> torch.Tensor:
        """``[hidden, in]``, as an ``nn.Linear``'s."""
        return self.w_in.t()


def factor(net: MLP, kinds: int, groups: tuple[int, ...], rest: int, width: int) -> MLP:
    """``net`` (an :class:`MLP` or :class:`SymmetricMLP`, in place) with its first layer a
    :class:`FactoredLinear` over the slots ``(kinds, groups, rest)`` (an env family's
    ``obs_slots``)."""
    if kinds * sum(groups) + rest != net.n_in:
        raise ValueError(
            f"{sum(groups)} slots of {kinds} and {rest} more are not {net.n_in} inputs"
        )
    net.net[0] = FactoredLinear(kinds, groups, rest, net.hidden, width)
    return net


def base_networks(
    n_in: int,
    n_actions: int,
    hidden: int,
    env: str,
    symmetric_views: bool,
    factored: FactoredConfig,
) -> tuple[MLP, MLP]:
    """The base network's actor and critic: plain, made :func:`symmetric` over ``env``'s views,
    and with the first layer factored over ``env``'s slots where ``factored.enabled``
    (``extensions.FactoredConfig``)."""
    nets = actor(n_in, n_actions, hidden), critic(n_in, hidden)
    if symmetric_views:
        nets = symmetric(nets[0], env, True), symmetric(nets[1], env, False)
    if factored.enabled:
        from optlib.envs.catalog import obs_slots

        for net in nets:
            factor(net, *obs_slots(env), factored.width)
    return nets


def actor(n_in: int, n_actions: int, hidden: int = 64) -> MLP:
    """A policy head: logits over ``n_actions``."""
    return MLP(n_in, n_actions, hidden, out_gain=0.01)


def critic(n_in: int, hidden: int = 64) -> MLP:
    """A state-value head."""
    return MLP(n_in, 1, hidden, out_gain=1.0)


def numpy_state_dict(module: nn.Module) -> dict[str, np.ndarray]:
    """Weights as float32 numpy arrays (what the library stores as an artifact); a
    :class:`FactoredLinear` is stored as the plain layer it computes (``weight``, ``bias``)."""
    state = dict(module.state_dict())
    with torch.no_grad():
        for name, sub in module.named_modules():
            if isinstance(sub, FactoredLinear):
                for key in [k for k in state if k.startswith(f"{name}.")]:
                    del state[key]
                state[f"{name}.weight"] = sub.weight.contiguous()
                state[f"{name}.bias"] = sub.bias
    return {k: v.detach().cpu().numpy().astype(np.float32) for k, v in state.items()}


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
