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

from collections import deque

from optlib.envs.craftworld.world import DX, DY, N_ACTIONS, USE, World


def _key(w: World) -> tuple:
    return (w.y, w.x, w.facing, w.grid_key(), w.inv.tobytes())


def shortest_steps(world: World, max_steps: int) -> int | None:
    """The clock ``t`` at which the fastest way to the goal gets there from ``world`` (whose own
    ``t`` counts), or None if the goal cannot be reached within ``max_steps``.

    Moves change only the agent's cell and facing, so a search node is ``(layout, y, x,
    facing)``: a *layout* (grid and inventory, one :class:`World` kept per layout) is copied and
    played only where USE changes it. The same search as :func:`shortest_steps_by_copies`, which
    copies the world at every node, 20-50 times faster."""
    if world.goal_reached:
        return world.t
    layouts = [world]
    index = {(world.grid_key(), world.inv.tobytes()): 0}
    used: dict[tuple[int, int, int], int | None] = {}
    """USE's outcome per (layout, faced cell): the new layout, -1 for the goal, None for none
    (nothing changes, or an unneeded pick-up)."""
    start = (0, world.y, world.x, world.facing)
    seen = {start}
    layer = [start]
    t = world.t
    while layer and t < max_steps:
        t += 1
        nxt = []
        for lid, y, x, facing in layer:
            grid = layouts[lid].grid
            for a in range(USE):  # moves: a turn, and a step where the cell is free
                ny, nx = y + DY[a], x + DX[a]
                n = (lid, ny, nx, a) if grid[ny, nx] == 0 else (lid, y, x, a)
                if n not in seen:
                    seen.add(n)
                    nxt.append(n)
            r, c = y + DY[facing], x + DX[facing]
            if grid[r, c] == 0:
                continue  # USE on an empty cell changes nothing
            cell = (lid, r, c)
            if cell not in used:
                used[cell] = _use(layouts, index, lid, y, x, facing)
            out = used[cell]
            if out == -1:
                return t
            if out is not None:
                n = (out, y, x, facing)
                if n not in seen:
                    seen.add(n)
                    nxt.append(n)
        layer = nxt
    return None


def _use(layouts: list[World], index: dict, lid: int, y: int, x: int, facing: int) -> int | None:
    """Play USE by the world's own rules on a copy of layout ``lid``: the layout it leads to
    (added where new), -1 if that reaches the goal, None if nothing changes or it picks up
    what the goal never needs."""
    base = layouts[lid]
    w = base.copy()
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
