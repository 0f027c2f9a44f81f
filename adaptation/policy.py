"""Categorical policies as the agent uses them: masking logits, sampling a row, entropy."""

from __future__ import annotations

import numpy as np
import torch


def sample_categorical(probs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One sample per row of ``probs`` ``[N, n]`` with the numpy generator (reproducible)."""
    cum = np.cumsum(probs, axis=1)
    u = rng.random((probs.shape[0], 1)) * cum[:, -1:]
    return np.minimum((cum < u).sum(axis=1), probs.shape[1] - 1).astype(np.int64)


def pick(probs: np.ndarray, rng: np.random.Generator, greedy: bool = False) -> np.ndarray:
    """A sample per row of ``probs`` (:func:`sample_categorical`), or with ``greedy`` the most
    probable entry (the first of ties), drawing nothing from ``rng``."""
    if greedy:
        return probs.argmax(axis=1).astype(np.int64)
    return sample_categorical(probs, rng)


def masked_logits(logits: torch.Tensor, mask: np.ndarray | None) -> torch.Tensor:
    """Logits with unavailable choices at -inf; a row with nothing available is left as is."""
    if mask is None:
        return logits
    m = torch.from_numpy(np.asarray(mask, dtype=bool))
    m = m | ~m.any(dim=-1, keepdim=True)  # never mask every choice
    return logits.masked_fill(~m, float("-inf"))


def masked_entropy(logp_all: torch.Tensor) -> torch.Tensor:
    """Mean entropy of log-probability rows; masked (-inf) entries are left out (0 * -inf: nan)."""
    p_all = logp_all.exp()
    return -(p_all * logp_all.masked_fill(p_all == 0, 0.0)).sum(-1).mean()
