"""CraftWorld's pre-encoded options: ``get_<primitive>`` and ``use_<workshop>``.

Each option walks a shortest path (in primitive steps, turns included) to face the nearest cell
of its target kind and USEs it. The path is the greedy descent of a distance field over
(cell, facing) states (see :func:`distance_field`), with ties broken by the lowest action index. The field depends only on the grid, so the action chosen in every state along the
path continues the same path: primitive mode (one ``policy`` call per step) and teleport mode
(the env plays the whole path in one SMDP step) give the same trajectory, reward and world.

A guarded primitive (gold behind water, gem behind stone) whose pocket is closed is reached in
two legs: to face a wall cell of its pocket and USE the held tool on it (a bridge is used up, an
axe is kept), then to the primitive itself. Without the tool the option cannot start.
"""

from __future__ import annotations

from collections import deque

from optlib.envs.craftworld.cookbook import Cookbook
from optlib.envs.craftworld.world import DX, DY, SIZE, USE, World
from optlib.envs.options import Option, TeleportResult

UNREACHABLE = 1 << 30
_STEP = tuple(DY[a] * SIZE + DX[a] for a in range(4))


def distance_field(free: list[bool], targets: set[int]) -> list[int]:
    """Steps-to-USE from every (cell, facing) state (index ``cell * 4 + facing``).

    0 means the agent faces a target cell now; a move into a free cell moves and turns, a move
    into a blocked cell only turns. Unreachable states hold ``UNREACHABLE``.

    Computed from one breadth-first search over cells: from a cell next to a target it takes
    one turn (or nothing, facing it); from any other cell ``c`` the facing does not matter and
    it takes ``1 + D(c)``, with ``D`` the walking distance to the nearest cell that is next to a
    target (then turn) or one step behind such a cell in line with the target (then step in,
    arriving face to face).
    """
    n = SIZE * SIZE
    step = _STEP
    beside: set[int] = set()
    sources: set[int] = set()
    for t in targets:
        for a in range(4):
            c = t - step[a]  # standing at c facing a looks at t
            if 0 <= c < n and free[c]:
                beside.add(c)
                sources.add(c)
                p = c - step[a]
                if free[p]:
                    sources.add(p)
    walk = [UNREACHABLE] * n
    queue: deque[int] = deque(sources)
    for c in sources:
        walk[c] = 0
    while queue:
        c = queue.popleft()
        d = walk[c] + 1
        for s in step:
            q = c + s
            if free[q] and walk[q] == UNREACHABLE:
                walk[q] = d
                queue.append(q)
    dist = [UNREACHABLE] * (n * 4)
    for c in range(n):
        if not free[c] or walk[c] == UNREACHABLE:
            continue
        if c in beside:
            for f in range(4):
                dist[c * 4 + f] = 0 if c + step[f] in targets else 1
        else:
            d = 1 + walk[c]
            dist[c * 4 : c * 4 + 4] = (d, d, d, d)
    return dist


def descend(free: list[bool], dist: list[int], cell: int, facing: int) -> int:
    """The action that lowers ``dist`` from (cell, facing): USE at 0, else the lowest move."""
    here = dist[cell * 4 + facing]
    if here == 0:
        return USE
    for a in range(4):
        n = cell + _STEP[a]
        s = (n if free[n] else cell) * 4 + a
        if dist[s] == here - 1:
            return a
    raise RuntimeError("descend called from an unreachable state")


class CraftOption(Option):
    """A scripted CraftWorld option; ``kind`` is the target kind's index in the cookbook."""

    def __init__(self, book: Cookbook, name: str, kind: int, *, description: str) -> None:
        self.book = book
        self.name = name
        self.kind = kind
        self.code = kind + 1
        self.description = description
        guard = book.tool_of(kind)
        self.wall = None if guard is None else book.guarded[kind] + 1
        self.tool = None if guard is None else guard.tool
        self._cache: dict[tuple[bytes, bool], tuple[list[bool], list[int]]] = {}

    # -- fields -------------------------------------------------------------------------------
    def _field(self, world: World, gate: bool) -> tuple[list[bool], list[int]]:
        """(free cells, distance field) of this grid, cached: grids only change on a USE."""
        flat = world.grid.ravel()
        key = (flat.tobytes(), gate)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        free = (flat == 0).tolist()
        codes = flat.tolist()
        if gate:  # wall cells of a pocket that holds the target
            pockets = [i for i, v in enumerate(codes) if v == self.code]
            targets = {
                j
                for i in pockets
                for j in (i - 1, i + 1, i - SIZE, i + SIZE)
                if codes[j] == self.wall
            }
        else:
            targets = {i for i, v in enumerate(codes) if v == self.code}
        hit = (free, distance_field(free, targets))
        if len(self._cache) > 256:  # bounded memory
            self._cache.clear()
        self._cache[key] = hit
        return hit

    def _leg(self, world: World) -> tuple[list[bool], list[int]] | None:
        """The field to follow now: straight to the target, else to its pocket's wall."""
        s = (world.y * SIZE + world.x) * 4 + world.facing
        free, dist = self._field(world, False)
        if dist[s] < UNREACHABLE:
            return free, dist
        if self.wall is not None and world.inv[self.tool] > 0:
            free, dist = self._field(world, True)
            if dist[s] < UNREACHABLE:
                return free, dist
        return None

    # -- the option interface ------------------------------------------------------------------
    def can_start(self, state: World) -> bool:
        """A target cell can be reached (for a closed pocket: with its tool held)."""
        return self._leg(state) is not None

    def policy(self, state: World) -> int:
        """The next action of the shortest path; USE when no path is left (``should_stop``)."""
        leg = self._leg(state)
        if leg is None:
            return USE
        free, dist = leg
        return descend(free, dist, state.y * SIZE + state.x, state.facing)

    def should_stop(self, state: World) -> bool:
        """Stop once the last USE acted on the target kind, or when it cannot be reached."""
        return state.used_on == self.kind or self._leg(state) is None

    def distance(self, state: World) -> int:
        """Primitive steps the option takes from ``state`` (its teleport duration)."""
        return self.teleport(state).duration

    def teleport(self, state: World) -> TeleportResult:
        """The whole run, simulated on a copy of ``state``: duration and the actions."""
        if not self.can_start(state):
            return TeleportResult(0, [])
        sim = state.copy()
        actions: list[int] = []
        for _ in range(self.max_steps):
            a = self.policy(sim)
            sim.apply(a)
            actions.append(a)
            if self.should_stop(sim):
                break
        return TeleportResult(len(actions), actions)


def build_options(book: Cookbook) -> dict[str, CraftOption]:
    """Every pre-encoded option of ``book``, by name, in option order."""
    out: dict[str, CraftOption] = {}
    for p in book.primitives:
        name = book.kinds[p]
        desc = f"Walk the shortest path to the nearest {name} and pick it up."
        guard = book.tool_of(p)
        if guard is not None:
            wall, tool = book.kinds[book.guarded[p]], book.kinds[guard.tool]
            desc += f" Its {wall} wall is first removed with a held {tool}."
        out[f"get_{name}"] = CraftOption(book, f"get_{name}", p, description=desc)
    for w in book.workshops:
        name = book.kinds[w]
        desc = f"Walk the shortest path to {name} and USE it (crafts what the inventory allows)."
        out[f"use_{name}"] = CraftOption(book, f"use_{name}", w, description=desc)
    return out
