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

from optlib.envs.craftworld.world import N_ACTIONS, World


def _key(w: World) -> tuple:
    return (w.y, w.x, w.facing, w.grid_key(), w.inv.tobytes())


def shortest_steps(world: World, max_steps: int) -> int | None:
    """The clock ``t`` at which the fastest way to the goal gets there from ``world`` (whose own
    ``t`` counts), or None if the goal cannot be reached within ``max_steps``."""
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
