"""Each metric against cases worked out by hand."""

from pathlib import Path

import numpy as np
import pytest

from yoho.geometry import make_transform, quaternion_to_matrix
from yoho.metrics import (correct_matches, counts_for_registration_recall, feature_match_recall, information_matrix,
                          inlier_ratio, is_registration_success, rre_rte, transformation_rmse_sq)

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "3dmatch_test_predator"


def test_inlier_ratio_by_hand():
    src = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    T = make_transform(np.eye(3), [1.0, 0, 0])
    tgt = np.array([[1.05, 0, 0], [2.0, 0.099, 0], [1, 1.2, 0], [5, 5, 5]])
    # distances: 0.05, 0.099, 0.2, far -> 2 of 4 within 0.1 m
    assert inlier_ratio(src, tgt, T) == pytest.approx(0.5)
    assert inlier_ratio(np.zeros((0, 3)), np.zeros((0, 3)), T) == 0.0
    assert correct_matches(src, tgt, T).tolist() == [True, True, False, False]
    assert correct_matches(src, tgt, T, threshold=0.25).tolist() == [True, True, True, False]


def test_fmr_by_hand():
    assert feature_match_recall([0.01, 0.05, 0.051, 0.5]) == pytest.approx(0.5)  # strict '>'


def test_rmse_translation_only():
    info = np.diag([4.0, 4, 4, 1, 1, 1])
    est = make_transform(np.eye(3), [0.1, 0.0, 0.0])
    # e = [0.1, 0, 0, 0, 0, 0] -> e^T I e / I00 = 4 * 0.01 / 4 = 0.01
    assert transformation_rmse_sq(est, np.eye(4), info) == pytest.approx(0.01)
    assert is_registration_success(est, np.eye(4), info)
    far = make_transform(np.eye(3), [0.0, 0.3, 0.0])  # 0.09 > 0.04
    assert not is_registration_success(far, np.eye(4), info)


def test_rmse_rotation_and_sign_of_cross_term():
    theta = np.radians(20.0)
    q = np.array([np.cos(theta / 2), np.sin(theta / 2), 0, 0])  # about x
    est = make_transform(quaternion_to_matrix(q), [0.1, 0, 0])
    info = np.eye(6)
    info[0, 3] = info[3, 0] = 0.5
    # e = [0.1, 0, 0, -sin(10deg), 0, 0]
    s = np.sin(theta / 2)
    expected = 0.1 ** 2 + s ** 2 + 2 * 0.5 * 0.1 * (-s)
    assert transformation_rmse_sq(est, np.eye(4), info) == pytest.approx(expected)


def test_rmse_uses_relative_transform():
    T_gt = make_transform(quaternion_to_matrix([0.9, 0.1, 0.3, 0.2]), [1.0, 2.0, 3.0])
    info = np.diag([10.0, 10, 10, 3, 3, 3])
    assert transformation_rmse_sq(T_gt, T_gt, info) == pytest.approx(0.0, abs=1e-20)
    offset = make_transform(np.eye(3), [0.0, 0.0, 0.2])
    # dT = T_gt^-1 (T_gt offset) = offset -> 10 * 0.04 / 10
    assert transformation_rmse_sq(T_gt @ offset, T_gt, info) == pytest.approx(0.04)


def test_only_non_adjacent_pairs_count():
    assert not counts_for_registration_recall(3, 4)
    assert counts_for_registration_recall(3, 5)


def test_rre_rte():
    est = make_transform(quaternion_to_matrix([np.cos(np.radians(15)), 0, np.sin(np.radians(15)), 0]),
                         [0.0, 0.0, 0.25])
    rre, rte = rre_rte(est, np.eye(4))
    assert rre == pytest.approx(30.0)
    assert rte == pytest.approx(0.25)


def test_first_correct_hypothesis_counts_from_one():
    from yoho.metrics import first_correct_hypothesis

    T = make_transform(quaternion_to_matrix(np.array([0.9, 0.1, 0.2, 0.3])), [1.0, 2.0, 3.0])
    wrong_r = quaternion_to_matrix(np.array([0.2, 0.9, 0.1, 0.0]))
    rots = np.stack([wrong_r, T[:3, :3], T[:3, :3]])
    trans = np.stack([T[:3, 3], T[:3, 3] + 0.5, T[:3, 3] + 0.1])  # wrong R; 0.87 m off; 0.17 m off
    assert first_correct_hypothesis(rots, trans, T) == 3
    assert first_correct_hypothesis(rots[:2], trans[:2], T) is None
    assert first_correct_hypothesis(rots, trans, T, max_rte=1.0) == 2


def test_information_of_one_point_by_hand():
    # p = (0, 0, 1): A = [I, -[p]x] with [p]x = [[0, -1, 0], [1, 0, 0], [0, 0, 0]]
    a = np.array([[1.0, 0, 0, 0, 1, 0], [0, 1, 0, -1, 0, 0], [0, 0, 1, 0, 0, 0]])
    np.testing.assert_allclose(information_matrix([[0.0, 0.0, 1.0]]), a.T @ a)
    two = information_matrix([[0.0, 0.0, 1.0], [2.0, -1.0, 0.5]])
    assert two[0, 0] == 2.0 and np.allclose(two, two.T) and np.linalg.eigvalsh(two).min() > -1e-12


def test_information_makes_a_translation_its_own_rmse():
    rng = np.random.default_rng(0)
    info = information_matrix(rng.normal(size=(200, 3)) + [0.0, 0.0, 2.0])
    t = np.array([0.03, -0.1, 0.05])
    assert transformation_rmse_sq(make_transform(np.eye(3), t), np.eye(4), info) == pytest.approx(t @ t)


@pytest.mark.skipif(not DATA.is_dir(), reason="needs ../shared/data")
def test_information_from_the_overlap_agrees_with_3dmatch_gt_info():
    """Built from the development fragments (the points of i that j covers, 3.75 cm), the block
    gives the RMSE proxy of the shipped gt.info to a few per cent under small perturbations."""
    from scipy.spatial.transform import Rotation

    from yoho.datasets import load_benchmark
    from yoho.train.scanner import pair_information

    bench = load_benchmark(DATA, "3DMatch")
    scene = bench.scenes[0]
    rng = np.random.default_rng(1)
    errors = []
    for pair in scene.pairs[:30:6]:
        info = pair_information(bench.load_fragment(scene, pair.j), bench.load_fragment(scene, pair.i),
                                pair.T_target_source)
        for _ in range(20):
            off = make_transform(Rotation.from_rotvec(rng.normal(size=3) * 0.03).as_matrix(), rng.normal(size=3) * 0.05)
            est = pair.T_target_source @ off
            errors.append(np.log(transformation_rmse_sq(est, pair.T_target_source, info)
                                 / transformation_rmse_sq(est, pair.T_target_source, pair.information)))
    assert np.median(np.abs(errors)) < 0.1  # the other sign of the cross block gives about 0.6
