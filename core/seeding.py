"""One call that seeds every source of randomness optlib uses (same seed, same result)."""

from __future__ import annotations

import random

import numpy as np


def seed_everything(seed: int) -> np.random.Generator:
    """Seed Python, numpy and torch; return a fresh numpy Generator for the caller."""
    import torch

    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


WORLD_BLOCKS = {"train": (0, 500), "eval": (500, 200), "experience": (700, 300)}
"""Each run seed ``s`` owns the env seeds ``s * 1000 .. s * 1000 + 999``: training's world ``i``
is ``s * 1000 + i``, evaluation's ``s * 1000 + 500 + i``, recorded experience's ``s * 1000 + 700
+ i`` (every recorded figure was made on this layout), as long as ``i`` is below the block's
size (500, 200, 300)."""
_OVERFLOW_BASE = 2**31 * 1000
"""Above every run seed's block (seeds are < 2**31): where worlds beyond a block's size go."""
_OVERFLOW_SLOT = 2**17
"""Worlds per (run seed, stream) beyond its block: more than ``num_envs`` or the evaluation
episodes can ask for."""


def world_seed(run_seed: int, stream: str, i: int) -> int:
    """The env seed of world ``i`` of a run's ``stream`` ("train", "eval", "experience").

    Within a block's size, the layout of :data:`WORLD_BLOCKS`; beyond it (1,024 training envs,
    say), a region of its own, so that a run is never evaluated on its own training worlds and
    no two streams of one run share a world."""
    start, size = WORLD_BLOCKS[stream]
    if i < size:
        return int(run_seed) * 1000 + start + int(i)
    slot = int(run_seed) * len(WORLD_BLOCKS) + list(WORLD_BLOCKS).index(stream)
    return _OVERFLOW_BASE + slot * _OVERFLOW_SLOT + int(i) - size


_ANNEX_BASE = _OVERFLOW_BASE + 2**31 * len(WORLD_BLOCKS) * _OVERFLOW_SLOT
"""Above every run's blocks and their overflow: annexation's own worlds."""
_ANNEX_SLOT = 2**14
"""Worlds per (run seed, purpose): more than annex's ``worlds`` may ask for (10,000)."""


def annex_world_seed(run_seed: int, purpose: str, i: int) -> int:
    """The env seed of world ``i`` on which annexation walks a run's own options to find start
    states (a run that recorded none): ``purpose`` "eval" (the new option's evaluation) or
    "calib" (its action temperature). No run, of any seed, trains or is evaluated there."""
    k = ("eval", "calib").index(purpose)
    return _ANNEX_BASE + (int(run_seed) * 2 + k) * _ANNEX_SLOT + int(i)


def world_seeds(run_seed: int, stream: str, n: int) -> list[int]:
    """Worlds ``0 .. n - 1`` of a run's ``stream`` (:func:`world_seed`)."""
    return [world_seed(run_seed, stream, i) for i in range(int(n))]
