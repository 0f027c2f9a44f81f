"""CraftWorld's pre-encoded options: ``get_<primitive>`` and ``use_<workshop>``.

Each option walks a shortest path (in primitive steps, turns included) to face the nearest cell
of its target kind and USEs it. The path is the greedy descent of a distance field over
(cell, facing) states (see :class:`Field`), with ties broken by the lowest action index. The
field depends only on the grid, so the action chosen in every state along the
path continues the same path: primitive mode (one ``policy`` call per step) and teleport mode
(the env plays the whole path in one SMDP step) give the same trajectory, reward and world.

A guarded primitive (gold behind water, gem behind stone) whose pocket is closed is reached in
two legs: to face a wall cell of its pocket and USE the held tool on it (a bridge is used up, an
axe is kept), then to the primitive itself. Without the tool the option cannot start.
"""

from __future__ import annotations

import numpy as np

from optlib.envs.craftworld.cookbook import Cookbook
from optlib.envs.craftworld.world import CELL_STEP, SIZE, USE, World, bitmask, shift_cells
from optlib.envs.options import Option, TeleportResult

UNREACHABLE = 1 << 30


class Field:
    """Steps-to-USE from every (cell, facing) state towards a set of target cells.

    0 means the agent faces a target now; a move into a free cell moves and turns, a move into a
    blocked cell only turns. From a cell next to a target it takes one turn (or nothing, facing
    it); from any other cell ``c`` the facing does not matter and it takes ``1 + walk[c]``, with
    ``walk`` the walking distance to the nearest cell that is next to a target (then turn) or one
    step behind such a cell in line with the target (then step in, arriving face to face).
    Cells are bits of Python ints (bit ``r * SIZE + c``): the breadth-first search grows whole
    layers at once and keeps them as they are (``layers[d]``: the cells at walking distance
    ``d``), so a field costs a few shifts per layer, and a lookup one bit test per layer.
    """

    __slots__ = ("free", "targets", "beside", "layers", "reach")

    def __init__(self, free: int, targets: int) -> None:
        beside = sources = 0
        for st in CELL_STEP:
            c = shift_cells(targets, -st) & free  # standing at c facing along st looks at a target
            beside |= c
            sources |= c | (shift_cells(c, -st) & free)
        layers = []
        layer, seen = sources, sources
        while layer:
            layers.append(layer)
            grown = layer << 1 | layer >> 1 | layer << SIZE | layer >> SIZE
            layer = grown & free & ~seen
            seen |= layer
        self.free, self.targets, self.beside = free, targets, beside
        self.layers, self.reach = layers, seen

    def reaches(self, cell: int) -> bool:
        """Whether a target can be faced from ``cell``."""
        return bool((self.reach >> cell) & 1)

    def walk(self, cell: int) -> int:
        """The walking distance from ``cell`` (see the class); ``UNREACHABLE`` if none."""
        if not (self.reach >> cell) & 1:
            return UNREACHABLE
        for d, layer in enumerate(self.layers):
            if (layer >> cell) & 1:
                return d
        raise AssertionError("a reached cell is in some layer")

    def at(self, cell: int, facing: int) -> int:
        """Steps to USE from (cell, facing); ``UNREACHABLE`` if no target can be faced."""
        if not (self.reach >> cell) & 1:
            return UNREACHABLE
        if (self.beside >> cell) & 1:
            return 0 if (self.targets >> (cell + CELL_STEP[facing])) & 1 else 1
        return 1 + self.walk(cell)

    def descend(self, cell: int, facing: int) -> int:
        """The action that lowers the distance: USE at 0, else the lowest move that does."""
        here = self.at(cell, facing)
        if here == 0:
            return USE
        if here == UNREACHABLE:
            raise RuntimeError("descend called from an unreachable state")
        # at(m, a) == here - 1, tested bit by bit: a cell beside a target is 0 facing it and 1
        # otherwise, any other reached cell at walking distance here - 2
        below = self.layers[here - 2] if here >= 2 else 0
        for a in range(4):
            n = cell + CELL_STEP[a]
            m = n if (self.free >> n) & 1 else cell
            if (self.beside >> m) & 1:
                step = 0 if (self.targets >> (m + CELL_STEP[a])) & 1 else 1
                if step == here - 1:
                    return a
            elif (below >> m) & 1:
                return a
        raise RuntimeError("descend found no move down from a reached state")


def _bits(cells) -> int:
    out = 0
    for i in cells:
        out |= 1 << int(i)
    return out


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
        self._cache: dict[tuple[bytes, bool], Field] = {}
        self._last: tuple = (None, None, None)

    # -- fields -------------------------------------------------------------------------------
    def field(self, world: World, gate: bool) -> Field:
        """The distance field of this grid (``gate``: to its pocket's wall), cached by the grid's
        bytes: grids only change on a USE. ``world`` needs only ``grid`` and ``grid_key()``."""
        grid = world.grid_key()
        if grid is self._last[0] and gate is self._last[1]:  # the same grid as the last call
            return self._last[2]
        key = (grid, gate)
        hit = self._cache.get(key)
        if hit is not None:
            self._last = (grid, gate, hit)
            return hit
        flat = world.grid.ravel()
        cells = np.flatnonzero(flat == self.code).tolist()
        if gate:  # wall cells of a pocket that holds the target
            targets = _bits(
                j for i in cells for j in (i - 1, i + 1, i - SIZE, i + SIZE) if flat[j] == self.wall
            )
        else:
            targets = _bits(cells)
        free = bitmask(flat == 0)
        hit = Field(free, targets)
        if len(self._cache) > 256:  # bounded memory
            self._cache.clear()
        self._cache[key] = hit
        self._last = (grid, gate, hit)
        return hit

    def leg(self, world: World) -> Field | None:
        """The field to follow now: straight to the target, else to its pocket's wall (None:
        neither can be reached). Moves leave it the same; only a USE can change it."""
        cell = world.y * SIZE + world.x
        field = self.field(world, False)
        if field.reaches(cell):
            return field
        if self.wall is not None and world.inv[self.tool] > 0:
            field = self.field(world, True)
            if field.reaches(cell):
                return field
        return None

    # -- the option interface ------------------------------------------------------------------
    def can_start(self, state: World) -> bool:
        """A target cell can be reached (for a closed pocket: with its tool held)."""
        return self.leg(state) is not None

    def available(self, state: World) -> bool:
        """Startable, and not pointless: ``get_X`` while X is held, or ``use_W`` where nothing
        can be crafted with the inventory, would change nothing that matters."""
        # the inventory first: it is cheaper than the distance field that can_start builds
        return self.useful(state.inv) and self.can_start(state)

    def useful(self, inv: np.ndarray) -> bool:
        """Whether :meth:`available` can hold with inventory ``inv``: ``get_X`` with no X held,
        ``use_W`` with something to craft there."""
        if self.kind in self.book.at_workshop:
            return self.book.craft(self.kind, inv) is not None
        return inv[self.kind] == 0

    def policy(self, state: World) -> int:
        """The next action of the shortest path; USE when no path is left (``should_stop``)."""
        leg = self.leg(state)
        if leg is None:
            return USE
        return leg.descend(state.y * SIZE + state.x, state.facing)

    def should_stop(self, state: World) -> bool:
        """Stop once the last USE acted on the target kind, or when it cannot be reached."""
        return state.used_on == self.kind or self.leg(state) is None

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
