"""The symbolic world of the Kitchen: objects, what holds what, and iTHOR's rules.

The world knows nothing about geometry: which surface point (a 0.25 m cell of counter, table, a
burner, the Microwave or the Toaster) an object stands on is an integer, and the env decides
whether the agent can reach it. The planner runs the same rules without geometry, so a recipe
that the planner accepts is one the env accepts (given reachable points, which layouts ensure).
"""

from __future__ import annotations

import numpy as np

from optlib.envs.kitchen.spec import (
    BROKEN,
    COFFEE,
    COOKED,
    N_OBJECTS,
    N_WORLD_ATTRS,
    OBJ,
    OPEN,
    PICKED,
    SLICED,
    SPEC,
    WATER,
    WINE,
    Action,
)

_MICROWAVE = OBJ["Microwave"]
_TOASTER = OBJ["Toaster"]
_STOVE = OBJ["StoveBurner"]
_BREAD, _BREAD_SLICED = OBJ["Bread"], OBJ["BreadSliced"]
_EGG, _EGG_CRACKED = OBJ["Egg"], OBJ["EggCracked"]
_NAMES = SPEC.objects
_FIXTURES = frozenset(SPEC.fixtures)


class World:
    """Mutable symbolic state. ``act`` applies one object action or explains why it cannot."""

    __slots__ = (
        "present",
        "attr",
        "parent",
        "spot",
        "occupant",
        "point_owner",
        "fixture_points",
        "held",
        "microwave_on",
    )

    def __init__(self, point_owner: np.ndarray, fixture_points: dict[int, np.ndarray]) -> None:
        n = N_OBJECTS
        self.present = np.zeros(n, dtype=bool)
        self.attr = np.zeros((n, N_WORLD_ATTRS), dtype=np.uint8)
        self.parent = np.full(n, -1, dtype=np.int64)
        """Direct receptacle of each object (-1: held, absent, or a fixture)."""
        self.spot = np.full(n, -1, dtype=np.int64)
        """Surface point an object stands on directly (-1 if inside a movable receptacle)."""
        self.occupant = np.full(len(point_owner), -1, dtype=np.int64)
        self.point_owner = point_owner
        self.fixture_points = fixture_points
        self.held = -1
        self.microwave_on = False

    # -- copies and identity ---------------------------------------------------------------
    def copy(self) -> World:
        w = World.__new__(World)
        w.present = self.present.copy()
        w.attr = self.attr.copy()
        w.parent = self.parent.copy()
        w.spot = self.spot.copy()
        w.occupant = self.occupant.copy()
        w.point_owner = self.point_owner  # immutable, shared
        w.fixture_points = self.fixture_points
        w.held = self.held
        w.microwave_on = self.microwave_on
        return w

    def key(self) -> bytes:
        """What matters for tasks (which exact counter cell an object is on does not)."""
        return b"".join(
            (
                self.present.tobytes(),
                self.attr.tobytes(),
                self.parent.tobytes(),
                bytes((self.held + 1, int(self.microwave_on))),
            )
        )

    # -- queries ---------------------------------------------------------------------------
    def ancestors(self, x: int) -> list[int]:
        out = []
        p = int(self.parent[x])
        while p >= 0:
            out.append(p)
            p = int(self.parent[p])
        return out

    def descendants(self, y: int) -> list[int]:
        out = []
        stack = [y]
        while stack:
            r = stack.pop()
            kids = np.flatnonzero((self.parent == r) & self.present)
            out.extend(int(k) for k in kids)
            stack.extend(int(k) for k in kids)
        return out

    def carried(self, x: int) -> bool:
        """True if ``x`` is held or inside/on the held object."""
        return self.held >= 0 and (x == self.held or self.held in self.ancestors(x))

    def hidden(self, x: int) -> bool:
        """Inside the closed Microwave (out of sight and reach, as in iTHOR)."""
        return not self.attr[_MICROWAVE, OPEN] and _MICROWAVE in self.ancestors(x)

    def root_point(self, x: int) -> int:
        """The surface point under ``x`` (through its receptacles); -1 when carried or absent."""
        while x >= 0:
            if self.spot[x] >= 0:
                return int(self.spot[x])
            x = int(self.parent[x])
        return -1

    def free_points(self, fixture: int) -> np.ndarray:
        pts = self.fixture_points.get(fixture)
        if pts is None or len(pts) == 0:
            return np.zeros(0, dtype=np.int64)
        return pts[self.occupant[pts] < 0]

    def containment(self) -> np.ndarray:
        """(20, 20) transitive containment: cell (x, y) = 1 when x is inside/on y."""
        c = np.zeros((N_OBJECTS, N_OBJECTS), dtype=np.float32)
        for x in np.flatnonzero(self.present):
            for p in self.ancestors(int(x)):
                c[x, p] = 1.0
        return c

    # -- placing (layout generation) ---------------------------------------------------------
    def place(self, x: int, receptacle: int, point: int = -1) -> None:
        """Put ``x`` on a receptacle during generation (no rules beyond occupancy)."""
        self.present[x] = True
        self.parent[x] = receptacle
        if point >= 0:
            self.spot[x] = point
            self.occupant[point] = x

    # -- the rules -----------------------------------------------------------------------------
    def check_target(self, x: int) -> str:
        if not self.present[x]:
            return f"{_NAMES[x]} is not in the kitchen"
        if self.hidden(x):
            return f"{_NAMES[x]} is inside the closed Microwave"
        return ""

    def act(self, a: Action, point: int = -1) -> str:
        """Apply object action ``a`` (``point``: where a Put on a fixture lands, -1 = any free).

        Returns "" on success, else the reason it failed (and the world is unchanged).
        """
        kind, x = a.kind, a.target
        if kind == "pickup":
            return self._pickup(x)
        if kind == "put":
            return self._put(x, point)
        if kind in ("slice", "break"):
            return self._transform(x, kind)
        if kind == "toggle_on":
            return self._toggle_on(x)
        if kind == "toggle_off":
            if not self.microwave_on:
                return "the Microwave is already off"
            self.microwave_on = False
            return ""
        if kind == "open":
            if self.attr[x, OPEN]:
                return f"the {_NAMES[x]} is already open"
            self.attr[x, OPEN] = 1
            self.microwave_on = False  # opening a running microwave stops it
            return ""
        if kind == "close":
            if not self.attr[x, OPEN]:
                return f"the {_NAMES[x]} is already closed"
            self.attr[x, OPEN] = 0
            return ""
        if kind == "fill":
            why = self.check_target(x)
            if why:
                return why
            if self.attr[x, COFFEE]:
                return f"the {_NAMES[x]} is already full of coffee"
            self.attr[x, COFFEE] = 1
            self.attr[x, WATER] = self.attr[x, WINE] = 0
            return ""
        return f"{a.name} is not an object action"

    def _pickup(self, x: int) -> str:
        if self.held >= 0:
            return f"the hand is full (holding {_NAMES[self.held]})"
        why = self.check_target(x)
        if why:
            return why
        if self.spot[x] >= 0:
            self.occupant[self.spot[x]] = -1
            self.spot[x] = -1
        self.parent[x] = -1
        self.held = x
        self.attr[x, PICKED] = 1
        return ""

    def check_put(self, y: int) -> str:
        h = self.held
        if h < 0:
            return "nothing is held"
        why = self.check_target(y)
        if why:
            return why
        if self.carried(y):
            return f"cannot put {_NAMES[h]} on {_NAMES[y]}, which is held"
        if not SPEC.compatible[h, y]:
            return f"{_NAMES[h]} does not fit on/in {_NAMES[y]}"
        if y == _MICROWAVE and not self.attr[y, OPEN]:
            return "the Microwave is closed"
        if y in _FIXTURES:
            if len(self.free_points(y)) == 0:
                return f"no free spot on {_NAMES[y]}"
        elif int(((self.parent == y) & self.present).sum()) >= SPEC.capacity[y]:
            return f"{_NAMES[y]} is full"
        return ""

    def _put(self, y: int, point: int) -> str:
        why = self.check_put(y)
        if why:
            return why
        h = self.held
        if y in _FIXTURES:
            if point < 0:
                point = int(self.free_points(y)[0])
            elif self.point_owner[point] != y or self.occupant[point] >= 0:
                return f"spot {point} is not a free spot of {_NAMES[y]}"
            self.spot[h] = point
            self.occupant[point] = h
        self.parent[h] = y
        self.attr[h, PICKED] = 0
        self.held = -1
        return ""

    def _transform(self, x: int, kind: str) -> str:
        why = self.check_target(x)
        if why:
            return why
        if self.carried(x):
            return f"put the {_NAMES[x]} down first"
        flag = SLICED if kind == "slice" else BROKEN
        if self.attr[x, flag]:
            return f"the {_NAMES[x]} is already {'sliced' if kind == 'slice' else 'broken'}"
        self.attr[x, flag] = 1
        new = {_BREAD: _BREAD_SLICED, _EGG: _EGG_CRACKED}.get(x)
        if new is not None:  # iTHOR replaces the object by its pieces, in the same place
            self.present[x] = False
            self.present[new] = True
            self.parent[new] = self.parent[x]
            self.spot[new] = self.spot[x]
            if self.spot[x] >= 0:
                self.occupant[self.spot[x]] = new
            self.parent[x] = self.spot[x] = -1
            self.attr[new, flag] = 1
        return ""

    def _cook(self, container: int, cooker: int) -> None:
        for d in self.descendants(container):
            if d in SPEC.cooks[cooker]:
                self.attr[d, COOKED] = 1

    def _toggle_on(self, x: int) -> str:
        if x == _MICROWAVE:
            if self.attr[x, OPEN]:
                return "the Microwave must be closed to switch on"
            if self.microwave_on:
                return "the Microwave is already on"
            self.microwave_on = True
            self._cook(x, x)
        elif x == _TOASTER:
            self._cook(x, x)  # toasts and pops up: the toaster is off again
        elif x == _STOVE:
            self._cook(x, x)  # only what stands in a pan/pot on a burner (cooks list)
        return ""
