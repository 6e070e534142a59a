"""Point-to-plane ICP refinement (numpy + scipy), for the optional ``--icp`` step."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from yoho.geometry import make_transform, quaternion_to_matrix
from yoho.pointops import estimate_normals, voxel_downsample


def icp_point_to_plane(source: NDArray, target: NDArray, T_init: NDArray, max_distance: float,
                       voxel_size: float, iterations: int = 30, tol: float = 1e-6) -> NDArray[np.float64]:
    """Refine T_target_source by minimising point-to-plane distances to the target.

    Args:
        source, target: (N, 3) / (M, 3) clouds (same units).
        T_init: (4, 4) initial T_target_source.
        max_distance: correspondences farther than this are ignored.
        voxel_size: both clouds are downsampled to this grid first.
    Returns:
        The refined (4, 4) T_target_source (T_init if too few correspondences).
    """
    src = voxel_downsample(source, voxel_size)
    tgt = voxel_downsample(target, voxel_size)
    normals = estimate_normals(tgt, radius=2.5 * voxel_size)
    tree = cKDTree(tgt)
    T = np.asarray(T_init, dtype=np.float64).copy()
    for _ in range(iterations):
        moved = src @ T[:3, :3].T + T[:3, 3]
        dist, idx = tree.query(moved, distance_upper_bound=max_distance)
        ok = np.isfinite(dist)
        if ok.sum() < 6:
            break
        p, q, n = moved[ok], tgt[idx[ok]], normals[idx[ok]]
        # Linearised: r = n.(p + w x p + t - q); unknowns x = [w, t].
        a = np.hstack([np.cross(p, n), n])
        b = -np.einsum("ij,ij->i", n, p - q)
        x, *_ = np.linalg.lstsq(a.T @ a + 1e-9 * np.eye(6), a.T @ b, rcond=None)
        half = 0.5 * x[:3]
        dT = make_transform(quaternion_to_matrix(np.concatenate([[1.0], half])), x[3:])
        T = dT @ T
        if np.linalg.norm(x) < tol:
            break
    return T
