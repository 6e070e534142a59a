"""Property tests of the icosahedral group and its actions, over all 60 elements."""

import numpy as np
import pytest

from yoho import group as G
from yoho.geometry import random_rotations


def test_sixty_distinct_proper_rotations_identity_first():
    R = G.ROTATIONS
    assert R.shape == (60, 3, 3)
    np.testing.assert_allclose(R[0], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("gji,gjk->gik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    flat = R.reshape(60, 9)
    d = np.abs(flat[:, None] - flat[None]).max(axis=2)
    assert (d + np.eye(60) > 1e-6).all(), "elements must be distinct"


def test_multiplication_table_is_closed_and_exact():
    M = G.MULTIPLICATION
    R = G.ROTATIONS
    for a in range(60):
        np.testing.assert_allclose(R[a] @ R, R[M[a]], atol=1e-9)
    # Latin square: every row and column is a permutation.
    assert all(sorted(row) == list(range(60)) for row in M)
    assert all(sorted(col) == list(range(60)) for col in M.T)


def test_associativity():
    M = G.MULTIPLICATION
    a, b, c = np.meshgrid(np.arange(60), np.arange(60), np.arange(60), indexing="ij")
    assert np.array_equal(M[M[a, b], c], M[a, M[b, c]])


def test_inverse_and_identity():
    M, inv = G.MULTIPLICATION, G.INVERSE
    assert np.array_equal(M[np.arange(60), inv], np.zeros(60, dtype=int))
    assert np.array_equal(M[0], np.arange(60))


def test_class_structure_of_icosahedral_group():
    angles = np.degrees(G.rotation_angles(G.ROTATIONS))
    values, counts = np.unique(np.round(angles, 3), return_counts=True)
    assert dict(zip(values, counts)) == {0.0: 1, 72.0: 12, 120.0: 20, 144.0: 12, 180.0: 15}


def test_neighbourhood_is_identity_plus_twelve_72_degree_rotations():
    H = G.NEIGHBOURHOOD
    assert len(H) == 13 and H[0] == 0 and len(set(H)) == 13
    np.testing.assert_allclose(np.degrees(G.rotation_angles(G.ROTATIONS[H[1:]])), 72.0, atol=1e-6)
    axes = []
    for h in H[1:]:
        w, v = np.linalg.eig(G.ROTATIONS[h])
        axis = np.real(v[:, np.argmin(np.abs(w - 1))])
        axes.append(axis * np.sign(axis[np.argmax(np.abs(axis))]))
    axes = np.round(np.array(axes), 6)
    assert len(np.unique(axes, axis=0)) == 6, "six 5-fold axes, both senses"
    # Closed under inversion (both senses of each axis).
    assert set(G.INVERSE[H]) == set(H)


def test_neighbour_table_is_left_multiplication():
    for g in range(60):
        for k, h in enumerate(G.NEIGHBOURHOOD):
            np.testing.assert_allclose(G.ROTATIONS[G.NEIGHBOURS[g, k]], G.ROTATIONS[h] @ G.ROTATIONS[g], atol=1e-9)


def test_nearest_element_covering_angle_below_45_degrees():
    R = random_rotations(20000, seed=7)
    idx = G.nearest_element(R)
    rel = np.einsum("nji,njk->nik", G.ROTATIONS[idx], R)
    worst = np.degrees(G.rotation_angles(rel)).max()
    assert worst < 45.0
    # And the nearest element is truly nearest.
    all_angles = G.rotation_angles(np.einsum("gji,njk->ngik", G.ROTATIONS, R[:200]))
    assert np.array_equal(np.argmin(all_angles, axis=1), idx[:200])
    for g in range(60):
        assert G.nearest_element(G.ROTATIONS[g]) == g


def _generic_rotation_variant_function(points, weights):
    """A nonlinear rotation-variant feature of a point set: (K, 3) -> (n,)."""
    return np.tanh(points @ weights).max(axis=0)


@pytest.mark.parametrize("m", range(60))
def test_rotating_input_permutes_group_feature(m, rng):
    patch = rng.normal(size=(50, 3))
    weights = rng.normal(size=(3, 8))
    feature = np.stack([_generic_rotation_variant_function(patch @ R.T, weights) for R in G.ROTATIONS])
    rotated = patch @ G.ROTATIONS[m].T
    feature_rot = np.stack([_generic_rotation_variant_function(rotated @ R.T, weights) for R in G.ROTATIONS])
    np.testing.assert_allclose(feature_rot, G.permute_group_feature(feature, m), atol=1e-12)


def test_group_convolution_commutes_with_action(rng):
    feature = rng.normal(size=(60, 5))
    weights = rng.normal(size=(13, 5, 4))

    def conv(f):
        return np.einsum("gkc,kcd->gd", G.group_convolution_gather(f), weights)

    for m in range(60):
        np.testing.assert_allclose(conv(G.permute_group_feature(feature, m)),
                                   G.permute_group_feature(conv(feature), m), atol=1e-12)


def test_orbit_is_permuted_by_the_group():
    d = G.orbit(np.array([0.3, 0.5, 0.81]))
    assert len(np.unique(np.round(d, 8), axis=0)) == 60
    for h in range(60):
        np.testing.assert_allclose(d @ G.ROTATIONS[h].T, d[G.MULTIPLICATION[h]], atol=1e-12)


def test_coarse_rotation_scores_recover_the_rotation(rng):
    source = rng.normal(size=(60, 6))
    target = np.stack([G.permute_group_feature(source, m) for m in range(60)])
    scores = G.coarse_rotation_scores(target, np.broadcast_to(source, (60, 60, 6)))
    assert np.array_equal(np.argmax(scores, axis=1), np.arange(60))
