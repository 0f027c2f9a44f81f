"""A kitchen's geometry on a 0.25 m floor grid, and the geometry of what the agent perceives.

A layout is static for an episode: walls of counters (2 cells deep), a stove of 4 burners, a
microwave, a toaster, an optional dining table and a fridge block (drawn by
:func:`optlib.envs.kitchen.generation.build_layout`). Fixtures expose *surface
points* (one per counter / table cell, per burner; one for the microwave and the toaster);
movable objects stand on points (or inside movable receptacles that do).

An agent pose is ``(cell, yaw, horizon)`` with 12 yaws (30 degree steps, clockwise from +z) and
4 horizons (-30, 0, 30, 60 degrees; positive = looking down), indexed
``pose = cell * 48 + yaw * 4 + horizon_index``. Everything geometric that the env needs per step
(the perception bits of every point from a pose) is cached per pose, so that a step costs a
dictionary look-up.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from optlib.envs.kitchen.spec import SPEC

FLOOR, COUNTER, STOVE, TABLE, BLOCK, MICRO, TOASTER = range(7)
N_YAW, N_HZ = 12, 4
POSES_PER_CELL = N_YAW * N_HZ
CFG = SPEC.layout
GRID = float(CFG["grid"])
HORIZONS = np.array(CFG["horizons"], dtype=np.float64)
# MoveAhead goes to the 8-neighbour closest to the facing direction (at most 15 degrees off).
_DIRS = [(0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1)]
_YAW_DIR = [int(np.floor(k * 30 / 45 + 0.5)) % 8 for k in range(N_YAW)]
_YAWS = np.arange(N_YAW) * 30.0
_NAV_DELTA = {1: -1, 2: 1, 3: -2, 4: 2, 5: 6}  # yaw steps of the rotations


@dataclass
class Layout:
    """Static geometry of one kitchen plus per-pose caches of what is visible from where."""

    cells: np.ndarray
    """(nx, nz) cell types: FLOOR, COUNTER, STOVE, TABLE, BLOCK, MICRO, TOASTER."""
    floor: np.ndarray
    """(F, 2) the walkable cells (i, j)."""
    cell_index: np.ndarray
    """(nx, nz) index into ``floor`` or -1."""
    points: np.ndarray
    """(P, 3) surface points (x, y, z) in metres."""
    point_owner: np.ndarray
    fixture_points: dict[int, np.ndarray]
    has_table: bool
    counter_height: float
    _trans: np.ndarray | None = field(init=False, default=None)
    _dest: np.ndarray | None = field(init=False, default=None)
    _pf: dict = field(init=False, default_factory=dict)
    _cand: dict = field(init=False, default_factory=dict)
    _fields: dict = field(init=False, default_factory=dict)
    _union: dict = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.floor_xz = (self.floor.astype(np.float64) + 0.5) * GRID
        self.n_poses = len(self.floor) * POSES_PER_CELL
        self._fix_order = [f for f in SPEC.fixtures]

    @functools.cached_property
    def pose_xz(self) -> np.ndarray:
        """(n_poses, 2) floor position of every pose (metres)."""
        return np.repeat(self.floor_xz, POSES_PER_CELL, axis=0)

    @functools.cached_property
    def pose_yaw(self) -> np.ndarray:
        return np.tile(np.repeat(_YAWS, N_HZ), len(self.floor))

    @functools.cached_property
    def pose_hz(self) -> np.ndarray:
        return np.tile(HORIZONS, len(self.floor) * N_YAW)

    @property
    def trans(self) -> np.ndarray:
        """(n_poses, 8) pose after each navigation action (itself when blocked); built lazily
        (only navigation planning needs the whole table)."""
        if self._trans is None:
            self._trans = _transitions(self.cells, self.floor, self.cell_index)
        return self._trans

    @functools.cached_property
    def reverse_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """CSR of the pose graph's reversed edges: poses ``src[ptr[q]:ptr[q + 1]]`` reach q."""
        dst = self.trans.ravel()
        order = np.argsort(dst, kind="stable")
        ptr = np.zeros(self.n_poses + 1, dtype=np.int64)
        np.cumsum(np.bincount(dst, minlength=self.n_poses), out=ptr[1:])
        return ptr, order // 8

    def move(self, pose: int, a: int) -> int:
        """The pose after navigation action ``a`` (the same pose when blocked)."""
        if a == 0:
            if self._dest is None:
                self._dest = _destinations(self.cells, self.floor, self.cell_index)
            cell, rest = divmod(pose, POSES_PER_CELL)
            m = self._dest[cell, _YAW_DIR[rest // N_HZ]]
            return pose if m < 0 else int(m) * POSES_PER_CELL + rest
        if a < 6:
            cell, rest = divmod(pose, POSES_PER_CELL)
            yaw, hz = divmod(rest, N_HZ)
            return cell * POSES_PER_CELL + ((yaw + _NAV_DELTA[a]) % N_YAW) * N_HZ + hz
        hz = pose % N_HZ
        if a == 6:
            return pose - 1 if hz > 0 else pose
        return pose + 1 if hz < N_HZ - 1 else pose

    @property
    def shape(self) -> tuple[int, int]:
        return self.cells.shape

    # -- perception --------------------------------------------------------------------------
    def _features(self, cx, cz, yaw, hz, px, py, pz):
        """Perception bits of points from camera poses (broadcast): 6 uint8 columns + distance."""
        dx, dz, dy = px - cx, pz - cz, py - CFG["camera_height"]
        d = np.hypot(dx, dz)
        dist = np.sqrt(d * d + dy * dy)
        rel_a = (np.degrees(np.arctan2(dx, dz)) - yaw + 180.0) % 360.0 - 180.0
        rel_p = np.degrees(np.arctan2(dy, d)) + hz  # horizon positive = down
        half, b = CFG["fov"] / 2.0, CFG["bin"]
        vis = (np.abs(rel_a) <= half) & (np.abs(rel_p) <= half) & (dist <= CFG["view_range"])
        feat = np.stack(
            [
                vis,
                vis & (dist <= CFG["interact_range"]),
                vis & (rel_p < -b),
                vis & (rel_p > b),
                vis & (rel_a < -b),
                vis & (rel_a > b),
            ],
            axis=-1,
        ).astype(np.float32)
        return feat, dist, (np.abs(rel_a) <= b) & (np.abs(rel_p) <= b)

    def point_features(self, pose: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P, 6) perception bits of every point, their distances, and the (n_fixtures, 6) rows
        of the fixtures (any point visible; bins of the nearest visible point, interactable
        ones first), from ``pose``. Computed for all 48 orientations of a cell at once, cached."""
        cell = pose // POSES_PER_CELL
        hit = self._pf.get(cell)
        if hit is None:
            hit = self._cell_features(cell)
            self._pf[cell] = hit
        feat, dist, rows = hit
        k = pose - cell * POSES_PER_CELL
        return feat[k], dist, rows[k]

    def _cell_features(self, cell: int):
        # Trigonometry once per point; the 12 yaws and 4 horizons only shift the angles.
        p = self.points
        cx, cz = self.floor_xz[cell]
        dx, dz, dy = p[:, 0] - cx, p[:, 2] - cz, p[:, 1] - CFG["camera_height"]
        d = np.hypot(dx, dz)
        dist = np.sqrt(d * d + dy * dy)
        half, b = CFG["fov"] / 2.0, CFG["bin"]
        rel_a = (np.degrees(np.arctan2(dx, dz))[None] - _YAWS[:, None] + 180.0) % 360.0 - 180.0
        rel_p = np.degrees(np.arctan2(dy, d))[None] + HORIZONS[:, None]
        vis = (
            (np.abs(rel_a) <= half)[:, None, :]
            & (np.abs(rel_p) <= half)[None, :, :]
            & (dist <= CFG["view_range"])[None, None, :]
        )
        feat = np.empty((N_YAW, N_HZ, len(p), 6), dtype=np.float32)
        feat[..., 0] = vis
        feat[..., 1] = vis & (dist <= CFG["interact_range"])
        feat[..., 2] = vis & (rel_p < -b)[None]
        feat[..., 3] = vis & (rel_p > b)[None]
        feat[..., 4] = vis & (rel_a < -b)[:, None]
        feat[..., 5] = vis & (rel_a > b)[:, None]
        feat = feat.reshape(POSES_PER_CELL, len(p), 6)
        # per fixture: the nearest interactable point, else the nearest visible one
        score = dist[None, :] + (1.0 - feat[:, :, 1]) * 100.0 + (1.0 - feat[:, :, 0]) * 1e4
        rows = np.zeros((POSES_PER_CELL, len(self._fix_order), 6), dtype=np.float32)
        ar = np.arange(POSES_PER_CELL)
        for k, f in enumerate(self._fix_order):
            pts = self.fixture_points[f]
            if len(pts) == 0:
                continue
            rows[:, k] = feat[ar, pts[np.argmin(score[:, pts], axis=1)]]
        return feat, dist, rows

    def candidates(self, point: int) -> tuple[np.ndarray, np.ndarray]:
        """Poses from which ``point`` is interactable, and a penalty (metres) for an off-centre
        view there (0.5 outside the middle bins, up to 0.2 by angle) and for a floor distance
        away from iTHOR's typical 0.93 m. Cached."""
        hit = self._cand.get(point)
        if hit is None:
            self._fill_candidates([point])
            hit = self._cand[point]
        return hit

    def _fill_candidates(self, points) -> None:
        """Cache :meth:`candidates` of every point not cached yet, in one broadcast.

        A new kitchen every episode makes this the teleport options' main cost, so the
        trigonometry runs once per (point, cell in reach); the 12 yaws and 4 horizons of a cell
        only shift its angles (the same floats as evaluating every pose on its own)."""
        todo = [p for p in dict.fromkeys(int(q) for q in points) if p not in self._cand]
        if not todo:
            return
        pts = self.points[todo]
        x, y, z = pts[:, 0:1], pts[:, 1:2], pts[:, 2:3]
        dy = y - CFG["camera_height"]
        fx, fz = self.floor_xz[None, :, 0], self.floor_xz[None, :, 1]
        # only cells within reach can see a point interactable
        near = np.hypot(fx - x, fz - z) ** 2 + dy * dy <= CFG["interact_range"] ** 2
        k, cell = np.nonzero(near)  # row-major: each point's cells in ascending order
        dx, dz, dyk = x[k, 0] - fx[0, cell], z[k, 0] - fz[0, cell], dy[k, 0]
        d = np.hypot(dx, dz)
        dist = np.sqrt(d * d + dyk * dyk)
        rel_a = (np.degrees(np.arctan2(dx, dz))[:, None] - _YAWS[None] + 180.0) % 360.0 - 180.0
        rel_p = np.degrees(np.arctan2(dyk, d))[:, None] + HORIZONS[None]
        half, b = CFG["fov"] / 2.0, CFG["bin"]
        ok = (
            (np.abs(rel_a) <= half)[:, :, None]
            & (np.abs(rel_p) <= half)[:, None, :]
            & (dist <= CFG["view_range"])[:, None, None]
            & (dist <= CFG["interact_range"])[:, None, None]
        )
        centred = (np.abs(rel_a) <= b)[:, :, None] & (np.abs(rel_p) <= b)[:, None, :]
        # prefer a centred view (as iTHOR's agents look 30 degrees down at counters), then
        # the most centred horizon/yaw of a cell
        pref = CFG["interact_distance"]  # iTHOR agents interact from ~0.93 m of floor distance
        penalty = (
            np.where(centred, 0.0, 0.5)
            + 0.1 * (np.abs(rel_a)[:, :, None] + np.abs(rel_p)[:, None, :]) / 90.0
            + pref["weight"] * np.abs(d - pref["median"])[:, None, None]
        )
        poses = cell[:, None, None] * POSES_PER_CELL + np.arange(POSES_PER_CELL).reshape(
            1, N_YAW, N_HZ
        )
        bounds = np.searchsorted(k, np.arange(len(todo) + 1))
        for j, p in enumerate(todo):
            sl = slice(bounds[j], bounds[j + 1])
            m = ok[sl]
            self._cand[p] = (poses[sl][m].astype(np.int64), penalty[sl][m])

    def nearest_pose(self, pose: int, points: np.ndarray) -> int:
        """The pose nearest to ``pose`` (floor distance plus the off-centre penalty of
        :meth:`candidates`) from which one of ``points`` is interactable; -1 if none."""
        key = points.tobytes()
        hit = self._union.get(key)
        if hit is None:
            if len(points) == 0:
                return -1
            self._fill_candidates(points)
            cands = [self._cand[int(p)] for p in points]
            hit = (np.concatenate([c[0] for c in cands]), np.concatenate([c[1] for c in cands]))
            if len(self._union) > 256:
                self._union.clear()
            self._union[key] = hit
        poses, penalty = hit
        if len(poses) == 0:
            return -1
        d = np.hypot(*(self.pose_xz[poses] - self.pose_xz[pose]).T)
        return int(poses[np.argmin(d + penalty)])

    def nav_field(self, points: np.ndarray) -> np.ndarray:
        """Primitive steps from every pose to the nearest pose where one of ``points`` is
        interactable (-1: unreachable); a backward BFS over the pose graph. Cached."""
        key = points.tobytes()
        hit = self._fields.get(key)
        if hit is not None:
            return hit
        dist = np.full(self.n_poses, -1, dtype=np.int32)
        self._fill_candidates(points)
        frontier = np.concatenate([self._cand[int(p)][0] for p in points])
        dist[frontier] = 0
        ptr, src = self.reverse_edges
        k = 0
        while len(frontier):
            # predecessors of the frontier (CSR ranges), not yet reached
            k += 1
            lo, n = ptr[frontier], ptr[frontier + 1] - ptr[frontier]
            idx = np.repeat(lo - np.cumsum(n) + n, n) + np.arange(int(n.sum()))
            pred = src[idx]
            pred = pred[dist[pred] < 0]
            dist[pred] = k
            seen = np.zeros(self.n_poses, dtype=bool)  # dedupe without sorting
            seen[pred] = True
            frontier = np.flatnonzero(seen)
        if len(self._fields) > 256:  # bounded: a put's goal depends on which spots are free
            self._fields.clear()
        self._fields[key] = dist
        return dist

    def random_pose(self, rng: np.random.Generator) -> int:
        """A random floor cell and yaw, camera level (horizon 0)."""
        cell = int(rng.integers(len(self.floor)))
        return cell * POSES_PER_CELL + int(rng.integers(N_YAW)) * N_HZ + 1


def _destinations(cells: np.ndarray, floor: np.ndarray, cell_index: np.ndarray) -> np.ndarray:
    """(F, 8) the floor cell one MoveAhead reaches in each of the 8 directions (-1: blocked)."""
    nx, nz = cells.shape
    walk = np.zeros((nx + 2, nz + 2), dtype=bool)  # padded: outside the room is a wall
    walk[1:-1, 1:-1] = cell_index >= 0
    idx = np.full((nx + 2, nz + 2), -1, dtype=np.int64)
    idx[1:-1, 1:-1] = cell_index
    fi, fj = floor[:, 0] + 1, floor[:, 1] + 1
    dest = np.full((len(floor), 8), -1, dtype=np.int64)
    for d, (di, dj) in enumerate(_DIRS):
        ok = walk[fi + di, fj + dj]
        if di and dj:  # no cutting corners
            ok &= walk[fi + di, fj] & walk[fi, fj + dj]
        dest[:, d] = np.where(ok, idx[fi + di, fj + dj], -1)
    return dest


def _transitions(cells: np.ndarray, floor: np.ndarray, cell_index: np.ndarray) -> np.ndarray:
    n = len(floor) * POSES_PER_CELL
    pose = np.arange(n)
    c, yaw, hz = pose // POSES_PER_CELL, (pose // N_HZ) % N_YAW, pose % N_HZ
    t = np.empty((n, 8), dtype=np.int64)
    m = _destinations(cells, floor, cell_index)[c, np.array(_YAW_DIR)[yaw]]
    t[:, 0] = np.where(m >= 0, m * POSES_PER_CELL + yaw * N_HZ + hz, pose)
    for a, dy in _NAV_DELTA.items():
        t[:, a] = c * POSES_PER_CELL + ((yaw + dy) % N_YAW) * N_HZ + hz
    t[:, 6] = pose - (hz > 0)  # LookUp
    t[:, 7] = pose + (hz < N_HZ - 1)  # LookDown
    return t
