"""The icosahedral rotation group G (60 rotations) and its actions on group features.

Conventions (all indices are 0-based and refer to ``ROTATIONS``):

* ``ROTATIONS[g]`` is the 3x3 matrix R_g; ``ROTATIONS[0]`` is the identity.
* ``MULTIPLICATION[a, b] = index(R_a @ R_b)``.
* ``INVERSE[a] = index(R_a.T)``.
* The neighbourhood H has 13 elements: the identity and the twelve 72-degree rotations
  about the six 5-fold axes (both senses). ``NEIGHBOURS[g, k] = index(H_k @ R_g)`` (a *left*
  neighbourhood).
* A group feature F is a (60, n) array with F[g] = phi(R_g · patch). If the input is rotated
  by R_m, the new feature is ``F'[g] = F[index(R_g @ R_m)]`` (a *right* action), computed by
  :func:`permute_group_feature`.

Why left neighbourhood and right action agree: a group convolution computes
``out[g] = sum_k W_k · F[index(H_k R_g)]``. With F'[g] = F[g m],
``out'[g] = sum_k W_k · F[index(H_k R_g R_m)] = out[index(R_g R_m)]``, so the convolution
commutes with the action and every layer stays equivariant. Mixing a right neighbourhood
(R_g H_k) with the right action would break this.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

GROUP_ORDER = 60
NEIGHBOURHOOD_SIZE = 13

_GOLDEN = (1.0 + np.sqrt(5.0)) / 2.0


def _axis_angle(axis: NDArray[np.float64], angle: float) -> NDArray[np.float64]:
    """Rodrigues' formula: (3,) axis (any length), angle in radians -> (3, 3)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def _generate_group() -> NDArray[np.float64]:
    """Close two generators (a 5-fold and a 3-fold rotation of the icosahedron) under products."""
    five_fold = _axis_angle(np.array([0.0, 1.0, _GOLDEN]), 2.0 * np.pi / 5.0)
    three_fold = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # x->y->z cyclic
    elements = [np.eye(3)]
    frontier = [np.eye(3)]
    while frontier:
        new_frontier = []
        for r in frontier:
            for gen in (five_fold, three_fold):
                candidate = gen @ r
                if not any(np.abs(candidate - e).max() < 1e-9 for e in elements):
                    elements.append(candidate)
                    new_frontier.append(candidate)
        frontier = new_frontier
    if len(elements) != GROUP_ORDER:  # pragma: no cover - a construction bug
        raise RuntimeError(f"icosahedral group closure gave {len(elements)} elements")
    rest = sorted(elements[1:], key=lambda m: tuple(np.round(m.ravel(), 6)))
    # Snap entries to orthonormal to the last bit.
    out = np.stack([np.eye(3)] + rest)
    u, _, vt = np.linalg.svd(out)
    return u @ vt


ROTATIONS: NDArray[np.float64] = _generate_group()
"""(60, 3, 3) rotation matrices; ROTATIONS[0] is the identity."""


def rotation_angles(rotations: NDArray[np.float64]) -> NDArray[np.float64]:
    """Geodesic angle (radians) of each rotation in an (..., 3, 3) array."""
    trace = np.trace(rotations, axis1=-2, axis2=-1)
    return np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))


def nearest_element(rotation: NDArray[np.float64]) -> NDArray[np.int64] | int:
    """Index of the group element closest (geodesic angle) to each rotation.

    Args:
        rotation: (3, 3) or (N, 3, 3) rotation matrices.
    Returns:
        An int for one rotation, else an (N,) int64 array.
    """
    r = np.asarray(rotation, dtype=np.float64)
    # trace(R_g^T R) is maximal for the closest element.
    scores = np.einsum("gij,...ij->...g", ROTATIONS, r)
    idx = np.argmax(scores, axis=-1)
    return int(idx) if r.ndim == 2 else idx.astype(np.int64)


def _index_of(matrices: NDArray[np.float64]) -> NDArray[np.int64]:
    idx = np.asarray(nearest_element(matrices))
    err = np.abs(ROTATIONS[idx] - matrices).max()
    if err > 1e-6:  # pragma: no cover - a construction bug
        raise RuntimeError("product left the group")
    return idx


MULTIPLICATION: NDArray[np.int64] = _index_of(
    np.einsum("aij,bjk->abik", ROTATIONS, ROTATIONS).reshape(-1, 3, 3)
).reshape(GROUP_ORDER, GROUP_ORDER)
"""(60, 60) table: MULTIPLICATION[a, b] = index(R_a @ R_b)."""

INVERSE: NDArray[np.int64] = _index_of(np.transpose(ROTATIONS, (0, 2, 1)))
"""(60,) table: INVERSE[a] = index(R_a^T)."""


def _neighbourhood() -> NDArray[np.int64]:
    angles = rotation_angles(ROTATIONS)
    five_fold_72 = np.flatnonzero(np.abs(angles - np.deg2rad(72.0)) < 1e-6)
    if len(five_fold_72) != 12:  # pragma: no cover
        raise RuntimeError("expected 12 rotations of 72 degrees")
    return np.concatenate([[0], five_fold_72]).astype(np.int64)


NEIGHBOURHOOD: NDArray[np.int64] = _neighbourhood()
"""(13,) group indices of H: identity first, then the twelve 72-degree rotations."""

NEIGHBOURS: NDArray[np.int64] = MULTIPLICATION[NEIGHBOURHOOD[None, :], np.arange(GROUP_ORDER)[:, None]]
"""(60, 13) table: NEIGHBOURS[g, k] = index(H_k @ R_g)."""

PERMUTATIONS: NDArray[np.int64] = MULTIPLICATION.T.copy()
"""(60, 60) table: PERMUTATIONS[m] is the row order of P_m, i.e. (P_m F)[g] = F[index(R_g R_m)]."""


def permute_group_feature(feature: NDArray, m: int) -> NDArray:
    """Apply P_m: the group feature of the input rotated by R_m.

    Args:
        feature: (..., 60, n) group feature(s).
        m: group index of the input rotation.
    Returns:
        (..., 60, n) with out[..., g, :] = feature[..., index(R_g R_m), :].
    """
    return feature[..., PERMUTATIONS[m], :]


def group_convolution_gather(feature: NDArray) -> NDArray:
    """Gather the 13 left neighbours of every element: (..., 60, n) -> (..., 60, 13, n)."""
    return feature[..., NEIGHBOURS, :]


def orbit(direction: NDArray[np.float64]) -> NDArray[np.float64]:
    """The 60 directions R_g @ d for a unit (3,) direction d: (60, 3).

    For a generic d (trivial stabiliser) the 60 directions are distinct and G permutes them:
    R_h @ orbit[k] = orbit[index(R_h R_k)].
    """
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    return ROTATIONS @ d


def coarse_rotation_scores(feature_target: NDArray, feature_source: NDArray) -> NDArray:
    """Correlation of a target group feature with every permutation of the source one.

    Args:
        feature_target: (N, 60, n) f_q.
        feature_source: (N, 60, n) f_p.
    Returns:
        (N, 60) scores[i, m] = <f_q, P_m f_p>; the argmax is the coarse rotation index,
        i.e. the group element that best maps the source patch onto the target patch.
    """
    # gram[i, a, b] = <f_q[a], f_p[b]>; score[m] = sum_g gram[g, M[g, m]].
    gram = np.matmul(feature_target, np.swapaxes(feature_source, -1, -2))
    flat = gram.reshape(len(gram), GROUP_ORDER * GROUP_ORDER)[:, _SCORE_GATHER]
    return flat.reshape(len(gram), GROUP_ORDER, GROUP_ORDER).sum(axis=-1)


# Flat (m, g) -> g * 60 + M[g, m] positions of the gram entries summed into score[m].
_SCORE_GATHER = (np.arange(GROUP_ORDER)[:, None] * GROUP_ORDER + MULTIPLICATION).T.ravel()


# ---------------------------------------------------------------- Fourier basis of G

IRREP_DIMENSIONS = (1, 3, 3, 4, 5)
"""Dimensions of the real irreducible representations of the icosahedral rotation group."""


def left_translation(h: int) -> NDArray[np.float64]:
    """(60, 60) matrix L_h of (L_h F)[g] = F[index(R_h R_g)] (a group conv is sum_k W_k L_{H_k})."""
    out = np.zeros((GROUP_ORDER, GROUP_ORDER))
    out[np.arange(GROUP_ORDER), MULTIPLICATION[h]] = 1.0
    return out


def _fourier_basis() -> tuple[NDArray[np.float64], tuple[tuple[int, int], ...]]:
    """An orthogonal basis U of R^60 whose column blocks are irreducible under all L_h.

    Left translations commute with right ones, so every eigenspace of a generic symmetric
    combination B of right translations is invariant under all L_h; it is one copy of an
    irreducible representation (dimension d, appearing d times). In that basis every group
    convolution is block diagonal: sum_d d^2 * d^2-entry blocks instead of 60 x 60.
    """
    rng = np.random.default_rng(0)
    weights = rng.standard_normal(GROUP_ORDER)
    right = np.zeros((GROUP_ORDER, GROUP_ORDER))
    for h in range(GROUP_ORDER):  # (R_h F)[g] = F[index(R_g R_h)]
        right[np.arange(GROUP_ORDER), MULTIPLICATION[:, h]] += weights[h]
    eigenvalues, basis = np.linalg.eigh(right + right.T)
    starts = [0] + [i for i in range(1, GROUP_ORDER) if eigenvalues[i] - eigenvalues[i - 1] > 1e-6]
    blocks = tuple((s, e - s) for s, e in zip(starts, starts[1:] + [GROUP_ORDER]))
    expected = sorted(d for d in IRREP_DIMENSIONS for _ in range(d))
    if sorted(size for _, size in blocks) != expected:  # pragma: no cover - numerical failure
        raise RuntimeError(f"Fourier basis: eigenspace sizes {[s for _, s in blocks]}")
    return basis, blocks


FOURIER_BASIS, FOURIER_BLOCKS = _fourier_basis()
"""(60, 60) orthogonal U and its (start, size) column blocks; U^T L_h U is block diagonal."""


def neighbourhood_fourier_blocks(elements: NDArray[np.int64] = NEIGHBOURHOOD
                                  ) -> list[tuple[int, int, NDArray[np.float64]]]:
    """(start, size, U_b^T L_h U_b stacked over the K elements h: (K, size, size)) per block b.

    A group convolution sum_k L_{h_k} F W_k over ``elements`` (default the 13 of H) acts on
    block b of the Fourier coefficients U^T F through these K small matrices only.
    """
    out = []
    for start, size in FOURIER_BLOCKS:
        u = FOURIER_BASIS[:, start:start + size]
        out.append((start, size, np.stack([u.T @ left_translation(h) @ u for h in elements])))
    return out
