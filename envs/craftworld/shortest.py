"""The fewest primitive steps from a CraftWorld state to its goal: what the best possible policy
takes, whatever its options.

A breadth-first search over whole world states (agent cell and facing, grid, inventory) with the
five primitive actions, played by :meth:`World.apply` itself, so the rules are the env's. It skips
pick-ups the goal does not need: each costs -0.3, worth about 30 steps at gamma 0.99, more than a
shortcut through one cell of a 10 x 10 interior can save. Every step costs the same, so the first
depth that reaches the goal is the optimum, and the goal reward ``gamma**t`` is the most any agent
can score from that state (``adaptation.experiments.primitive_optimum``).
"""

from __future__ import annotations

import functools
from collections import deque
from collections.abc import Callable

import numpy as np

from optlib.envs.craftworld.cookbook import Cookbook
from optlib.envs.craftworld.options import CraftOption
from optlib.envs.craftworld.world import (
    CELL_STEP,
    DX,
    DY,
    N_ACTIONS,
    SIZE,
    USE,
    TaskSpec,
    World,
    bitmask,
    shift_cells,
)


def _key(w: World) -> tuple:
    return (w.y, w.x, w.facing, w.grid_key(), w.inv.tobytes())


def shortest_steps(world: World, max_steps: int) -> int | None:
    """The clock ``t`` at which the fastest way to the goal gets there from ``world`` (whose own
    ``t`` counts), or None if the goal cannot be reached within ``max_steps``.

    Moves change only the agent's cell and facing, so the search runs per *layout* (grid and
    inventory, one :class:`World` kept per layout, copied and played only where USE changes it)
    and, within a layout, on whole layers of states at once: the states of one facing are the
    bits of a Python int (bit ``r * SIZE + c``), and a move is a shift of the layer (into a
    free cell) or the layer kept in place (against a blocked one, a turn). Only the states that
    face something USE may act on are looked at one by one. The same breadth-first search as
    :func:`shortest_steps_by_copies`, which copies the world at every node (tested against it),
    20-35 times faster (``experiments/steps_excess.py``'s ``search_ms``: 0.33 against 6.8 ms a
    plank world, 1.0 against 37 ms a bridge one, each world's reset included)."""
    return _search(world, max_steps, None)


Visit = Callable[[int, World, list[int]], None]
"""``visit(t, layout, fresh)``: the states first reached at clock ``t`` in one layout (a world
of that grid and inventory; ``fresh[f]``: the cells, as bits, reached facing ``f``)."""


def _search(world: World, max_steps: int, visit: Visit | None) -> int | None:
    """:func:`shortest_steps`, calling ``visit`` with every layer of new states as it grows."""
    if world.goal_reached:
        return world.t
    layouts = [world]
    index = {(world.grid_key(), world.inv.tobytes()): 0}
    masks: list[tuple[tuple[int, ...], tuple[int, ...]]] = [_masks(world)]
    used: dict[tuple[int, int, int], int | None] = {}
    """USE's outcome per (layout, faced cell): as in ``_use``."""
    # per layout: the states reached (one int per facing) and the layer being grown
    seen = [[0, 0, 0, 0]]
    layer = {0: [0, 0, 0, 0]}
    cell = world.y * SIZE + world.x
    seen[0][world.facing] = layer[0][world.facing] = 1 << cell
    t = world.t
    if visit is not None:
        visit(t, world, layer[0])
    while layer and t < max_steps:
        t += 1
        nxt: dict[int, list[int]] = {}
        for lid, planes in layer.items():
            ahead, faces = masks[lid]
            here = planes[0] | planes[1] | planes[2] | planes[3]
            grown = nxt.setdefault(lid, [0, 0, 0, 0])
            for a in range(USE):  # moves: a step where the cell ahead is free, else a turn
                grown[a] |= shift_cells(here & ahead[a], CELL_STEP[a]) | (here & ~ahead[a])
            for f in range(USE):  # USE: only from the states that face what it may act on
                m = planes[f] & faces[f]
                while m:
                    low = m & -m
                    m ^= low
                    c = low.bit_length() - 1
                    y, x = divmod(c, SIZE)
                    key = (lid, y + DY[f], x + DX[f])
                    if key not in used:
                        used[key] = _use(layouts, index, lid, y, x, f)
                        while len(masks) < len(layouts):
                            masks.append(_masks(layouts[len(masks)]))
                            seen.append([0, 0, 0, 0])
                    out = used[key]
                    if out == -1:
                        return t
                    if out is not None:
                        nxt.setdefault(out, [0, 0, 0, 0])[f] |= low
        layer = {}
        for lid, grown in nxt.items():
            s = seen[lid]
            fresh = [grown[f] & ~s[f] for f in range(USE)]
            if fresh[0] | fresh[1] | fresh[2] | fresh[3]:
                for f in range(USE):
                    s[f] |= fresh[f]
                layer[lid] = fresh
                if visit is not None:
                    visit(t, layouts[lid], fresh)
    return None


def finishing_legs(
    world: World, options: list[CraftOption], max_steps: int
) -> tuple[int, list[int]]:
    """The fastest clock ``T`` to the goal from ``world`` (as :func:`shortest_steps`), and the
    lengths of every option run that ends a fastest path: from each state first reached at
    ``t`` where an option of ``options`` is available, its run (its own shortest walk) whose end
    reaches the goal at ``t + d == T``, with no stray pick-up. ``(T, [])`` if no option can end
    one; ``(-1, [])`` if the goal cannot be reached within ``max_steps``.

    A fastest path's last decision pays the goal's +1 discounted over its own length, so these
    lengths bound R_av among the paths with the best return (``adaptation.experiments``): an
    agent that hands over to an option as early as a fastest path allows scores
    ``gamma**(max(d) - 1)``, one that plays the last step itself 1. What a pre-encoded option's
    run makes (its kind, used with the layout's inventory) is the same from every state of a
    layout, so each option is tried once per layout and timed only in the layouts where it
    finishes."""
    runs: list[tuple[int, int]] = []
    finishes: dict[tuple[int, int], bool] = {}
    """Per (layout, option): whether the option's run ends at the goal there."""

    def visit(t: int, layout: World, fresh: list[int]) -> None:
        ready = [
            (i, o)
            for i, o in enumerate(options)
            if finishes.get((id(layout), i), True) and o.useful(layout.inv)
        ]
        if not ready:
            return
        w = layout.copy(observe=False)  # one probe per layer, moved from state to state
        w.t = t
        for f, cells in enumerate(fresh):
            while cells:
                low = cells & -cells
                cells ^= low
                w.y, w.x = divmod(low.bit_length() - 1, SIZE)
                w.facing = f
                for i, o in ready:
                    key = (id(layout), i)
                    if key not in finishes:  # its first run in the layout says what it makes
                        if not o.can_start(w):
                            continue
                        d = _finishes(o, w)
                        finishes[key] = d is not None
                    elif finishes[key]:
                        d = _duration(o, w)
                    else:
                        continue
                    if d is not None:
                        runs.append((t, d))

    best = _search(world, max_steps, visit)
    if best is None:
        return -1, []
    return best, [d for t, d in runs if t + d == best]


def _duration(option: CraftOption, world: World) -> int | None:
    """Steps of ``option``'s run from ``world`` (None: it cannot start): with one leg, its
    field's steps to USE and the USE; with a pocket's wall on the way, its whole run."""
    if option.wall is not None:
        return option.teleport(world).duration or None
    leg = option.leg(world)
    return None if leg is None else 1 + leg.at(world.y * SIZE + world.x, world.facing)


def _finishes(option: CraftOption, world: World) -> int | None:
    """The length of ``option``'s run from ``world`` if its end reaches the goal with no stray
    pick-up, else None (``world`` is left as it was)."""
    run = option.teleport(world)
    w = world.copy(observe=False)
    for a in run.actions:
        if w.apply(a) < 0:
            return None
    return run.duration if run.actions and w.goal_reached else None


def _masks(w: World) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Per direction, the cells whose neighbour that way is free (a move steps there) and those
    whose neighbour that way holds something the search may USE (:func:`_acts_on`)."""
    flat = w.grid.ravel()
    free, acted_on = bitmask(flat == 0), bitmask(_acts_on(w.book, w.spec)[flat])
    ahead = tuple(shift_cells(free, -st) for st in CELL_STEP)
    faces = tuple(shift_cells(acted_on, -st) for st in CELL_STEP)
    return ahead, faces


@functools.cache
def _acts_on(book: Cookbook, spec: TaskSpec) -> np.ndarray:
    """Per cell code: whether USE facing it can change anything that the search keeps. Not an
    empty cell, not the boundary (``World.apply`` changes nothing there) and not a primitive
    that the goal never needs (its pick-up costs the penalty, and the search skips it)."""
    out = np.zeros(book.n_kinds + 1, dtype=bool)
    for k in range(book.n_kinds):
        primitive = k not in book.obstacles and k not in book.at_workshop and k != book.boundary
        out[k + 1] = k != book.boundary and not (primitive and spec.penalty[k] < 0)
    return out


def _use(layouts: list[World], index: dict, lid: int, y: int, x: int, facing: int) -> int | None:
    """Play USE by the world's own rules on a copy of layout ``lid``: the layout it leads to
    (added where new), -1 if that reaches the goal, None if nothing changes or it picks up
    what the goal never needs."""
    base = layouts[lid]
    w = base.copy(observe=False)
    w.y, w.x, w.facing = y, x, facing
    if w.apply(USE) < 0:
        return None
    if w.goal_reached:
        return -1
    key = (w.grid_key(), w.inv.tobytes())
    if key == (base.grid_key(), base.inv.tobytes()):
        return None
    if key not in index:
        index[key] = len(layouts)
        layouts.append(w)
    return index[key]


def shortest_steps_by_copies(world: World, max_steps: int) -> int | None:
    """:func:`shortest_steps` by the plainest search: a copy of the world at every node (the
    reference the faster search is tested against)."""
    if world.goal_reached:
        return world.t
    seen = {_key(world)}
    layer = deque([world])
    while layer and layer[0].t < max_steps:
        nxt: deque[World] = deque()
        for w in layer:
            for a in range(N_ACTIONS):
                n = w.copy()
                if n.apply(a) < 0:  # an unneeded pick-up
                    continue
                if n.goal_reached:
                    return n.t
                k = _key(n)
                if k not in seen:
                    seen.add(k)
                    nxt.append(n)
        layer = nxt
    return None
