"""The hierarchical agent's networks without autograd: numpy on the torch networks' memory.

Why: the default agent's base network (symmetric over CraftWorld's 8 views, two passes,
self-imitation, the masks) took about three quarters of a Table 2 base row's time, the high
level most of the rest, and at their sizes (50 rows per update, 10 per action) most of a torch
step is per-operation overhead and autograd bookkeeping (``optlib bench train``'s phases). As
:mod:`optlib.adaptation.fused` does for the flat agent, this module computes the same losses
with the gradients written out by hand, torch's global-norm clipping and
:class:`optlib.adaptation.optim.RMSprop`'s update, on the modules' own parameters (evaluation,
checkpoints and annexation see one network):

* :class:`FusedHigh`: ``AugmentedAgent._update_high`` (A2C over the options and the base, the
  options' masks, the SMDP's discounts) and the high level's acting;
* :class:`FusedBase`: ``AugmentedAgent._update_base_nets`` and ``_sil_steps`` (A2C's first
  pass, PPO's clipped surrogate on later ones, the masked entropy, the value terms, the
  self-imitation terms) and the base network's acting. Its targets (base rewards, GAE) are the
  agent's own function, :meth:`AugmentedAgent.base_targets`, for both paths.

Results equal the autograd path to float rounding (``tests/adaptation/test_fused_agent.py``).

A symmetric network's first layer gathers the permuted weight rows of the touched columns for
all views side by side, as ``networks.first_layer`` does; its gradient is summed back onto the
distinct rows (two views may permute a column onto the same row), and RMSprop's lazy per-row
update (``fused.FirstLayer``) runs on those rows only.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.nn.functional as F

from optlib.adaptation.fused import (
    FirstLayer,
    SmallLayers,
    clip_grad_norm,
    dlogits,
    masked,
    mm,
    policy_terms,
)
from optlib.adaptation.gae import gae
from optlib.adaptation.networks import MLP, SymmetricMLP
from optlib.adaptation.sparse import FirstLayerBatch, bag_offsets
from optlib.adaptation.values import next_values

if TYPE_CHECKING:
    from optlib.adaptation.agent import AugmentedAgent
    from optlib.adaptation.buffer import RolloutBuffer
    from optlib.adaptation.sil import SelfImitationBuffer


class _Columns:
    """The input columns that a batch touches and, for G views, the weight rows they read:
    found once per batch for the actor, the critic and every pass. The two read-only batches
    used last are remembered (the updates make theirs so; two, because an update's first pass
    reads the next observations between the critic's forward pass and the actor's); a
    writeable one could change in place between two calls. The batches are kept alive, so no
    other array can take their identity meanwhile."""

    def __init__(self, inv_perms: np.ndarray | None) -> None:
        self.inv_perms = inv_perms
        self._recent: list[tuple[np.ndarray, np.ndarray, np.ndarray, FirstLayerBatch]] = []
        self._distinct: (
            tuple[np.ndarray, tuple[np.ndarray, tuple[torch.Tensor, torch.Tensor]]] | None
        ) = None

    def of(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, FirstLayerBatch]:
        """``(cols, rows, x[:, cols])`` of ``x [B, in]``, the last as its first-layer products
        (:mod:`optlib.adaptation.sparse`): with G views the rows are column-major, then view;
        with one view they are the columns."""
        if not x.flags.writeable:
            for i, seen in enumerate(self._recent):
                if seen[0] is x:
                    self._recent = [seen, *self._recent[:i], *self._recent[i + 1 :]]
                    return seen[1], seen[2], seen[3]
        cols = np.flatnonzero(x.any(axis=0))
        rows = cols if self.inv_perms is None else self.inv_perms[:, cols].T.reshape(-1)
        xc = FirstLayerBatch(x[:, cols], mm)
        self._recent = [(x, cols, rows, xc), *self._recent[:1]]
        return cols, rows, xc

    def distinct(self, rows: np.ndarray) -> tuple[np.ndarray, tuple[torch.Tensor, torch.Tensor]]:
        """The distinct ``rows`` (sorted) and, as ``embedding_bag``'s ``(input, offsets)``, the
        positions in ``rows`` of each one's copies, ascending (marked in one array over the
        inputs: cheaper than ``np.unique``); for gradients only, so not found while acting."""
        if self._distinct is None or self._distinct[0] is not rows:
            assert self.inv_perms is not None
            mark = np.zeros(self.inv_perms.shape[1], dtype=bool)
            mark[rows] = True
            uniq = np.flatnonzero(mark)
            inverse = (np.cumsum(mark) - 1)[rows]
            order = torch.from_numpy(np.argsort(inverse, kind="stable"))
            offsets = torch.from_numpy(bag_offsets(inverse, len(uniq)))
            self._distinct = (rows, (uniq, (order, offsets)))
        return self._distinct[1]


class FusedNet:
    """Forward and backward of a :class:`~optlib.adaptation.networks.MLP` (or its symmetric
    form, the mean over G views) in numpy, on the parameters' memory."""

    def __init__(self, net: MLP, columns: _Columns | None = None) -> None:
        """``columns``: shared with the other networks of the same inputs (the critic's)."""
        self.views_n = 1
        self.inv_perms: np.ndarray | None = None
        self.out_perms: np.ndarray | None = None
        self.out_inv: np.ndarray | None = None
        if isinstance(net, SymmetricMLP):
            self.inv_perms = net.inv_perms.numpy()
            self.views_n = self.inv_perms.shape[0]
            if net.out_perms is not None:
                self.out_perms = net.out_perms.numpy()
                self.out_inv = np.argsort(self.out_perms, axis=1)
        self.columns = columns if columns is not None else _Columns(self.inv_perms)
        self._gathers: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        # numpy views of the parameters: made after SmallLayers moved their memory, and stable
        # since (torch loads weights in place)
        self.params = [p.detach().numpy() for p in net.parameters()]

    def _gather(self, B: int) -> tuple[np.ndarray, np.ndarray]:
        """Flat indices for ``B`` rows of G views' outputs: ``out[g, b, perm_g[a]]`` (forward)
        and ``dout[b, perm_g^-1[j]]`` (backward), made once per batch size."""
        hit = self._gathers.get(B)
        if hit is None:
            assert self.out_perms is not None and self.out_inv is not None
            G, n_out = self.out_perms.shape
            rows = np.arange(G * B).reshape(G, B, 1) * n_out
            back = np.arange(B)[None, :, None] * n_out + self.out_inv[:, None, :]
            hit = (rows + self.out_perms[:, None, :], back)
            self._gathers[B] = hit
        return hit

    def forward(self, x: np.ndarray) -> tuple[np.ndarray, tuple[Any, ...]]:
        """The network's outputs on rows ``x [B, in]`` and what :meth:`backward` needs."""
        w1, b1, w2, b2, w3, b3 = self.params
        cols, rows, xc = self.columns.of(x)
        G, B, H = self.views_n, len(x), len(b1)
        if self.inv_perms is None:
            z1 = xc.times(w1.T.take(cols, axis=0))
        else:  # view g of a row is x times the weight's rows permuted by inv_perms[g]
            z = xc.times(w1.T.take(rows, axis=0).reshape(len(cols), G * H))
            z1 = z.reshape(B, G, H).transpose(1, 0, 2).reshape(G * B, H)
        h1 = np.tanh(z1 + b1)
        h2 = np.tanh(mm(h1, w2.T) + b2)
        out = mm(h2, w3.T) + b3
        if G > 1:
            if self.out_perms is not None:  # each view's actions mapped back
                out = out.take(self._gather(B)[0])
            # the mean over the views, as ``ndarray.mean`` sums and divides
            out = np.add.reduce(out.reshape(G, B, -1), axis=0) / G
        return out, (xc, rows, h1, h2, B)

    def backward(
        self, cache: tuple[Any, ...], dout: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        """Gradients of ``sum(dout * out)``: the first layer's distinct rows, its gradient on
        them ``[rows, hidden]``, and ``[db1, dW2, db2, dW3, db3]``."""
        xc, rows, h1, h2, B = cache
        _, _, w2, _, w3, _ = self.params
        G = self.views_n
        dout = dout.astype(np.float32)
        if G > 1:  # d mean_g out_g[:, perm_g]: each view's share, its actions permuted back
            share = dout / np.float32(G)
            if self.out_inv is not None:
                dout = share.take(self._gather(B)[1]).reshape(G * B, -1)
            else:
                dout = np.tile(share, (G, 1))
        dz2 = mm(dout, w3) * (1.0 - h2 * h2)
        dz1 = mm(dz2, w2) * (1.0 - h1 * h1)
        small = [dz1.sum(0), mm(dz2.T, h1), dz2.sum(0), mm(dout.T, h2), dout.sum(0)]
        if G == 1:
            return rows, xc.t_times(dz1), small
        H, (uniq, (copies, offsets)) = dz1.shape[1], self.columns.distinct(rows)
        dz = dz1.reshape(G, B, H).transpose(1, 0, 2).reshape(B, G * H)
        per_row = torch.from_numpy(xc.t_times(dz).reshape(len(rows), H))
        # two views may read one row: its gradient is the sum of theirs, in the order of rows
        # (what index_add_ adds, at a quarter of its time)
        g = F.embedding_bag(copies, per_row, offsets, mode="sum")
        return uniq, g.numpy(), small

    def probs(self, x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Softmax of the (masked) outputs: an actor's action probabilities."""
        logits = masked(self.forward(x)[0], mask)
        e = np.exp(logits - logits.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    def act_forward(self, x: torch.Tensor) -> torch.Tensor:
        """The outputs as the torch module's ``act_forward`` gives them (``agent.next_values``)."""
        return torch.from_numpy(self.forward(x.numpy())[0])


class _ActorCritic:
    """An actor and a critic with one RMSprop over both (actor's parameters first), stepped in
    numpy: backward, then clip and RMSprop (two stages, as the autograd path's, so that
    ``optlib bench train`` can time them)."""

    def __init__(self, agent: AugmentedAgent, actor: MLP, critic: MLP, opt: Any) -> None:
        params = list(actor.parameters()) + list(critic.parameters())
        if [p for g in opt.param_groups for p in g["params"]] != params:
            raise ValueError("a fused update needs one optimizer of the actor and the critic")
        self.agent, self.opt = agent, opt
        self.first = (FirstLayer(params[0], opt), FirstLayer(params[6], opt))
        self.small = SmallLayers([p for i, p in enumerate(params) if i % 6], opt)
        self.actor = FusedNet(actor)  # after SmallLayers moved the parameters' memory
        self.critic = FusedNet(critic, self.actor.columns)

    def _step(
        self,
        a_cache: tuple[Any, ...],
        c_cache: tuple[Any, ...],
        d_logits: np.ndarray,
        dvalue: np.ndarray,
    ) -> None:
        """One step of the optimizer from the loss's gradients by the actor's logits and the
        critic's values."""
        self._optimize(self._backward(a_cache, c_cache, d_logits, dvalue))

    def _backward(
        self,
        a_cache: tuple[Any, ...],
        c_cache: tuple[Any, ...],
        d_logits: np.ndarray,
        dvalue: np.ndarray,
    ) -> list[Any]:
        a_rows, a_first, a_small = self.actor.backward(a_cache, d_logits)
        c_rows, c_first, c_small = self.critic.backward(c_cache, dvalue)
        return [a_rows, a_first, c_rows, c_first, self.small.gather(a_small + c_small)]

    def _optimize(self, grads: list[Any]) -> None:
        """``torch.nn.utils.clip_grad_norm_`` over all the parameters, then RMSprop: the first
        layers on their touched rows (``fused.FirstLayer``), the rest as one flat array."""
        a_rows, a_first, c_rows, c_first, flat = grads
        clip_grad_norm((a_first, c_first, flat), self.agent.config.max_grad_norm)
        group = self.opt.param_groups[0]
        lr, alpha, eps = group["lr"], group["alpha"], group["eps"]
        self.first[0].step(a_first, a_rows, lr, alpha, eps)
        self.first[1].step(c_first, c_rows, lr, alpha, eps)
        self.small.step(lr, alpha, eps)


class FusedHigh(_ActorCritic):
    """The high level's A2C update over the options and the base network, without autograd."""

    def __init__(self, agent: AugmentedAgent) -> None:
        super().__init__(agent, agent.high_actor, agent.high_critic, agent.high_opt)

    def update(self, buf: RolloutBuffer) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
        """``AugmentedAgent._update_high`` with its targets: the stats, and ``V_high(s)`` and
        ``V_high(s')`` ``[T, N]`` before the step (the base network's targets read them)."""
        cfg = self.agent.config
        T, N, D = buf.T, buf.N, buf.obs_dim
        x = buf.obs.reshape(T * N, D)
        x.flags.writeable = False  # this view, for this update: its columns are found once
        value, c_cache = self.critic.forward(x)
        v = value[:, 0].reshape(T, N).copy()
        v_next = next_values(self.critic, v, buf, buf.next_is_next_obs())
        term, ends = buf.terminated, buf.episode_ends
        adv, ret = gae(buf.rewards, v, (1.0 - term) * v_next, buf.discounts, ends, cfg.gae_lambda)
        adv, ret = adv.reshape(-1), ret.reshape(-1)
        masks = buf.masks.reshape(T * N, -1) if cfg.masks_options else None
        logits, a_cache = self.actor.forward(x)
        choices = buf.choices.reshape(-1)
        terms = policy_terms(logits, masks, choices)
        n, err = T * N, value[:, 0] - ret
        d = dlogits(terms, choices, adv, cfg.ent_coef) / n
        self._step(a_cache, c_cache, d, (2.0 * cfg.vf_coef / n) * err[:, None])
        stats = {
            "high_pg_loss": -float(np.dot(adv, terms[3])) / n,
            "high_v_loss": float(np.dot(err, err)) / n,
            "high_entropy": float(terms[2].sum()) / n,
        }
        return stats, v, v_next


class FusedBase(_ActorCritic):
    """The base network's A2C / PPO passes and self-imitation steps, without autograd."""

    def __init__(self, agent: AugmentedAgent) -> None:
        assert agent.base_actor is not None and agent.base_critic is not None
        super().__init__(agent, agent.base_actor, agent.base_critic, agent.base_opt)

    def update(
        self,
        buf: RolloutBuffer,
        v_high: np.ndarray,
        v_high_next: np.ndarray,
        reuse: np.ndarray,
    ) -> dict[str, float]:
        """``AugmentedAgent._update_base_nets`` (own critic, no off-policy term): one A2C pass,
        then ``passes.epochs - 1`` PPO passes, each a step of the base optimizer."""
        agent, cfg = self.agent, self.agent.config
        T, N = buf.T, buf.N
        mask = (buf.choices == agent.base_index).astype(np.float32)
        on = np.flatnonzero(mask.reshape(-1))
        if not len(on):
            return {"base_frac": 0.0}
        x = buf.obs.reshape(T * N, -1)[on]
        x.flags.writeable = False  # its columns are found once for every pass
        value, c_cache = self.critic.forward(x)
        adv, ret = agent.base_targets(
            buf, mask, value[:, 0], v_high, v_high_next, reuse, self.critic
        )
        a = buf.base_actions.reshape(-1)[on]
        bm = buf.base_masks.reshape(T * N, -1)[on] if cfg.masks_base_actions else None
        stats: dict[str, float] = {"base_frac": len(on) / (T * N)}
        old_logp: np.ndarray | None = None
        n, ent_coef = len(on), agent.base_ent_coef()
        for epoch in range(cfg.passes.epochs):
            if epoch:  # a later pass: the networks moved, evaluate again
                value, c_cache = self.critic.forward(x)
            logits, a_cache = self.actor.forward(x)
            terms = policy_terms(logits, bm, a)
            logp = terms[3]
            if old_logp is None:  # the first pass is A2C's update
                old_logp = logp
                pg, weight = -float(np.dot(adv, logp)) / n, adv
            else:  # PPO's clipped surrogate: the gradient where the unclipped term is the min
                ratio = np.exp(logp - old_logp)
                clipped = np.clip(ratio, 1.0 - cfg.passes.clip, 1.0 + cfg.passes.clip)
                pg = -float(np.minimum(ratio * adv, clipped * adv).mean())
                weight = np.where(ratio * adv <= clipped * adv, ratio * adv, 0.0)
            err = value[:, 0] - ret
            dvalue = (2.0 * cfg.base_vf_coef / n) * err[:, None]
            self._step(a_cache, c_cache, dlogits(terms, a, weight, ent_coef) / n, dvalue)
            if epoch == 0:
                stats.update(
                    base_pg_loss=pg,
                    base_v_loss=float(np.dot(err, err)) / n,
                    base_entropy=float(terms[2].sum()) / n,
                )
        return stats

    def sil(self, replay: SelfImitationBuffer) -> dict[str, float]:
        """``AugmentedAgent._sil_steps``: ``sil.updates`` steps of the policy term
        ``-log pi(a|s) (R - V(s))+`` and the value term ``(R - V(s))+^2 / 2``."""
        agent, cfg = self.agent, self.agent.config
        stats: dict[str, float] = {}
        for _ in range(cfg.sil.updates):
            batch = replay.sample(cfg.sil.batch)
            if batch is None:
                return stats
            obs, actions, masks, returns = batch
            ret = returns
            if cfg.base_reward == "shaping":  # the base critic values what follows V_high
                ret = returns - agent.high_critic.act_forward(torch.from_numpy(obs))[:, 0].numpy()
            obs.flags.writeable = False  # its columns are found once for both networks
            n = len(obs)
            logits, a_cache = self.actor.forward(obs)
            terms = policy_terms(logits, masks if cfg.masks_base_actions else None, actions)
            value, c_cache = self.critic.forward(obs)
            gap = np.maximum(ret - value[:, 0], 0.0)
            d = dlogits(terms, actions, gap, 0.0) / n
            self._step(a_cache, c_cache, d, (-cfg.sil.vf_coef / n) * gap[:, None])
            stats = {
                "sil_pg_loss": -float(np.dot(terms[3], gap)) / n,
                "sil_active": float((gap > 0).mean()),
            }
        return stats
