"""RMSprop: the update of ``torch.optim.RMSprop`` (no momentum, not centred), faster on the CPU.

Why a copy: the first layer of every network reads a 2091-value one-hot observation, and the
running mean of squared gradients of a kind that never occurs stays exactly 0. On the CPU,
``torch.sqrt`` of a tensor holding many zeros runs about 20x slower than on other values (a slow
path in its vectorised kernel; ``optlib bench train`` prints the figures), which made the square
root the largest single cost of a flat A2C update. numpy's ``sqrt`` has no such path, so this optimizer takes the square root through a
numpy view of the same memory and is otherwise torch's update, operation for operation. numpy's
square root is correctly rounded, torch's vectorised one is sometimes 1 ulp off, so results
agree with ``torch.optim.RMSprop`` to float rounding, not bit for bit (both tested). The state
dict has torch's keys.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch


class RMSprop(torch.optim.Optimizer):
    """``square_avg = alpha * square_avg + (1 - alpha) * g^2``;
    ``param -= lr * g / (sqrt(square_avg) + eps)``."""

    def __init__(
        self,
        params: Iterable[torch.nn.Parameter],
        lr: float = 1e-2,
        alpha: float = 0.99,
        eps: float = 1e-8,
    ) -> None:
        if lr < 0 or eps < 0 or not 0 <= alpha <= 1:
            raise ValueError(f"invalid RMSprop settings lr={lr} alpha={alpha} eps={eps}")
        super().__init__(params, dict(lr=lr, alpha=alpha, eps=eps))

    @torch.no_grad()
    def step(self, closure=None):  # type: ignore[override]
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            lr, alpha, eps = group["lr"], group["alpha"], group["eps"]
            params, grads, sqs = [], [], []
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                if not state:
                    state["step"] = torch.zeros(())
                    state["square_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                if "row_step" in state:  # left lazy by adaptation.fused: bring it up to date
                    state["square_avg"] = current_square_avg(state, alpha)
                    del state["row_step"]
                state["step"] += 1
                params.append(p)
                grads.append(p.grad)
                sqs.append(state["square_avg"])
            if not params:
                continue
            # torch's update, operation for operation, on all the group's tensors at once
            torch._foreach_mul_(sqs, alpha)
            torch._foreach_addcmul_(sqs, grads, grads, value=1 - alpha)
            avgs = [torch.from_numpy(np.sqrt(sq.numpy())) if sq.is_cpu else sq.sqrt() for sq in sqs]
            torch._foreach_add_(avgs, eps)
            torch._foreach_addcdiv_(params, grads, avgs, value=-lr)
        return loss


def current_square_avg(state: dict, alpha: float) -> torch.Tensor:
    """A first layer's square average with every input column's pending decay applied.

    ``adaptation.fused`` updates only the input columns a rollout touched and records in
    ``state["row_step"]`` (one int per input column) the step at which each column's average was
    last current; a column untouched since owes ``alpha ** (step - row_step)``. Without
    ``row_step`` the average is current as stored."""
    sq = state["square_avg"]
    if "row_step" not in state:
        return sq
    owed = float(state["step"]) - state["row_step"].numpy().astype(np.float64)
    decay = torch.from_numpy((alpha**owed).astype(np.float32))
    return sq * decay[None, :]
