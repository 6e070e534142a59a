"""Point-cloud operations on numpy arrays: voxel grid, normals, local PCA, scale checks."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree


def capped_subset(n: int, cap: int) -> NDArray[np.int64]:
    """Indices of at most ``cap`` of ``n`` points: all of them, or a subset seeded by ``n`` (the
    same cloud always gives the same subset)."""
    if n <= cap:
        return np.arange(n)
    return np.random.default_rng(n).choice(n, size=cap, replace=False)


def voxel_downsample(points: NDArray, voxel_size: float) -> NDArray[np.float64]:
    """Average the points falling in each cubic voxel of edge ``voxel_size`` (same units).

    Args:
        points: (N, 3).
        voxel_size: voxel edge length (> 0).
    Returns:
        (M, 3) voxel centroids, ordered by voxel key (deterministic).
    """
    return voxel_downsample_chunks([points], voxel_size)


def voxel_downsample_chunks(chunks: Iterable[NDArray], voxel_size: float) -> NDArray[np.float64]:
    """:func:`voxel_downsample` of the concatenated chunks, holding only one chunk and the
    per-voxel sums at a time (for clouds too large to copy whole). Equal to the one-array
    result up to the order of the floating-point sums (exactly equal for a single chunk)."""
    if voxel_size <= 0:
        raise ValueError("voxel_size must be positive")
    parts = []
    for chunk in chunks:
        pts = np.asarray(chunk, dtype=np.float64)
        if not len(pts):
            continue
        keys = np.floor(pts / voxel_size).astype(np.int64)
        uniq, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        sums = np.zeros((len(counts), 3))
        np.add.at(sums, inverse.reshape(-1), pts)
        parts.append((uniq, sums, counts))
    if not parts:
        return np.zeros((0, 3))
    if len(parts) == 1:
        _, sums, counts = parts[0]
        return sums / counts[:, None]
    keys = np.concatenate([k for k, _, _ in parts])
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    n = int(inverse.max()) + 1
    sums, counts = np.zeros((n, 3)), np.zeros(n)
    np.add.at(sums, inverse, np.concatenate([s for _, s, _ in parts]))
    np.add.at(counts, inverse, np.concatenate([c for _, _, c in parts]))
    return sums / counts[:, None]


def local_pca(points: NDArray, centres: NDArray, radius: float, max_neighbours: int = 64,
              tree: cKDTree | None = None) -> tuple[NDArray, NDArray]:
    """PCA of the neighbourhood (within ``radius``) of each centre.

    Returns:
        eigenvalues (M, 3) ascending (units^2) and eigenvectors (M, 3, 3) as columns;
        the first column is the normal direction. Centres with < 3 neighbours get zeros.
    """
    pts = np.asarray(points, dtype=np.float64)
    tree = tree if tree is not None else cKDTree(pts)
    k = min(max_neighbours, len(pts))
    dist, idx = tree.query(centres, k=k, distance_upper_bound=radius)
    valid = np.isfinite(dist)
    idx = np.where(valid, idx, 0)
    nbr = pts[idx]  # (M, k, 3)
    w = valid.astype(np.float64)
    cnt = w.sum(axis=1)
    mean = np.einsum("mk,mki->mi", w, nbr) / np.maximum(cnt, 1)[:, None]
    diff = (nbr - mean[:, None, :]) * w[..., None]
    cov = np.einsum("mki,mkj->mij", diff, diff) / np.maximum(cnt, 1)[:, None, None]
    evals, evecs = np.linalg.eigh(cov)
    evals[cnt < 3] = 0.0
    return evals, evecs


def estimate_normals(points: NDArray, radius: float, max_neighbours: int = 30,
                     viewpoint: NDArray | None = None) -> NDArray[np.float64]:
    """Unit normals (N, 3) by local PCA, oriented towards ``viewpoint`` (default origin)."""
    pts = np.asarray(points, dtype=np.float64)
    _, evecs = local_pca(pts, pts, radius, max_neighbours)
    normals = evecs[:, :, 0]
    vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)
    flip = np.einsum("ni,ni->n", normals, vp - pts) < 0
    normals[flip] *= -1
    return normals


def median_spacing(points: NDArray, sample: int = 2000, seed: int = 0) -> float:
    """Median nearest-neighbour distance over a seeded sample of points (input units)."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 2:
        return 0.0
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(pts), size=min(sample, len(pts)), replace=False)
    d, _ = cKDTree(pts).query(pts[pick], k=2)
    return float(np.median(d[:, 1]))


def bounding_extent(points: NDArray) -> float:
    """Largest side of the axis-aligned bounding box (input units)."""
    pts = np.asarray(points, dtype=np.float64)
    return float((pts.max(axis=0) - pts.min(axis=0)).max())


AUTO_VOXEL_RADIUS_DIVISOR = 38.0
"""The trained scale: the 195 development 3DMatch fragments have a median point-to-centre
distance of 0.96 m (median over fragments) at the 0.025 m reference voxel."""


def auto_voxel_size(clouds: list[NDArray]) -> float:
    """A voxel size for data of unknown scale, in its own units: the clouds' median distance of
    points to their median centre over ``AUTO_VOXEL_RADIUS_DIVISOR``, and never below the
    median point spacing; rounded to two significant digits. 3DMatch fragments get 0.025
    (metres) in the median, 0.017-0.032 for 90 % of them; the Stanford bunny scans 0.0013.

    Raises:
        ValueError: for clouds with fewer than 2 points or no extent.
    """
    radii, spacings = [], []
    for c in clouds:
        pts = np.asarray(c, dtype=np.float64)
        if len(pts) < 2:
            raise ValueError("auto voxel size needs clouds of at least 2 points")
        radii.append(np.median(np.linalg.norm(pts - np.median(pts, axis=0), axis=1)))
        spacings.append(median_spacing(pts))
    voxel = max(float(np.mean(radii)) / AUTO_VOXEL_RADIUS_DIVISOR, float(np.mean(spacings)))
    if not np.isfinite(voxel) or voxel <= 0:
        raise ValueError("auto voxel size: the clouds have no extent")
    return float(f"{voxel:.2g}")


ORIGIN_GRID_VOXELS = 40
"""Local origins lie on a grid of this many voxels, a multiple of every voxel grid the
pipeline uses (1, 2, 4 and 8 voxels), so that moving a cloud there leaves its voxelisations as
they were."""


def local_origin(points: NDArray, voxel_size: float) -> NDArray[np.float64]:
    """(3,) float64: the centroid of ``points`` rounded to a multiple of ``ORIGIN_GRID_VOXELS``
    voxels. Clouds are moved there before anything is computed in float32, since georeferenced
    coordinates (LiDAR, UTM) are far too large for float32; the transforms are moved back."""
    step = ORIGIN_GRID_VOXELS * float(voxel_size)
    centre = np.asarray(points, dtype=np.float64).mean(axis=0)
    return np.round(centre / step) * step


def from_local_origins(T_local: NDArray, origin_source: NDArray, origin_target: NDArray) -> NDArray[np.float64]:
    """The (4, 4) transform between the clouds' own frames, from ``T_local`` between the clouds
    moved to their local origins (:func:`local_origin`): x_t = T_local (x_s - o_s) + o_t."""
    T = np.array(T_local, dtype=np.float64)
    T[:3, 3] += np.asarray(origin_target, np.float64) - T[:3, :3] @ np.asarray(origin_source, np.float64)
    return T
