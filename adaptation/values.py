"""Critic values over a rollout: at the stored steps and at the next observations."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from optlib.adaptation.buffer import RolloutBuffer


def shift_up(mask: np.ndarray) -> np.ndarray:
    """``out[t] = mask[t + 1]`` (False at the last step)."""
    out = np.zeros(mask.shape, dtype=bool)
    out[:-1] = mask[1:] > 0
    return out


def next_values(
    critic: Any,
    v: np.ndarray,
    buf: RolloutBuffer,
    known: np.ndarray,
    needed: np.ndarray | None = None,
) -> np.ndarray:
    """``V(next_obs)`` ``[T, N]``: copied from ``v[t + 1]`` where ``known`` (the next observation
    is the one stored at ``t + 1``, whose value ``v`` holds), one no-grad forward pass for the
    rest of the ``needed`` steps (default all; ``critic.act_forward``: a torch module's, or
    ``fused_agent.FusedNet``'s); 0 elsewhere. Saves most of a forward pass per
    update over evaluating every next observation."""
    T, N = v.shape
    out = np.zeros((T, N), dtype=np.float32)
    out[:-1][known[:-1]] = v[1:][known[:-1]]
    todo = ~known if needed is None else (~known & (needed > 0))
    rows = np.flatnonzero(todo.reshape(-1))
    if len(rows):
        x = torch.from_numpy(buf.next_obs.reshape(T * N, -1)[rows])
        out.reshape(-1)[rows] = critic.act_forward(x).squeeze(1).numpy()
    return out


def critic_values(
    critic: Any, obs: torch.Tensor, buf: RolloutBuffer, reuse: np.ndarray
) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
    """The critic on every stored observation (with autograd, for its loss) and, from it and
    :func:`next_values`, ``V(s)`` and ``V(s')`` as ``[T, N]`` arrays."""
    value = critic(obs).squeeze(1)
    v = value.detach().numpy().reshape(buf.T, buf.N).copy()
    return value, v, next_values(critic, v, buf, reuse)
