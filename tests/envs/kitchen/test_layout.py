"""Procedural kitchens: determinism, statistics, reachability, perception geometry."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.core.errors import OptlibError
from optlib.envs.kitchen.generation import LayoutError, build_layout
from optlib.envs.kitchen.layout import FLOOR, POSES_PER_CELL
from optlib.envs.kitchen.spec import FIXTURE_MASK, OBJ, SPEC


def test_same_seed_same_kitchen():
    a, wa = build_layout(np.random.default_rng(5))
    b, wb = build_layout(np.random.default_rng(5))
    assert (a.cells == b.cells).all() and np.allclose(a.points, b.points)
    assert wa.key() == wb.key() and (wa.occupant == wb.occupant).all()


def test_layouts_hold_every_object_on_a_reachable_point():
    rng = np.random.default_rng(0)
    sizes = []
    for _ in range(12):
        lay, w = build_layout(rng)
        sizes.append(len(lay.floor))
        assert 27 <= len(lay.floor) <= 268
        assert (lay.cells[tuple(lay.floor.T)] == FLOOR).all()
        for x in SPEC.pickupable:
            if x in SPEC.spawned:
                assert not w.present[x]
                continue
            assert w.present[x], SPEC.objects[x]
            p = w.root_point(x)
            assert p >= 0 and len(lay.candidates(p)[0]) > 0
        for f in SPEC.fixtures:
            if f != OBJ["DiningTable"] or lay.has_table:
                assert len(lay.fixture_points[f]) > 0
    assert len(set(sizes)) > 3  # kitchens differ


def test_too_small_a_room_is_a_clear_error():
    with pytest.raises(LayoutError, match="cannot build a kitchen in a 5x5 room") as e:
        build_layout(np.random.default_rng(0), room_cells=(5, 5))
    assert isinstance(e.value, OptlibError)


def test_cell_features_match_direct_geometry():
    lay, _ = build_layout(np.random.default_rng(3))
    p = lay.points
    for pose in range(0, lay.n_poses, max(lay.n_poses // 40, 1)):
        feat, dist, _ = lay.point_features(pose)
        f2, d2, _ = lay._features(
            lay.pose_xz[pose, 0],
            lay.pose_xz[pose, 1],
            lay.pose_yaw[pose],
            lay.pose_hz[pose],
            p[:, 0],
            p[:, 1],
            p[:, 2],
        )
        assert (feat == f2).all() and np.allclose(dist, d2)
        # interactable => visible; bins only for visible points
        assert (feat[:, 1] <= feat[:, 0]).all() and (feat[:, 2:].max(1) <= feat[:, 0]).all()


def _candidates_pose_by_pose(lay, point):
    """The candidates' definition evaluated on every pose of the cells in reach, one by one."""
    cfg = SPEC.layout
    x, y, z = lay.points[point]
    dy = y - cfg["camera_height"]
    near = np.flatnonzero(
        np.hypot(lay.floor_xz[:, 0] - x, lay.floor_xz[:, 1] - z) ** 2 + dy * dy
        <= cfg["interact_range"] ** 2
    )
    poses = (near[:, None] * POSES_PER_CELL + np.arange(POSES_PER_CELL)[None, :]).ravel()
    px, pz = lay.pose_xz[poses, 0], lay.pose_xz[poses, 1]
    yaw, hz = lay.pose_yaw[poses], lay.pose_hz[poses]
    feat, _, centred = lay._features(px, pz, yaw, hz, x, y, z)
    ok = feat[:, 1] > 0
    dx, dz = x - px[ok], z - pz[ok]
    rel_a = (np.degrees(np.arctan2(dx, dz)) - yaw[ok] + 180.0) % 360.0 - 180.0
    rel_p = np.degrees(np.arctan2(dy, np.hypot(dx, dz))) + hz[ok]
    pref = cfg["interact_distance"]
    penalty = (
        np.where(centred[ok], 0.0, 0.5)
        + 0.1 * (np.abs(rel_a) + np.abs(rel_p)) / 90.0
        + pref["weight"] * np.abs(np.hypot(dx, dz) - pref["median"])
    )
    return poses[ok], penalty


@pytest.mark.parametrize("seed", [1, 7, 11])
def test_batched_candidates_are_the_pose_by_pose_ones_exactly(seed):
    lay, _ = build_layout(np.random.default_rng(seed))
    every = np.arange(len(lay.points))
    lay._fill_candidates(every[::2])  # a batch, then single points and a mixed batch
    lay.candidates(1)
    lay.nearest_pose(0, every)
    for q in every:
        poses, penalty = lay.candidates(int(q))
        want_poses, want_penalty = _candidates_pose_by_pose(lay, int(q))
        assert poses.dtype == want_poses.dtype and penalty.dtype == want_penalty.dtype
        assert np.array_equal(poses, want_poses) and np.array_equal(penalty, want_penalty)
    assert lay.nearest_pose(0, every[:0]) == -1


def test_interactable_means_within_reach_and_in_view():
    lay, _ = build_layout(np.random.default_rng(4))
    q = int(lay.fixture_points[OBJ["Toaster"]][0])
    poses, penalty = lay.candidates(q)
    assert len(poses) > 0 and (penalty < 0.5).any()  # some pose sees it centred
    for pose in poses[:20]:
        feat, dist, _ = lay.point_features(int(pose))
        assert feat[q, 1] == 1 and dist[q] <= 1.5
        # turning around loses it
        back = lay.move(int(pose), 5)
        assert lay.point_features(back)[0][q, 0] == 0


def test_navigation_table_and_fields():
    lay, _ = build_layout(np.random.default_rng(6))
    t = lay.trans
    for pose in range(0, lay.n_poses, 13):
        for a in range(8):
            assert t[pose, a] == lay.move(pose, a)
    assert (t[:, 5][t[:, 5]] == np.arange(lay.n_poses)).all()  # Rotate180 twice
    pts = lay.fixture_points[OBJ["Microwave"]]
    field = lay.nav_field(pts)
    assert (field >= 0).all()  # one connected floor: reachable from everywhere
    assert (field[lay.candidates(int(pts[0]))[0]] == 0).all()
    assert POSES_PER_CELL == 48 and FIXTURE_MASK.sum() == 5


def test_components_label_in_row_major_order_and_pick_the_first_largest():
    from optlib.envs.kitchen.generation import _components

    mask = np.array(
        [
            [1, 1, 0, 1],
            [0, 0, 0, 1],
            [1, 0, 1, 0],
        ],
        dtype=bool,
    )
    comp, best, n = _components(mask)
    # (0,0)-(0,1) first, then (0,3)-(1,3), then (2,0), then (2,2); the first of the two pairs wins
    assert comp.tolist() == [[0, 0, -1, 1], [-1, -1, -1, 1], [2, -1, 3, -1]]
    assert (best, n) == (0, 2)
