"""The CraftWorld planner: option sequences that make a goal item, shortest first.

It searches a symbolic model of the world, breadth first over option sequences: the state is
the inventory (counts of every kind), how many of each primitive the agent can still reach, and
whether each guarded pocket is open. The options' effects in that model:

* ``get_<p>`` - one more ``p`` (one fewer in the world). A guarded primitive (gold, gem) whose
  pocket is closed needs its obstacle's tool: the option first USEs the tool on the obstacle
  (a bridge is used up on water, an axe is kept after stone), which opens the pocket.
* ``use_<w>`` - the workshop's crafting rule: the most specific recipe at ``w`` that the
  inventory allows (ties by cookbook order) consumes its ingredients and adds its item. A USE
  that crafts nothing is not a step of any plan.

Only the options some way of making the goal involves are searched (``get_`` for the
primitives in ``Cookbook.needs``, ``use_`` for the workshops in ``Cookbook.tree``).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np

from optlib.envs.craftworld.cookbook import Cookbook
from optlib.envs.craftworld.world import SIZE, World, _reach

SymState = tuple[tuple[int, ...], tuple[int, ...], tuple[bool, ...]]
"""(inventory counts per kind, reachable count per primitive, open flag per guarded primitive)."""


def option_names(book: Cookbook) -> list[str]:
    """``get_<primitive>`` for every primitive, then ``use_<workshop>`` for every workshop."""
    return [f"get_{book.kinds[p]}" for p in book.primitives] + [
        f"use_{book.kinds[w]}" for w in book.workshops
    ]


def _moves(book: Cookbook, goal: int) -> list[tuple[str, int, int]]:
    """The (verb, kind, option index) moves the search tries for ``goal``, in option order."""
    needs, tree = book.needs(goal), book.tree(goal)
    moves = [("get", p, i) for i, p in enumerate(book.primitives) if p in needs]
    n = len(book.primitives)
    moves += [("use", w, n + i) for i, w in enumerate(book.workshops) if w in tree]
    return moves


def _step(book: Cookbook, s: SymState, verb: str, kind: int) -> SymState | None:
    inv, counts, opened = s
    if verb == "get":
        i = book.primitives.index(kind)
        if counts[i] <= 0:
            return None
        new_inv = list(inv)
        new_open = opened
        guard = book.tool_of(kind)
        if guard is not None:
            gi = list(book.guarded).index(kind)
            if not opened[gi]:
                if inv[guard.tool] <= 0:
                    return None
                if guard.consumed:
                    new_inv[guard.tool] -= 1
                new_open = opened[:gi] + (True,) + opened[gi + 1 :]
        new_inv[kind] += 1
        new_counts = counts[:i] + (counts[i] - 1,) + counts[i + 1 :]
        return tuple(new_inv), new_counts, new_open
    recipe = book.craft(kind, inv)
    if recipe is None:
        return None
    new_inv = list(inv)
    for k, c in recipe.use:
        new_inv[k] -= c
    new_inv[recipe.item] += 1
    return tuple(new_inv), counts, opened


@functools.lru_cache(maxsize=4096)
def _search(
    book: Cookbook, goal: int, start: SymState, max_depth: int
) -> tuple[tuple[int, ...], ...]:
    moves = _moves(book, goal)
    layer: dict[SymState, list[tuple[int, ...]]] = {start: [()]}
    seen = {start}
    cap = 64  # sequences kept per symbolic state: enough variety, bounded memory
    for _ in range(max_depth + 1):
        hits = sorted(seq for s, seqs in layer.items() if s[0][goal] > 0 for seq in seqs)
        if hits:
            return tuple(hits)
        nxt: dict[SymState, list[tuple[int, ...]]] = {}
        for s, seqs in layer.items():
            for verb, kind, oi in moves:
                s2 = _step(book, s, verb, kind)
                if s2 is None or s2 in seen:
                    continue
                lst = nxt.setdefault(s2, [])
                room = cap - len(lst)
                if room > 0:
                    lst.extend(seq + (oi,) for seq in seqs[:room])
        if not nxt:
            break
        seen.update(nxt)
        layer = nxt
    return ()


def symbolic_state(world: World) -> SymState:
    """The planner's model of ``world``: inventory, reachable primitives, open pockets."""
    book = world.book
    flat = world.grid.ravel()
    free = 0
    for i in np.flatnonzero(flat == 0).tolist():
        free |= 1 << i
    reach = _reach(free, world.y * SIZE + world.x)
    near = reach | (reach << 1) | (reach >> 1) | (reach << SIZE) | (reach >> SIZE)
    counts = []
    opened = []
    guarded = list(book.guarded)
    for p in book.primitives:
        cells = np.flatnonzero(flat == p + 1).tolist()
        direct = [i for i in cells if (near >> i) & 1]
        n = len(direct)
        if p in book.guarded:
            is_open = bool(direct) or not cells
            if not direct:
                # closed pocket: reachable if a wall cell next to it can be reached
                wall = book.guarded[p] + 1
                for i in cells:
                    nbrs = (i - 1, i + 1, i - SIZE, i + SIZE)
                    if any(flat[j] == wall and (near >> j) & 1 for j in nbrs):
                        n += 1
            opened.append(is_open)
        counts.append(n)
    assert len(opened) == len(guarded)
    return tuple(int(v) for v in world.inv), tuple(counts), tuple(opened)


def plan(
    book: Cookbook, goal: int, world: World, *, max_plans: int = 16, max_depth: int = 16
) -> list[list[str]]:
    """Option sequences that make ``goal`` from ``world``, shortest first (ties by option order).

    Every sequence of the minimal length is returned (up to ``max_plans``); [] if none exists
    within ``max_depth`` options. A goal already held gives ``[[]]``.
    """
    names = option_names(book)
    seqs = _search(book, goal, symbolic_state(world), max_depth)
    return [[names[i] for i in seq] for seq in seqs[:max_plans]]


@functools.cache
def supply(book: Cookbook, goal: int) -> dict[int, int]:
    """How many of each primitive the hungriest shortest plan (from nothing) picks up."""
    start = (
        (0,) * book.n_kinds,
        tuple(9 for _ in book.primitives),
        tuple(False for _ in book.guarded),
    )
    seqs: Sequence[tuple[int, ...]] = _search(book, goal, start, 16)
    out: dict[int, int] = {}
    for seq in seqs:
        for i, p in enumerate(book.primitives):
            out[p] = max(out.get(p, 0), seq.count(i))
    return out
