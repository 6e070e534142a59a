"""The symmetric alternative of a whole group (yoho.multiway.group_turn_test): in a room that
looks alike turned, two groups of scans fit about as well turned as in place, so a join of
them is no evidence; in a furnished room they do not."""

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from yoho.geometry import invert_transform, make_transform, transform_errors
from yoho.multiway import PairRecord, group_turn_test, place_scans
from yoho.synthetic import Box, look_at, make_room, render_depth_scan

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import multiview  # noqa: E402

EMPTY = [Box(np.array([0.0, 0.0, 1.3]), np.array([2.5, 2.0, 1.3]), inside=True)]  # 5 x 4 x 2.6 m
TURN = make_transform(Rotation.from_euler("z", 180, degrees=True).as_matrix(), np.zeros(3))  # the box onto itself


def _groups(prims):
    """Two groups of six depth scans, each all around the room from its own spot: (clouds in
    their cameras' frames, world poses), group A first."""
    clouds, world = [], []
    for eye, yaws, seed in (((0.4, 0.3, 1.4), range(0, 360, 60), 0), ((-0.3, -0.2, 1.2), range(30, 390, 60), 10)):
        for k, yaw in enumerate(yaws):
            T = look_at(np.array(eye), np.array(eye) + [np.cos(np.radians(yaw)), np.sin(np.radians(yaw)), -0.35])
            clouds.append(render_depth_scan(prims, T, seed + k, width=96, height=72))
            world.append(T)
    return clouds, world


@pytest.fixture(scope="module")
def empty():
    return _groups(EMPTY)


@pytest.fixture(scope="module")
def furnished():
    return _groups(make_room(0))


def _in_cluster_frames(world):
    return ([invert_transform(world[0]) @ w for w in world[:6]]
            + [invert_transform(world[6]) @ w for w in world[6:]])


def test_merged_groups_of_a_symmetric_room_fit_as_well_turned(empty, furnished):
    """The empty box's two groups fit turned about as well as in place (over 0.9); the
    furnished room's fit turned far worse; the test gives the turned placement with the ratio;
    a join with a single scan on one side is measured only from ``min_scans=1``, and a scan on a
    scan never."""
    ratios = {}
    for name, (clouds, world) in (("empty", empty), ("furnished", furnished)):
        test = group_turn_test(clouds, 0.025)
        ratios[name], T_turned = test(list(range(6)), list(range(6, 12)), _in_cluster_frames(world),
                                      invert_transform(world[0]) @ world[6])
        assert transform_errors(T_turned, invert_transform(world[0]) @ world[6])[0] > 10.0  # a turned placement
        assert test([0], list(range(6, 12)), _in_cluster_frames(world), invert_transform(world[0]) @ world[6]) is None
        one = group_turn_test(clouds, 0.025, min_scans=1)  # a scan on a group is measured, a scan on a scan not
        assert one([0], list(range(6, 12)), _in_cluster_frames(world), invert_transform(world[0]) @ world[6]) is not None
        assert one([0], [6], _in_cluster_frames(world), invert_transform(world[0]) @ world[6]) is None
    assert ratios["empty"] > 0.9 > 0.7 > ratios["furnished"], ratios


def _records(world, between):
    """Every pair within each group, right and confident, and the two registrations ``between``
    (scan of A, scan of B, the placement of B's world pose) at 0.9."""
    def record(a, b, T_world_b, conf=0.9):
        return PairRecord(a, b, invert_transform(world[a]) @ T_world_b, 80, 0.2, 0.6, conf, True, 0.01)

    inside = [record(a, b, world[b]) for group in (range(6), range(6, 12)) for a in group for b in group if a < b]
    return inside + [record(a, b, T(world[b])) for a, b, T in between]


def _placed_wrong(res, world):
    return len(multiview.wrong_placements(res, world))  # the benchmark's rule: 15 degrees or 0.5 m


def test_a_symmetric_room_joined_turned_is_split_and_a_furnished_one_joined(empty, furnished):
    """In the empty box two confident registrations take group B turned 180 degrees, as the
    rooms' registrations do: without the group rule the merge joins B turned (six scans placed
    wrong, no word of it); with it the join is refused with its reason, and every scan is right
    in its own component (the turned placement leaves the box's free space as empty as the
    join's, so it stands as an alternative). In the furnished room the same rule lets right
    registrations join the groups into one scene."""
    clouds, world = empty
    turned = [(1, 7, lambda T: TURN @ T), (4, 10, lambda T: TURN @ T)]
    before = place_scans(clouds, _records(world, turned), 0.025)
    assert _placed_wrong(before, world) == 6 and len(before.anchors) == 1
    after = place_scans(clouds, _records(world, turned), 0.025, group_turn_min_scans=2)
    assert _placed_wrong(after, world) == 0 and all(after.connected[:6]) and not any(after.connected[6:])
    assert len(after.anchors) == 2
    assert any("fit about as well turned" in r["reason"] and r["turned_fit"] > 0.9 for r in after.refused)
    clouds, world = furnished
    right = [(1, 7, lambda T: T), (4, 10, lambda T: T)]
    res = place_scans(clouds, _records(world, right), 0.025, group_turn_min_scans=2)
    assert all(res.connected) and _placed_wrong(res, world) == 0
    assert any(j.get("turned_fit") is not None and j["turned_fit"] < 0.7 for j in res.joins)
