import numpy as np
import pytest

from yoho import geometry as geo


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_kabsch_recovers_transform(rng, dtype):
    R = geo.random_rotations(1, seed=3)[0]
    t = rng.normal(size=3)
    src = rng.normal(size=(40, 3)).astype(dtype)
    tgt = (src @ R.T + t).astype(dtype)
    T = geo.kabsch(src, tgt)
    tol = 1e-4 if dtype == np.float32 else 1e-10
    np.testing.assert_allclose(T[:3, :3], R, atol=tol)
    np.testing.assert_allclose(T[:3, 3], t, atol=tol)


def test_kabsch_is_reflection_safe(rng):
    src = rng.normal(size=(30, 3))
    mirrored = src * np.array([1.0, 1.0, -1.0])
    T = geo.kabsch(src, mirrored)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


def test_weighted_kabsch_ignores_zero_weight_outliers(rng):
    R = geo.random_rotations(1, seed=5)[0]
    src = rng.normal(size=(20, 3))
    tgt = src @ R.T
    tgt[:5] += 10.0
    w = np.ones(20)
    w[:5] = 0.0
    T = geo.kabsch(src, tgt, w)
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-9)


def test_batched_kabsch_matches_single(rng):
    src = rng.normal(size=(7, 3, 3))
    tgt = rng.normal(size=(7, 3, 3))
    batch = geo.kabsch(src, tgt)
    for k in range(7):
        np.testing.assert_allclose(batch[k], geo.kabsch(src[k], tgt[k]), atol=1e-12)


def test_quaternion_round_trip_and_order():
    R = geo.random_rotations(100, seed=1)
    q = geo.matrix_to_quaternion(R)
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    np.testing.assert_allclose(geo.quaternion_to_matrix(q), R, atol=1e-12)
    # (w, x, y, z): 90 degrees about z.
    np.testing.assert_allclose(geo.quaternion_to_matrix([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]),
                               [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_quaternion_product_matches_matrix_product():
    R = geo.random_rotations(20, seed=2)
    qa, qb = geo.matrix_to_quaternion(R[:10]), geo.matrix_to_quaternion(R[10:])
    np.testing.assert_allclose(geo.quaternion_to_matrix(geo.quaternion_multiply(qa, qb)),
                               R[:10] @ R[10:], atol=1e-12)


def test_random_rotations_are_seeded_and_proper():
    a = geo.random_rotations(50, seed=9)
    b = geo.random_rotations(50, seed=9)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, geo.random_rotations(50, seed=10))
    np.testing.assert_allclose(np.linalg.det(a), 1.0)
    # Uniformity check: the mean of a Haar-random rotation matrix is ~0.
    assert np.abs(geo.random_rotations(20000, seed=0).mean(axis=0)).max() < 0.03


def test_invert_compose_and_errors(rng):
    R = geo.random_rotations(2, seed=4)
    T1 = geo.make_transform(R[0], rng.normal(size=3))
    T2 = geo.make_transform(R[1], rng.normal(size=3))
    np.testing.assert_allclose(geo.compose(T1, geo.invert_transform(T1)), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(geo.compose(T1, T2), T1 @ T2)
    rz = geo.make_transform(geo.quaternion_to_matrix([np.cos(np.radians(5)), 0, 0, np.sin(np.radians(5))]),
                            [0.3, 0.4, 0.0])
    rre, rte = geo.transform_errors(rz, np.eye(4))
    assert rre == pytest.approx(10.0)
    assert rte == pytest.approx(0.5)
