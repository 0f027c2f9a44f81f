"""Initial-state variation, for retrieval's task instances: a CraftWorld world that differs from
the generator's default draw (:class:`Variants`, :func:`vary`), so that which options a task
needs depends on the initial state and not only on its goal. Training envs use none
(:data:`NO_VARIANTS`); retrieval's instances :data:`RETRIEVAL_VARIANTS`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from optlib.envs.craftworld.cookbook import Cookbook
from optlib.envs.craftworld.world import TaskSpec


@dataclass(frozen=True)
class Variants:
    """How a world may differ from the generator's default draw, so that which options a task
    needs depends on the initial state and not only on its goal (OI-HRL's premise).

    Each field is a probability per world; all 0 (:data:`NO_VARIANTS`) is the default world,
    bit for bit. Applied after :func:`~optlib.envs.craftworld.world.generate` draws the world,
    with the same generator:

    * ``held`` - the agent starts holding one or two things of the goal's recipe tree (a
      primitive such as wood, an intermediate such as a stick, or the tool that opens a guarded
      pocket): their ``get_*`` / crafting steps are not needed;
    * ``missing`` - one primitive some recipe of the goal uses is absent from the world, where
      another recipe does without it (no wood: an axe is rod + iron at workshop1, not stick +
      iron at workshop4; no grass: paper from wood at workshop1, ...);
    * ``opened`` - each guarded pocket starts open (its wall of water or stone is gone), so the
      bridge or axe is not needed to reach gold or gem;
    * ``distractor`` - the agent also holds one thing of no use for the goal.

    Intermediate items cannot usefully lie in the world: no option picks up a crafted item, so
    an intermediate is given as held instead. A draw is kept only if the planner still solves
    the task and the goal is not held; after 20 failed draws the default world stays.
    """

    held: float = 0.0
    missing: float = 0.0
    opened: float = 0.0
    distractor: float = 0.0

    @property
    def active(self) -> bool:
        return any(v > 0 for v in (self.held, self.missing, self.opened, self.distractor))


NO_VARIANTS = Variants()
RETRIEVAL_VARIANTS = Variants(held=0.5, missing=0.5, opened=0.5, distractor=0.25)
"""The variation of retrieval's training and evaluation instances (off for training envs)."""


@functools.cache
def _variant_pools(book: Cookbook, goal: int) -> tuple[tuple[int, ...], ...]:
    """(things to hold, things that may be missing, things of no use) for ``goal``."""
    tree = book.tree(goal)
    needs = book.needs(goal)
    holdable = tuple(
        sorted(k for k in tree if k != goal and (k in book.recipes or k in book.primitives))
    )
    # primitives some recipe of the goal uses and another does without (checked by planning
    # from nothing with none of that primitive in the world)
    from optlib.envs.craftworld.planner import _search

    missable = []
    for k in sorted(needs - set(book.guarded)):
        counts = tuple(0 if p == k else 9 for p in book.primitives)
        start = ((0,) * book.n_kinds, counts, tuple(False for _ in book.guarded))
        if _search(book, goal, start, 16):
            missable.append(k)
    useless = tuple(
        sorted(k for k in [*book.primitives, *book.crafted] if k not in tree and k != goal)
    )
    return holdable, tuple(missable), useless


class _Sym:
    """The attributes :func:`planner.symbolic_state` reads, without building a World."""

    __slots__ = ("book", "grid", "y", "x", "inv")

    def __init__(self, book, grid, y, x, inv) -> None:
        self.book, self.grid, self.y, self.x, self.inv = book, grid, y, x, inv


def vary(
    book: Cookbook,
    spec: TaskSpec,
    grid: np.ndarray,
    y: int,
    x: int,
    rng: np.random.Generator,
    variants: Variants = RETRIEVAL_VARIANTS,
) -> tuple[np.ndarray, dict[str, int]]:
    """A variant of the world ``(grid, y, x)`` (see :class:`Variants`): (new grid, inventory
    {kind name: count}). The agent's cell never changes; the grid is copied."""
    if not variants.active:
        return grid.copy(), {}
    from optlib.envs.craftworld.planner import _search, symbolic_state

    holdable, missable, useless = _variant_pools(book, spec.goal)
    for _ in range(20):
        g = grid.copy()
        inv = np.zeros(book.n_kinds, dtype=np.int16)
        if holdable and rng.random() < variants.held:
            n = min(len(holdable), 1 + int(rng.random() < 0.5))
            for k in rng.choice(len(holdable), size=n, replace=False).tolist():
                inv[holdable[k]] += 1
        if useless and rng.random() < variants.distractor:
            inv[useless[int(rng.integers(len(useless)))]] += 1
        if missable and rng.random() < variants.missing:
            gone = missable[int(rng.integers(len(missable)))]
            g[g == gone + 1] = 0
        for item, obstacle in spec.pockets:
            if rng.random() < variants.opened and (g == item + 1).any():
                g[g == obstacle + 1] = 0  # obstacles only ever wall pockets in
        if inv[spec.goal] > 0:
            continue
        if _search(book, spec.goal, symbolic_state(_Sym(book, g, y, x, inv)), 16):
            return g, {book.kinds[k]: int(inv[k]) for k in np.flatnonzero(inv).tolist()}
    return grid.copy(), {}
