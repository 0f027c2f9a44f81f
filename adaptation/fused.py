"""The flat A2C's acting and update without autograd: numpy on the torch networks' memory.

Why: at the flat A2C's sizes (50 rows per update, 10 per action) the cost of a torch step is
mostly per-operation overhead and autograd bookkeeping, not arithmetic. And CraftWorld's
observations are one-hot rows: a rollout's 50 observations touch only about a quarter of the
2091 input columns, so the first layer - half the parameters - needs only those columns in the
forward pass, the gradient and the optimizer's update.

:class:`FusedA2C` computes exactly the loss of ``AugmentedAgent._update_base`` for the flat
agent (the base network alone, the env's reward, one pass): the same GAE
(:func:`optlib.adaptation.gae.gae`), the gradient written out by hand, torch's global-norm
clipping and :class:`optlib.adaptation.optim.RMSprop`'s update. The parameters stay the torch
modules' tensors (numpy views share their memory), so evaluation, checkpoints and annexation
see one network, and a checkpoint holds the optimizer's state exactly as the next update needs
it. Results equal the autograd path to float rounding (``tests/adaptation/test_fused.py``).

The first layers are stored input-major (every ``networks.MLP`` is), so a rollout's
input columns are rows of the parameter's own memory, gathered and updated in place. An input
column that no observation of the rollout touched has gradient 0: its average only decays and
its weights do not move, so its decay is applied when the column is next touched (``alpha ** k``
after ``k`` updates; the optimizer's state records each column's last step, see
``optim.current_square_avg``). A whole-layer pass per update would cost more memory traffic than
the rest of the update together.

Small matrix products go through numpy (less call overhead), the large ones through torch, whose
thread count the trainer sets: above a size numpy's BLAS would start its own threads and
oversubscribe the cores that parallel seeds already use. The small layers' parameters and
RMSprop averages are views of one flat array each (:class:`SmallLayers`), so their update is
one pass.
"""

from __future__ import annotations

import numpy as np
import torch

from optlib.adaptation.buffer import RolloutBuffer
from optlib.adaptation.gae import gae
from optlib.adaptation.networks import MLP
from optlib.adaptation.sparse import FirstLayerBatch

_SINGLE_THREAD_MNK = 65536 * 4
"""OpenBLAS (numpy's BLAS) multiplies single-threaded up to ``m * n * k`` of 4 x 65536; above
that it may start threads of its own."""


def mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b``: numpy for small products (a third of torch's call overhead), torch for the
    large ones (its thread count, see the module docstring)."""
    if a.shape[0] * a.shape[1] * b.shape[1] <= _SINGLE_THREAD_MNK:
        return a @ b
    return torch.mm(torch.from_numpy(a), torch.from_numpy(b)).numpy()


def masked(logits: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """``policy.masked_logits`` in numpy: unavailable actions at -inf, a row with none left as is."""
    if mask is None:
        return logits
    mask = np.asarray(mask, dtype=bool)
    return np.where(mask | ~mask.any(axis=1, keepdims=True), logits, -np.inf)


def log_softmax(logits: np.ndarray) -> np.ndarray:
    z = logits - logits.max(axis=1, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=1, keepdims=True))


def policy_terms(
    logits: np.ndarray, mask: np.ndarray | None, actions: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(p, p * log p, entropy, log p(action))`` per row of the (masked) ``logits``."""
    logp_all = log_softmax(masked(logits, mask))
    p = np.exp(logp_all)
    plogp = p * np.where(p > 0, logp_all, 0.0)  # masked actions: 0, not 0 * -inf
    return p, plogp, -plogp.sum(axis=1), logp_all[np.arange(len(logits)), actions]


def dlogits(
    terms: tuple[np.ndarray, ...], actions: np.ndarray, weight: np.ndarray, ent_coef: float
) -> np.ndarray:
    """d/dlogits of ``sum(-weight * log p(action) - ent_coef * entropy)`` (``terms``: from
    :func:`policy_terms`)."""
    p, plogp, entropy, _ = terms
    d = weight[:, None] * p + ent_coef * (plogp + p * entropy[:, None])
    d[np.arange(len(d)), actions] -= weight
    return d


def clip_grad_norm(grads: list[np.ndarray] | tuple[np.ndarray, ...], max_norm: float) -> None:
    """``torch.nn.utils.clip_grad_norm_`` in place: scale all by ``max_norm / (norm + 1e-6)``
    if that is below 1."""
    norm = float(np.sqrt(sum(float(np.dot(g.ravel(), g.ravel())) for g in grads)))
    coef = max_norm / (norm + 1e-6)
    if coef < 1.0:
        for g in grads:
            g *= np.float32(coef)


class FirstLayer:
    """A first layer's RMSprop update on the input columns a rollout touched (module docstring).

    The weight is stored input-major (every ``networks.MLP`` is), so ``wt = W1.T`` is a
    contiguous ``[in, hidden]`` view of the torch parameter, one row per input, and its square
    average is kept the same way. A column's average is brought up to date only when the column
    is touched: ``state["row_step"]`` records the step at which each was last current, so the
    optimizer's state is exact as stored (``optim.current_square_avg`` applies the owed decay)."""

    def __init__(self, weight: torch.nn.Parameter, opt: torch.optim.Optimizer) -> None:
        self.weight, self.opt = weight, opt
        self.wt = weight.detach().numpy().T  # [in, hidden], the parameter's own memory
        if not self.wt.flags.c_contiguous:
            raise ValueError("the fused update needs an input-major first layer (a networks.MLP)")
        self._powers: tuple[float, np.ndarray] | None = None
        """(alpha, alpha ** k for k = 0, 1, ...): the decay an untouched column owes."""
        self._tensors: tuple[torch.Tensor, ...] = ()
        self._views: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """numpy views of the optimizer's state of this layer: ``(step, square_avg.T,
        row_step)``, made ready for the lazy update if a fresh start, a load or an eager step
        changed it (and kept while it stays the same tensors)."""
        state = self.opt.state[self.weight]
        if self._views is not None:  # unrolled: this runs twice per update
            step, sq, rows = self._tensors
            get = state.get
            if get("step") is step and get("square_avg") is sq and get("row_step") is rows:
                return self._views
        if not state:
            state["step"] = torch.zeros(())
            state["square_avg"] = torch.zeros_like(self.weight)  # input-major, as the weight
        if "row_step" not in state:  # a fresh state, or one an eager step made current
            state["row_step"] = torch.full((self.wt.shape[0],), int(state["step"]))
        elif state["row_step"].dtype != torch.int64:  # torch's load casts state to float
            state["row_step"] = state["row_step"].to(torch.int64)
        if not state["square_avg"].numpy().T.flags.c_contiguous:  # e.g. loaded from elsewhere
            sq = state["square_avg"]
            state["square_avg"] = torch.empty_like(self.weight).copy_(sq)
        self._tensors = tuple(state[k] for k in ("step", "square_avg", "row_step"))
        step, sq, row_step = (t.numpy() for t in self._tensors)
        self._views = (step, sq.T, row_step)
        return self._views

    def step(self, gt: np.ndarray, cols: np.ndarray, lr: float, alpha: float, eps: float) -> None:
        """RMSprop with gradient ``gt [len(cols), hidden]`` on the input rows ``cols`` (the
        others have gradient 0: their average owes one more ``alpha``, their weights stay)."""
        step, sqt, row_step = self._state()
        step += 1
        t = int(step)
        owed = t - row_step.take(cols)
        if self._powers is None or self._powers[0] != alpha or owed.max() >= len(self._powers[1]):
            n = max(1024, 2 * int(owed.max()) + 1)
            self._powers = (alpha, (alpha ** np.arange(n, dtype=np.float64)).astype(np.float32))
        sq = sqt.take(cols, axis=0)
        sq *= self._powers[1].take(owed)[:, None]
        g2 = gt * gt
        g2 *= np.float32(1.0 - alpha)
        sq += g2
        sqt[cols] = sq
        row_step[cols] = t
        np.sqrt(sq, out=sq)
        sq += np.float32(eps)
        np.divide(gt, sq, out=sq)
        sq *= np.float32(lr)
        w = self.wt.take(cols, axis=0)  # take: a faster gather than fancy indexing
        w -= sq
        self.wt[cols] = w


class SmallLayers:
    """RMSprop on every parameter but the first layers, as one flat array: the optimizer's
    square averages of those parameters are views of this object's memory,
    so one pass of numpy updates them all, and a checkpoint still holds torch's state."""

    def __init__(self, params: list[torch.nn.Parameter], opt: torch.optim.Optimizer) -> None:
        self.params, self.opt = params, opt
        sizes = [p.numel() for p in params]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        n = int(self.offsets[-1])
        self.sq, self.grad, self.tmp = (np.zeros(n, np.float32) for _ in range(3))
        # the parameters themselves become views of one flat array too (same Parameter objects,
        # so the modules and the optimizer see them as before), updated by one operation
        self.weights = np.empty(n, np.float32)
        for a, b, p in zip(self.offsets[:-1], self.offsets[1:], params, strict=True):
            self.weights[a:b] = p.detach().numpy().ravel()
            p.data = torch.from_numpy(self.weights[a:b]).view(p.shape)
        self.sq_tensors = [
            torch.from_numpy(self.sq[a:b]).view(p.shape)
            for a, b, p in zip(self.offsets[:-1], self.offsets[1:], params, strict=True)
        ]
        self.steps: list[np.ndarray] = []
        """numpy views of the optimizer's step counts, one per parameter."""

    def _adopt(self) -> None:
        """Point the optimizer's square averages at this object's memory (after a fresh start,
        a load or an eager step that replaced them), keeping what the state held."""
        states = [self.opt.state[p] for p in self.params]
        if all(st.get("square_avg") is sq for st, sq in zip(states, self.sq_tensors, strict=True)):
            if self.steps:
                return
        for st, sq in zip(states, self.sq_tensors, strict=True):
            if not st:
                st["step"] = torch.zeros(())
            if st.get("square_avg") is not sq:
                sq.copy_(st.get("square_avg", torch.zeros_like(sq)))
                st["square_avg"] = sq
        self.steps = [st["step"].numpy() for st in states]

    def gather(self, grads: list[np.ndarray]) -> np.ndarray:
        """The parameters' gradients (one each, in order) as one flat array (reused memory)."""
        return np.concatenate([x.ravel() for x in grads], out=self.grad)

    def step(self, lr: float, alpha: float, eps: float) -> None:
        """RMSprop with the gradient last gathered."""
        self._adopt()
        for step in self.steps:
            step += 1
        g, tmp, sq = self.grad, self.tmp, self.sq
        np.multiply(g, g, out=tmp)
        tmp *= np.float32(1.0 - alpha)
        sq *= np.float32(alpha)
        sq += tmp
        np.sqrt(sq, out=tmp)
        tmp += np.float32(eps)
        np.divide(g, tmp, out=tmp)
        tmp *= np.float32(lr)
        self.weights -= tmp


class FusedA2C:
    """Acting and the A2C update of a flat agent's actor and critic, without autograd."""

    def __init__(
        self,
        actor: MLP,
        critic: MLP,
        optimizer: torch.optim.Optimizer,
        *,
        vf_coef: float,
        gae_lambda: float,
        max_grad_norm: float,
    ) -> None:
        self.actor, self.critic, self.opt = actor, critic, optimizer
        self.vf_coef, self.lam, self.max_norm = float(vf_coef), float(gae_lambda), max_grad_norm
        self.params = list(actor.parameters()) + list(critic.parameters())
        self.first = (
            FirstLayer(self.params[0], optimizer),
            FirstLayer(self.params[6], optimizer),
        )
        self.small = SmallLayers([p for i, p in enumerate(self.params) if i % 6], optimizer)
        # numpy views of the parameters: stable, since torch loads weights in place
        self.views = [p.detach().numpy() for p in self.params]

    def _forward(
        self, net: int, xc: FirstLayerBatch, cols: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Hidden activations and output of net 0 (actor) or 1 (critic) on ``xc = x[:, cols]``
        (``x``'s other columns are 0)."""
        _, b1, w2, b2, w3, b3 = self.views[6 * net : 6 * net + 6]
        h1 = np.tanh(xc.times(self.first[net].wt.take(cols, axis=0)) + b1)
        h2 = np.tanh(mm(h1, w2.T) + b2)
        return h1, h2, mm(h2, w3.T) + b3

    def _backward(
        self, net: int, xc: FirstLayerBatch, h1: np.ndarray, h2: np.ndarray, dout: np.ndarray
    ) -> list[np.ndarray]:
        """Gradients of ``sum(dout * out)``: ``[dW1[:, cols].T, db1, dW2, db2, dW3, db3]``."""
        _, _, w2, _, w3, _ = self.views[6 * net : 6 * net + 6]
        dz2 = mm(dout, w3) * (1.0 - h2 * h2)
        dz1 = mm(dz2, w2) * (1.0 - h1 * h1)
        return [
            xc.t_times(dz1),
            dz1.sum(0),
            mm(dz2.T, h1),
            dz2.sum(0),
            mm(dout.T, h2),
            dout.sum(0),
        ]

    # -- acting ----------------------------------------------------------------------------
    def probs(self, obs: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """The actor's action probabilities for rows ``obs`` (``mask``: available actions)."""
        cols = obs.any(axis=0).nonzero()[0]
        logits = masked(self._forward(0, FirstLayerBatch(obs[:, cols], mm), cols)[2], mask)
        e = np.exp(logits - logits.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    def values(self, obs: np.ndarray) -> np.ndarray:
        """The critic's values of rows ``obs``."""
        cols = obs.any(axis=0).nonzero()[0]
        return self._forward(1, FirstLayerBatch(obs[:, cols], mm), cols)[2][:, 0]

    # -- learning --------------------------------------------------------------------------
    def update(self, buf: RolloutBuffer, ent_coef: float, base_masks: bool) -> dict[str, float]:
        """One A2C update from a full rollout (every step the base network's, reward = the
        env's); ``base_masks``: the actor's logits are masked by ``buf.base_masks``."""
        T, N, D = buf.T, buf.N, buf.obs_dim
        B = T * N
        x = buf.obs.reshape(B, D)
        cols = x.any(axis=0).nonzero()[0]
        xc = FirstLayerBatch(x[:, cols], mm)

        # critic and its targets: V(s') read from the next stored step where the episode goes on
        hc1, hc2, v = self._forward(1, xc, cols)
        value = v[:, 0]
        v_t = value.reshape(T, N)
        known = buf.next_is_next_obs()
        v_next = np.zeros((T, N), dtype=np.float32)
        v_next[:-1][known[:-1]] = v_t[1:][known[:-1]]
        rows = (~known.reshape(-1)).nonzero()[0]
        if len(rows):
            v_next.reshape(-1)[rows] = self.values(buf.next_obs.reshape(B, D)[rows])
        alive = 1.0 - buf.terminated
        adv, ret = gae(buf.rewards, v_t, alive * v_next, buf.discounts, buf.episode_ends, self.lam)
        adv, ret = adv.reshape(-1), ret.reshape(-1)

        # d(loss)/d(logits) of -mean(adv * logp) - ent_coef * mean(entropy), and d/d(value)
        ha1, ha2, logits = self._forward(0, xc, cols)
        a = buf.base_actions.reshape(-1)
        terms = policy_terms(logits, buf.base_masks.reshape(B, -1) if base_masks else None, a)
        _, _, ent_rows, logp = terms
        d_logits = dlogits(terms, a, adv, ent_coef)
        d_logits /= B
        dvalue = (2.0 * self.vf_coef / B) * (value - ret)

        grads = self._backward(0, xc, ha1, ha2, d_logits.astype(np.float32))
        grads += self._backward(1, xc, hc1, hc2, dvalue[:, None].astype(np.float32))
        # the first layers' gradients (touched columns only) and the rest as one flat array
        flat = [grads[0], grads[6], self.small.gather([g for i, g in enumerate(grads) if i % 6])]
        clip_grad_norm(flat, self.max_norm)
        self._rmsprop(flat, cols)
        err = value - ret
        return {
            "base_frac": 1.0,
            "base_pg_loss": -float(np.dot(adv, logp)) / B,
            "base_v_loss": float(np.dot(err, err)) / B,
            "base_entropy": float(ent_rows.sum()) / B,
        }

    def _rmsprop(self, grads: list[np.ndarray], cols: np.ndarray) -> None:
        """``optim.RMSprop.step`` with ``grads = [actor's first layer, critic's first layer, the
        rest gathered]``: the first layers through :class:`FirstLayer`, the rest as one flat
        array (:class:`SmallLayers`). The same update written in numpy: calling that step with
        the gradients costs 10 parameters x 6 torch calls, 6 % of a rollout (measured), which is
        the whole point of this module; ``test_fused`` checks both against each other."""
        group = self.opt.param_groups[0]
        lr, alpha, eps = group["lr"], group["alpha"], group["eps"]
        self.first[0].step(grads[0], cols, lr, alpha, eps)
        self.first[1].step(grads[1], cols, lr, alpha, eps)
        self.small.step(lr, alpha, eps)  # grads[2] is its own gathered gradient
