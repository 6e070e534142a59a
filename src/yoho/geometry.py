"""Rigid-transform maths: Kabsch/Umeyama, quaternions, random rotations, errors.

Transforms are 4x4 float64 matrices named ``T_target_source``: they map points expressed in
the source frame into the target frame, ``x_target = T[:3, :3] @ x_source + T[:3, 3]``.
Quaternions are stored **(w, x, y, z)** (scalar first) with w >= 0 unless stated otherwise.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def make_transform(rotation: NDArray, translation: NDArray) -> NDArray[np.float64]:
    """Build (..., 4, 4) transforms from (..., 3, 3) rotations and (..., 3) translations."""
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    shape = rotation.shape[:-2]
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def invert_transform(transform: NDArray) -> NDArray[np.float64]:
    """Inverse of (..., 4, 4) rigid transforms, using R^T rather than a general inverse."""
    t = np.asarray(transform, dtype=np.float64)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    return make_transform(rt, -np.einsum("...ij,...j->...i", rt, t[..., :3, 3]))


def compose(*transforms: NDArray) -> NDArray[np.float64]:
    """Product T_1 @ T_2 @ ... (apply the last one first)."""
    out = np.eye(4)
    for t in transforms:
        out = out @ np.asarray(t, dtype=np.float64)
    return out


def apply_transform(transform: NDArray, points: NDArray) -> NDArray[np.float64]:
    """Apply a (4, 4) transform to (N, 3) points."""
    t = np.asarray(transform, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) @ t[:3, :3].T + t[:3, 3]


def kabsch(
    source: NDArray, target: NDArray, weights: NDArray | None = None
) -> NDArray[np.float64]:
    """Weighted least-squares rigid transform (Kabsch/Umeyama without scale), reflection safe.

    Minimises sum_i w_i ||R s_i + t - q_i||^2. Works batched.

    Args:
        source: (..., N, 3) points s_i.
        target: (..., N, 3) points q_i.
        weights: (..., N) non-negative weights, or None for uniform.
    Returns:
        (..., 4, 4) T_target_source. Degenerate input (all weights zero, collinear points)
        still returns a proper rotation (det = +1); check the residual to detect it.
    """
    s = np.asarray(source, dtype=np.float64)
    q = np.asarray(target, dtype=np.float64)
    if weights is None:
        w = np.ones(s.shape[:-1])
    else:
        w = np.asarray(weights, dtype=np.float64)
    wsum = np.maximum(w.sum(axis=-1, keepdims=True), 1e-12)
    wn = w / wsum
    s_mean = np.einsum("...n,...ni->...i", wn, s)
    q_mean = np.einsum("...n,...ni->...i", wn, q)
    sc = s - s_mean[..., None, :]
    qc = q - q_mean[..., None, :]
    cov = np.einsum("...n,...ni,...nj->...ij", wn, qc, sc)  # sum w q s^T
    u, _, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0, 1.0, d)
    fix = np.ones(cov.shape[:-1])
    fix[..., 2] = d
    rot = u @ (fix[..., :, None] * vt)
    trans = q_mean - np.einsum("...ij,...j->...i", rot, s_mean)
    return make_transform(rot, trans)


def quaternion_to_matrix(quaternion: NDArray) -> NDArray[np.float64]:
    """(..., 4) quaternions (w, x, y, z), any norm > 0, to (..., 3, 3) rotation matrices."""
    q = np.asarray(quaternion, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quaternion(rotation: NDArray) -> NDArray[np.float64]:
    """(..., 3, 3) rotation matrices to (..., 4) unit quaternions (w, x, y, z) with w >= 0."""
    from scipy.spatial.transform import Rotation

    r = np.asarray(rotation, dtype=np.float64)
    flat = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_quat()  # scipy: (x, y, z, w)
    q = np.concatenate([flat[:, 3:], flat[:, :3]], axis=1)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(r.shape[:-2] + (4,))


def quaternion_multiply(a: NDArray, b: NDArray) -> NDArray[np.float64]:
    """Hamilton product a ⊗ b of (..., 4) quaternions (w, x, y, z); R(a ⊗ b) = R(a) R(b)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def random_rotations(n: int, seed: int | np.random.Generator) -> NDArray[np.float64]:
    """(n, 3, 3) rotations drawn uniformly (Haar) from SO(3), reproducibly from ``seed``."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return quaternion_to_matrix(q)


def rotation_error_deg(r_est: NDArray, r_gt: NDArray) -> NDArray[np.float64]:
    """Geodesic angle in degrees between (..., 3, 3) rotations."""
    rel = np.einsum("...ji,...jk->...ik", np.asarray(r_gt, float), np.asarray(r_est, float))
    cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def translation_error(t_est: NDArray, t_gt: NDArray) -> NDArray[np.float64]:
    """Euclidean distance between (..., 3) translations (same unit as the input)."""
    return np.linalg.norm(np.asarray(t_est, float) - np.asarray(t_gt, float), axis=-1)


def transform_errors(T_est: NDArray, T_gt: NDArray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in input units) of 4x4 transforms."""
    T_est = np.asarray(T_est, float)
    T_gt = np.asarray(T_gt, float)
    return (
        float(rotation_error_deg(T_est[:3, :3], T_gt[:3, :3])),
        float(translation_error(T_est[:3, 3], T_gt[:3, 3])),
    )
