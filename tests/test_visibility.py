"""The free-space test (yoho.visibility) and the joins it refuses (posegraph, multiway)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from yoho.geometry import invert_transform, make_transform
from yoho.posegraph import MAX_JOIN_CONFLICT, Edge, grow_clusters, join_conflict
from yoho.visibility import RangeImage, free_space_conflict

ROOM = (np.array([-3.0, -2.0, 0.0]), np.array([3.0, 2.0, 2.5]))  # metres, symmetric about x = y = 0
FURNITURE = [(np.array([1.4, 0.7, 0.0]), np.array([2.2, 1.5, 2.5])),  # a pillar and a cabinet: they
             (np.array([-2.9, 0.6, 0.0]), np.array([-1.2, 1.9, 1.2]))]  # break the room's symmetry
FLIP = make_transform(Rotation.from_euler("z", 180, degrees=True).as_matrix(), np.zeros(3))


def _scan(sensor: np.ndarray, n: int = 60_000, seed: int = 0) -> np.ndarray:
    """A LiDAR-like scan of the room and its furniture from ``sensor`` (world), in the sensor's frame
    (axes of the world): every ray's first hit, by the slab method."""
    d = np.random.default_rng(seed).normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.min(np.where(d > 0, (ROOM[1] - sensor) / d, (ROOM[0] - sensor) / d), axis=1)
        for lo, hi in FURNITURE:
            lo, hi = (lo - sensor) / d, (hi - sensor) / d
            t_in = np.max(np.minimum(lo, hi), axis=1)
            t_out = np.min(np.maximum(lo, hi), axis=1)
            t = np.where((t_in <= t_out) & (t_in > 0), np.minimum(t_in, t), t)
    return d * t[:, None]


def _poses():
    """World poses of two sensors, 1.5 m apart, in the room (T_world_scan)."""
    return [make_transform(np.eye(3), np.array(c)) for c in ([-1.0, -0.5, 1.2], [0.5, -0.5, 1.2])]


def test_right_placement_has_no_conflict_and_the_flipped_one_has():
    """Two scans of an almost symmetric room: at their true relative pose nothing of either
    lies in the other's free space; joined 180 degrees turned (the room's symmetry, which fits
    its walls), the furniture of one lands where the other's sensor saw through."""
    (T_wa, T_wb), (pa, pb) = _poses(), (_scan(_poses()[0][:3, 3], seed=1), _scan(_poses()[1][:3, 3], seed=2))
    ia, ib = RangeImage.of_scan(pa), RangeImage.of_scan(pb)
    T_ab = invert_transform(T_wa) @ T_wb
    seen, bad = free_space_conflict(ia, pa, ib, pb, T_ab, margin=0.1)
    assert seen > 2000 and bad / seen < 0.01
    seen, bad = free_space_conflict(ia, pa, ib, pb, invert_transform(T_wa) @ FLIP @ T_wb, margin=0.1)
    assert seen > 500 and bad / seen > MAX_JOIN_CONFLICT


def test_points_behind_the_surface_or_in_unseen_directions_claim_nothing():
    """A wall 2 m ahead (+z, a camera's view): a point 1 m ahead violates its free space; one
    behind the wall, one within the margin and one in a direction the scan never looked do
    not, and the last is not counted as seen."""
    u, v = np.meshgrid(np.linspace(-1, 1, 80), np.linspace(-1, 1, 80))
    wall = np.column_stack([u.ravel(), v.ravel(), np.full(u.size, 2.0)])
    image = RangeImage.of_scan(wall)
    assert image.violations(np.array([[0.0, 0.0, 1.0]]), 0.1) == (1, 1)
    assert image.violations(np.array([[0.0, 0.0, 3.0]]), 0.1) == (1, 0)
    assert image.violations(np.array([[0.0, 0.0, 1.95]]), 0.1) == (1, 0)
    assert image.violations(np.array([[0.0, 0.0, -1.0]]), 0.1) == (0, 0)


def test_a_join_against_free_space_is_refused():
    """Scans 0-1 and 2-3 are each held by a confident edge; one confident edge joins the
    pairs. With a free-space test that finds the join in conflict, the pairs stay apart;
    with one that finds none, or none at all, they join."""
    eye = np.eye(4)
    step = make_transform(np.eye(3), np.array([0.3, 0.0, 0.0]))
    edges = [Edge(0, 1, step, 0.95), Edge(2, 3, step, 0.95), Edge(1, 2, step, 0.9)]
    order = [0, 1, 2]
    calls = []

    def conflicting(a, b, T_a_b):  # scans 2 and 3 conflict with 0 and 1
        calls.append((a, b))
        return (100, 20) if (a < 2) != (b < 2) else (100, 0)

    def clear(a, b, T_a_b):
        return 100, 1

    assert sorted(map(sorted, grow_clusters(4, edges, order, 0.2, 1.0, conflict=conflicting))) == [[0, 1], [2, 3]]
    assert {(0, 2), (0, 3), (1, 2), (1, 3)} <= set(calls)  # every scan pair of the join
    for test in (clear, None):
        clusters = grow_clusters(4, edges, order, 0.2, 1.0, conflict=test)
        assert len(clusters) == 1 and sorted(clusters[0]) == [0, 1, 2, 3]
        assert np.allclose(clusters[0][3], step @ step @ step)
    assert np.isnan(join_conflict(lambda a, b, T: (0, 0), [0], [1], [eye, eye], eye))


def test_merge_keeps_a_flipped_scan_out_of_the_scene():
    """Three scans of the room; scan 2 is joined only by a confident registration that turns it
    by the room's symmetry. The merge's free-space test keeps it out of the scene, which
    scans 0 and 1 hold; without the test it is placed, turned."""
    from yoho.multiway import PairRecord, place_scans

    sensors = [[-1.0, -0.5, 1.2], [0.5, -0.5, 1.2], [-0.5, 0.6, 1.2]]
    poses = [make_transform(np.eye(3), np.array(c)) for c in sensors]
    clouds = [_scan(np.array(c), seed=k) for k, c in enumerate(sensors)]

    def record(a, b, T_world_b, conf):
        return PairRecord(a, b, invert_transform(poses[a]) @ T_world_b, 80, 0.2, 0.6, conf, conf >= 0.5, 0.01)

    records = [record(0, 1, poses[1], 0.95), record(0, 2, FLIP @ poses[2], 0.95)]
    with_test = place_scans(clouds, records, 0.025)
    assert with_test.connected[:2] == [True, True] and not with_test.connected[2]
    without = place_scans(clouds, records, 0.025, free_space=False)
    assert all(without.connected)
    assert np.allclose(without.T_world_scan[2], invert_transform(poses[0]) @ FLIP @ poses[2], atol=1e-6)


@pytest.mark.parametrize("cells", [16, 64])
def test_range_image_cells_cover_every_direction(cells):
    """Every direction falls in exactly one cell of the cube map, and a scan's own points lie
    on (not in front of) its surface."""
    d = np.random.default_rng(3).normal(size=(100_000, 3))
    image = RangeImage.of_scan(d, cells)
    assert image.claimed.shape == (6, cells, cells)
    seen, bad = image.violations(d, 1e-9)
    assert bad == 0 and 0 < seen <= len(d)
