"""Procedural kitchens: a room of counters (2 cells deep) along one to three walls, a stove of
4 burners, a microwave, a toaster, an optional dining table and a fridge block, with the movable
objects placed on compatible receptacles (:func:`build_layout`; the draws' statistics:
``kitchen.yaml``). The result's geometry is a :class:`~optlib.envs.kitchen.layout.Layout`.
"""

from __future__ import annotations

import numpy as np

from optlib.core.errors import OptlibError
from optlib.envs.kitchen.layout import (
    BLOCK,
    CFG,
    COUNTER,
    FLOOR,
    GRID,
    MICRO,
    STOVE,
    TABLE,
    TOASTER,
    Layout,
)
from optlib.envs.kitchen.spec import OBJ, SPEC, WATER, WINE
from optlib.envs.kitchen.world import World


class LayoutError(OptlibError):
    """A kitchen cannot be built (no room for all the objects after every retry)."""


def _uniform(rng: np.random.Generator, lo_hi) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _try_build(
    rng: np.random.Generator,
    need_table: bool,
    room_cells: tuple[int, int] | None,
    avoid: set[tuple[int, int]],
) -> tuple[Layout, World] | str:
    """One attempt; a string says why it failed."""
    lo, hi = CFG["room_cells"]
    nx, nz = room_cells if room_cells else (int(rng.integers(lo, hi + 1)) for _ in range(2))
    if nx < 4 or nz < 4:
        return f"room {nx}x{nz} cells is too small"
    cells = np.full((nx, nz), FLOOR, dtype=np.int8)
    depth = int(CFG["counter_depth"])
    kind = rng.choice(["single", "galley", "L", "U"], p=[0.15, 0.25, 0.3, 0.3])
    first = int(rng.integers(4))  # walls: 0 south (j=0), 1 east (i=nx-1), 2 north, 3 west
    walls = {
        "single": [first],
        "galley": [first, (first + 2) % 4],
        "L": [first, (first + 1) % 4],
        "U": [first, (first + 1) % 4, (first + 2) % 4],
    }[kind]
    runs = []  # (front row cells, back row cells), in order along the wall
    for w in walls:
        length = nx if w in (0, 2) else nz
        # row d of the counter along wall w, d = 0 against the wall
        rows = [[_wall_cell(w, s, d, nx, nz) for s in range(length)] for d in range(depth)]
        for row in rows:
            for c in row:
                cells[c] = COUNTER
        runs.append((rows[-1], rows[0]))
    if rng.random() < CFG["p_fridge"]:  # a fridge block at one end of a run
        front, back = runs[int(rng.integers(len(runs)))]
        at = 0 if rng.random() < 0.5 else len(front) - 2
        for c in front[at : at + 2] + back[at : at + 2]:
            cells[c] = BLOCK

    def free_counter_pairs(run):
        front, back = run
        return [
            s
            for s in range(len(front) - 1)
            if all(cells[c] == COUNTER for c in front[s : s + 2] + back[s : s + 2])
        ]

    options = [(r, s) for r in range(len(runs)) for s in free_counter_pairs(runs[r])]
    if not options:
        return "no room for a stove"
    r, s = options[int(rng.integers(len(options)))]
    stove = runs[r][0][s : s + 2] + runs[r][1][s : s + 2]
    for c in stove:
        cells[c] = STOVE

    ch = CFG["counter_height"]
    h_counter = _uniform(rng, ch["high"] if rng.random() < ch["p_high"] else ch["low"])
    counter_cells = [tuple(c) for c in np.argwhere(cells == COUNTER)]
    if len(counter_cells) < 4:
        return "too little counter"
    pts: list[tuple[float, float, float]] = []
    owner: list[int] = []

    def add_point(i: int, j: int, y: float, fixture: int) -> None:
        pts.append(((i + 0.5) * GRID, y, (j + 0.5) * GRID))
        owner.append(fixture)

    if rng.random() < CFG["microwave_above_stove"]:
        i, j = stove[0]
        add_point(i, j, _uniform(rng, CFG["microwave_high"]), OBJ["Microwave"])
    else:
        i, j = counter_cells.pop(int(rng.integers(len(counter_cells))))
        cells[i, j] = MICRO
        add_point(i, j, h_counter + float(rng.uniform(0.12, 0.2)), OBJ["Microwave"])
    i, j = counter_cells.pop(int(rng.integers(len(counter_cells))))
    cells[i, j] = TOASTER
    add_point(i, j, h_counter + 0.1, OBJ["Toaster"])
    for i, j in stove:
        add_point(i, j, h_counter - CFG["burner_drop"], OBJ["StoveBurner"])
    for i, j in counter_cells:
        add_point(i, j, h_counter, OBJ["CounterTop"])

    has_table = need_table or rng.random() < CFG["p_table"]
    if has_table:
        placed = False
        for _ in range(30):
            w, d = int(rng.integers(2, 5)), int(rng.integers(2, 4))
            if nx - 2 * depth - 2 < w or nz - 2 * depth - 2 < d:
                break
            i0, j0 = int(rng.integers(0, nx - w + 1)), int(rng.integers(0, nz - d + 1))
            box = cells[max(i0 - 1, 0) : i0 + w + 1, max(j0 - 1, 0) : j0 + d + 1]
            if i0 >= 1 and j0 >= 1 and i0 + w < nx and j0 + d < nz and (box == FLOOR).all():
                cells[i0 : i0 + w, j0 : j0 + d] = TABLE
                for i in range(i0, i0 + w):
                    for j in range(j0, j0 + d):
                        add_point(i, j, CFG["table_height"], OBJ["DiningTable"])
                placed = True
                break
        if not placed:
            if need_table:
                return "no room for the dining table"
            has_table = False

    # Walkable: the largest 4-connected floor region (stray pockets become obstacles).
    floor_mask = cells == FLOOR
    comp, best, best_n = _components(floor_mask)
    cells[floor_mask & (comp != best)] = BLOCK
    wlo, whi = CFG["walkable"]
    if not wlo <= best_n <= whi:
        return f"{best_n} walkable cells (need {wlo}-{whi})"
    floor = np.argwhere(cells == FLOOR)
    cell_index = np.full(cells.shape, -1, dtype=np.int64)
    cell_index[floor[:, 0], floor[:, 1]] = np.arange(len(floor))

    # Keep the points that some floor cell can reach (within interact range of the camera).
    points = np.array(pts, dtype=np.float64)
    owner_arr = np.array(owner, dtype=np.int64)
    fxz = (floor + 0.5) * GRID
    d = np.sqrt(
        (points[:, None, 0] - fxz[None, :, 0]) ** 2
        + (points[:, None, 2] - fxz[None, :, 1]) ** 2
        + (points[:, None, 1] - CFG["camera_height"]) ** 2
    )
    reach = (d <= CFG["interact_range"] - 1e-6).any(axis=1)
    points, owner_arr = points[reach], owner_arr[reach]
    fixture_points = {f: np.flatnonzero(owner_arr == f) for f in SPEC.fixtures}
    for f in SPEC.fixtures:
        if f == OBJ["DiningTable"] and not has_table:
            continue
        if len(fixture_points[f]) == 0:
            return f"the {SPEC.objects[f]} cannot be reached"
    layout = Layout(
        cells, floor, cell_index, points, owner_arr, fixture_points, has_table, h_counter
    )
    world = World(owner_arr, fixture_points)
    why = _place_objects(world, layout, rng, avoid)
    if why:
        return why
    return layout, world


def _wall_cell(w: int, s: int, d: int, nx: int, nz: int) -> tuple[int, int]:
    """Cell ``s`` along wall ``w`` (0 south, 1 east, 2 north, 3 west), ``d`` cells into the room."""
    if w == 0:
        return s, d
    if w == 2:
        return s, nz - 1 - d
    if w == 3:
        return d, s
    return nx - 1 - d, s


def _components(mask: np.ndarray) -> tuple[np.ndarray, int, int]:
    """4-connected components of ``mask``, labelled in row-major order of their first cell;
    returns the labels (-1 off the mask), the largest's label (the first of equals) and size.
    On Python lists: a new kitchen every episode makes numpy's per-element indexing the cost."""
    nx, nz = mask.shape
    free = mask.tolist()
    comp = [[-1] * nz for _ in range(nx)]
    best, best_n, label = -1, 0, -1
    for i0 in range(nx):
        for j0 in range(nz):
            if not free[i0][j0] or comp[i0][j0] >= 0:
                continue
            label, stack, n = label + 1, [(i0, j0)], 0
            comp[i0][j0] = label
            while stack:
                i, j = stack.pop()
                n += 1
                for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
                    if 0 <= a < nx and 0 <= b < nz and free[a][b] and comp[a][b] < 0:
                        comp[a][b] = label
                        stack.append((a, b))
            if n > best_n:
                best, best_n = label, n
    return np.array(comp, dtype=np.int64).reshape(nx, nz), best, best_n


def _place_objects(
    world: World, layout: Layout, rng: np.random.Generator, avoid: set[tuple[int, int]]
) -> str:
    for f in SPEC.fixtures:
        if f != OBJ["DiningTable"] or layout.has_table:
            world.present[f] = True
    containers = [OBJ[o] for o in ("Plate", "Bowl", "Pan", "Pot")]
    order = containers + [OBJ[o] for o in CFG["placement"] if OBJ[o] not in containers]
    for x in order:
        choices, weights = [], []
        for rname, w in CFG["placement"][SPEC.objects[x]]:
            y = OBJ[rname]
            if (x, y) in avoid or not world.present[y]:
                continue
            if y in SPEC.fixtures:
                if len(world.free_points(y)) == 0:
                    continue
            elif (
                world.parent[y] < 0
                or ((world.parent == y) & world.present).sum() >= SPEC.capacity[y]
            ):
                continue
            choices.append(y)
            weights.append(w)
        if not choices:  # everything fits on a counter (unless the task forbids it)
            if (x, OBJ["CounterTop"]) in avoid or len(world.free_points(OBJ["CounterTop"])) == 0:
                return f"no place for the {SPEC.objects[x]}"
            choices, weights = [OBJ["CounterTop"]], [1.0]
        p = np.array(weights) / np.sum(weights)
        y = choices[int(rng.choice(len(choices), p=p))]
        if y in SPEC.fixtures:
            free = world.free_points(y)
            world.place(x, y, int(free[int(rng.integers(len(free)))]))
        else:
            world.place(x, y)
    for name, (liquid, prob) in CFG["liquids"].items():
        if rng.random() < prob:
            world.attr[OBJ[name], {"water": WATER, "wine": WINE}[liquid]] = 1
    return ""


def build_layout(
    rng: np.random.Generator,
    *,
    need_table: bool = False,
    room_cells: tuple[int, int] | None = None,
    avoid: set[tuple[int, int]] | None = None,
    accept=None,
) -> tuple[Layout, World]:
    """Draw kitchens from ``rng`` until one holds every object (and ``accept(layout, world)``
    returns "" for it); raise :class:`LayoutError` naming the last reason otherwise."""
    why = ""
    for _ in range(int(CFG["max_tries"])):
        out = _try_build(rng, need_table, room_cells, avoid or set())
        if isinstance(out, str):
            why = out
            continue
        why = accept(*out) if accept is not None else ""
        if not why:
            return out
    size = f" in a {room_cells[0]}x{room_cells[1]} room" if room_cells else ""
    raise LayoutError(f"cannot build a kitchen{size} after {CFG['max_tries']} tries: {why}")
