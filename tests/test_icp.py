"""Robust coarse-to-fine point-to-plane ICP (``--refine icp``) on the synthetic room."""

import numpy as np
import pytest

from yoho.errors import InputError
from yoho.geometry import apply_transform, make_transform, transform_errors
from yoho.icp import alignment_fitness, check_refine, prepare_icp_cloud, refine_icp
from yoho.synthetic import example_pair


@pytest.fixture(scope="module")
def pair():
    ex = example_pair(seed=0)
    return ex, prepare_icp_cloud(ex.source, 0.025), prepare_icp_cloud(ex.target, 0.025)


def perturbed(T_gt, centre, deg, shift, seed):
    """T_gt followed by a rotation of ``deg`` degrees about ``centre`` and a ``shift`` (m)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    R = Rotation.from_rotvec(np.deg2rad(deg) * axis / np.linalg.norm(axis)).as_matrix()
    t = rng.normal(size=3)
    return make_transform(R, centre - R @ centre + shift * t / np.linalg.norm(t)) @ T_gt


@pytest.mark.parametrize("deg, shift, seed", [(3, 0.05, 0), (8, 0.1, 1), (12, 0.15, 2)])
def test_pulls_a_near_miss_into_place(pair, deg, shift, seed):
    ex, src, tgt = pair
    centre = apply_transform(ex.T_target_source, ex.source).mean(axis=0)
    T0 = perturbed(ex.T_target_source, centre, deg, shift, seed)
    assert transform_errors(T0, ex.T_target_source)[0] > deg - 0.5
    res = refine_icp(src, tgt, T0)
    rre, rte = transform_errors(res.T_target_source, ex.T_target_source)
    assert rre < 1.0 and rte < 0.03, (rre, rte)
    fit0, _ = alignment_fitness(src, tgt, T0)
    fit_gt, _ = alignment_fitness(src, tgt, ex.T_target_source)
    assert res.fitness > fit0 and res.fitness > 0.95 * fit_gt
    assert res.rmse < 0.02 and res.iterations > 0


def test_keeps_a_correct_estimate(pair):
    ex, src, tgt = pair
    res = refine_icp(src, tgt, ex.T_target_source)
    rre, rte = transform_errors(res.T_target_source, ex.T_target_source)
    assert rre < 0.5 and rte < 0.01, (rre, rte)


def test_deterministic_and_order_of_preparation_free(pair):
    ex, src, tgt = pair
    T0 = perturbed(ex.T_target_source, np.zeros(3), 4, 0.05, 7)
    a = refine_icp(src, tgt, T0)
    b = refine_icp(prepare_icp_cloud(ex.source, 0.025), prepare_icp_cloud(ex.target, 0.025), T0)
    np.testing.assert_array_equal(a.T_target_source, b.T_target_source)


def test_no_overlap_leaves_the_estimate_and_reports_zero_fitness(pair):
    ex, src, tgt = pair
    far = make_transform(np.eye(3), [100.0, 0.0, 0.0])
    res = refine_icp(src, tgt, far)
    np.testing.assert_array_equal(res.T_target_source, far)
    assert res.fitness == 0.0 and res.iterations == 0


def test_mismatched_voxel_sizes_and_unknown_refine_are_refused(pair):
    ex, src, _ = pair
    with pytest.raises(ValueError, match="voxel"):
        refine_icp(src, prepare_icp_cloud(ex.target, 0.05), np.eye(4))
    assert check_refine("icp") == "icp"
    with pytest.raises(InputError, match="none, icp"):
        check_refine("gicp")


def test_conditioning_flags_planar_and_sliding_overlaps(pair, rng):
    from yoho.icp import DEGENERATE_CONDITIONING, overlap_conditioning

    ex, src, tgt = pair
    assert overlap_conditioning(src, tgt, ex.T_target_source) > 5 * DEGENERATE_CONDITIONING  # a room
    xy = rng.uniform(-2, 2, size=(20000, 2))
    plane = np.column_stack([xy, 0.002 * rng.normal(size=len(xy))])
    wedge = np.vstack([plane, np.column_stack([xy[:, 0], np.zeros(len(xy)), np.abs(xy[:, 1])])])
    for cloud in (plane, wedge):  # a plane; two planes slide along their intersection
        c = prepare_icp_cloud(cloud, 0.025)
        assert overlap_conditioning(c, c, np.eye(4)) < DEGENERATE_CONDITIONING
    far = prepare_icp_cloud(plane + 100.0, 0.025)
    assert overlap_conditioning(far, prepare_icp_cloud(plane, 0.025), np.eye(4)) == 0.0


def test_turned_placements_turn_the_source_about_its_overlap():
    """The source is turned about each principal axis of its overlap with the target, through
    the overlap's centre: 9 placements, each the given one turned by 90, 180 or 270 degrees,
    each leaving the overlap's centre where it was (the screen of issue 41 and the turned fit)."""
    from yoho.geometry import invert_transform
    from yoho.icp import turned_placements

    rng = np.random.default_rng(0)
    box = rng.uniform([-1.0, -0.6, -0.3], [1.0, 0.6, 0.3], size=(4000, 3))  # an anisotropic slab
    a = prepare_icp_cloud(box, 0.05)
    T = make_transform(np.eye(3), np.array([0.02, 0.0, 0.0]))
    b = prepare_icp_cloud(box - T[:3, 3], 0.05)  # b's points, placed by T, land on a's
    turned = turned_placements(b, a, T)
    assert len(turned) == 9
    near = b.points[-1] @ T[:3, :3].T + T[:3, 3]
    centre = near.mean(axis=0)
    angles = sorted(round(transform_errors(Ti, T)[0]) for Ti in turned)
    assert angles == [90] * 6 + [180] * 3  # 270 degrees is 90 the other way
    moved = (invert_transform(T) @ np.append(centre, 1.0))[:3]  # the centre in b's frame
    for Ti in turned:
        assert np.allclose(Ti[:3, :3] @ moved + Ti[:3, 3], centre, atol=0.05)
    assert turned_placements(b, prepare_icp_cloud(box + 50.0, 0.05), T) == []  # no overlap: nothing to turn


def _open_box(rng, size, n):
    """(n, 3) points on the floor and four walls of a box of ``size`` (m), centred on the floor."""
    u = rng.uniform(size=(n, 3)) * size
    face = rng.integers(0, 5, n)
    for f, (axis, at) in enumerate(((2, 0.0), (0, 0.0), (0, 1.0), (1, 0.0), (1, 1.0))):
        u[face == f, axis] = at * size[axis]
    return u - [size[0] / 2, size[1] / 2, 0.0]


def test_turned_fit_tells_a_symmetric_room_from_a_furnished_one(pair, rng):
    """An empty box fits itself as well turned 180 degrees (two samplings of its surfaces: the
    ratio near 1); the furnished room's scans fit turned far worse than in place; a source that
    overlaps nothing has no turned fit."""
    from yoho.icp import turned_fit

    ex, src, tgt = pair
    assert turned_fit(src, tgt, ex.T_target_source) < 0.8
    size = np.array([4.0, 3.0, 2.5])
    a, b = (prepare_icp_cloud(_open_box(rng, size, 150_000), 0.025) for _ in range(2))
    assert turned_fit(a, b, np.eye(4)) > 0.95
    assert turned_fit(prepare_icp_cloud(ex.source + 100.0, 0.025), tgt, ex.T_target_source) is None
