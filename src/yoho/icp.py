"""Robust, coarse-to-fine point-to-plane ICP: the final alignment after RANSAC (``--refine icp``).

Schedule (lengths in multiples of the voxel size v, 2.5 cm for the 3DMatch grid):

* level 0 on a 4v grid: correspondence distance shrinking 12v -> 4v;
* level 1 on a 2v grid: 4v -> 2v;
* level 2 on the v grid: 2v -> 1v.

Each step minimises the linearised point-to-plane residual n·(T p - q) with Geman-McClure
weights (scale a third of the current correspondence distance), so far-off pairs that pass the
distance gate pull little. The wide first gate pulls in estimates several degrees off; the
robust kernel and the fine level keep the good ones where they are.

A cloud is prepared once (:func:`prepare_icp_cloud`: grids, normals, KD-trees) and reused for
every pair it takes part in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from yoho.errors import InputError
from yoho.geometry import make_transform, quaternion_to_matrix, transform_errors
from yoho.pointops import capped_subset, estimate_normals, voxel_downsample

REFINE_CHOICES = ("none", "icp")
"""The values of ``--refine`` / ``refine=``."""

LEVELS = ((4.0, 12.0, 4.0), (2.0, 4.0, 2.0), (1.0, 2.0, 1.0))
"""(grid, first distance, last distance) per level, in voxels."""
ITERATIONS_PER_LEVEL = 12
MAX_SOURCE_POINTS = 6000  # per level; a seeded subset keeps a step's cost bounded
MIN_CORRESPONDENCES = 12


def check_refine(refine: str) -> str:
    """``refine`` itself, or an InputError naming the choices."""
    if refine not in REFINE_CHOICES:
        raise InputError(f"unknown refine '{refine}'; choose from {', '.join(REFINE_CHOICES)}")
    return refine


@dataclass
class IcpCloud:
    """One cloud prepared for ICP at every level of the schedule.

    Attributes:
        voxel_size: v (data units).
        points: per level, (M_l, 3) float64 grid centroids.
        normals: per level, (M_l, 3) unit normals.
        trees: per level, a KD-tree of ``points``.
    """

    voxel_size: float
    points: list[NDArray[np.float64]]
    normals: list[NDArray[np.float64]]
    trees: list[cKDTree]


def prepare_icp_cloud(points: NDArray, voxel_size: float) -> IcpCloud:
    """Voxelise ``points`` (N, 3) at each level's grid and estimate normals (radius 2.5 grids)."""
    pts, nrm, trees = [], [], []
    for grid, _, _ in LEVELS:
        g = grid * voxel_size
        down = voxel_downsample(points, g)
        pts.append(down)
        nrm.append(estimate_normals(down, radius=2.5 * g))
        trees.append(cKDTree(down))
    return IcpCloud(float(voxel_size), pts, nrm, trees)


@dataclass
class IcpResult:
    """Outcome of :func:`refine_icp`.

    Attributes:
        T_target_source: (4, 4) refined transform.
        fitness: fraction of the (fine-level) source points with a target point within 2v.
        rmse: RMS point-to-plane residual of those points (data units).
        iterations: steps taken over all levels.
    """

    T_target_source: NDArray[np.float64]
    fitness: float
    rmse: float
    iterations: int


def _step(src: NDArray, tgt_pts: NDArray, tgt_nrm: NDArray, tree: cKDTree, T: NDArray,
          max_distance: float) -> tuple[NDArray | None, int]:
    """One Gauss-Newton step; returns the increment dT (None: too few matches) and the count."""
    moved = src @ T[:3, :3].T + T[:3, 3]
    dist, idx = tree.query(moved, distance_upper_bound=max_distance)
    ok = np.isfinite(dist)
    if ok.sum() < MIN_CORRESPONDENCES:
        return None, int(ok.sum())
    p, q, n = moved[ok], tgt_pts[idx[ok]], tgt_nrm[idx[ok]]
    r = np.einsum("ij,ij->i", n, p - q)
    c2 = (max_distance / 3.0) ** 2
    w = c2 / (c2 + r * r) ** 2  # Geman-McClure IRLS weights
    a = np.hstack([np.cross(p, n), n])
    # einsum, not BLAS: these reductions over thousands of points then do not depend on the
    # number of BLAS threads, so parallel and sequential runs agree bit for bit.
    h = np.einsum("n,ni,nj->ij", w, a, a)
    x = np.linalg.solve(h + 1e-9 * np.trace(h) * np.eye(6), -np.einsum("n,ni->i", w * r, a))
    dT = make_transform(quaternion_to_matrix(np.concatenate([[1.0], 0.5 * x[:3]])), x[3:])
    return dT, int(ok.sum())


def refine_icp(source: IcpCloud, target: IcpCloud, T_init: NDArray,
               iterations_per_level: int = ITERATIONS_PER_LEVEL) -> IcpResult:
    """Refine T_target_source from ``T_init`` (4, 4) with the coarse-to-fine robust schedule.

    Both clouds must be prepared with the same voxel size. A level with too few matches
    leaves the transform as it is (the caller's confidence sees the low fitness).
    """
    if not np.isclose(source.voxel_size, target.voxel_size):
        raise ValueError("source and target were prepared with different voxel sizes")
    v = source.voxel_size
    T = np.asarray(T_init, dtype=np.float64).copy()
    steps = 0
    for level, (_, first, last) in enumerate(LEVELS):
        src = source.points[level][capped_subset(len(source.points[level]), MAX_SOURCE_POINTS)]
        for k in range(iterations_per_level):
            frac = k / max(1, iterations_per_level - 1)
            max_distance = v * first * (last / first) ** frac  # geometric shrink
            dT, _ = _step(src, target.points[level], target.normals[level], target.trees[level],
                          T, max_distance)
            if dT is None:
                break
            T = dT @ T
            steps += 1
    fitness, rmse = alignment_fitness(source, target, T)
    return IcpResult(T, fitness, rmse, steps)


def final_alignment(source: IcpCloud, target: IcpCloud, T: NDArray, refine: str
                    ) -> tuple[NDArray[np.float64], float, float]:
    """(T, fitness, rmse) of the final estimate: refined from ``T`` for ``refine="icp"``, ``T``
    itself for "none"; fitness and rmse as in :func:`alignment_fitness`."""
    if check_refine(refine) == "icp":
        icp = refine_icp(source, target, T)
        return icp.T_target_source, icp.fitness, icp.rmse
    return (np.asarray(T, dtype=np.float64), *alignment_fitness(source, target, T))


def alignment_fitness(source: IcpCloud, target: IcpCloud, T: NDArray,
                      distance_voxels: float = 2.0) -> tuple[float, float]:
    """(fitness, rmse) of ``T`` on the fine level: the fraction of source points with a target
    point within ``distance_voxels`` voxels, and their RMS point-to-plane residual."""
    level = len(LEVELS) - 1
    src = source.points[level]
    moved = src @ T[:3, :3].T + T[:3, 3]
    dist, idx = target.trees[level].query(moved, distance_upper_bound=distance_voxels * source.voxel_size)
    ok = np.isfinite(dist)
    if not ok.any():
        return 0.0, float("nan")
    r = np.einsum("ij,ij->i", target.normals[level][idx[ok]], moved[ok] - target.points[level][idx[ok]])
    return float(ok.mean()), float(np.sqrt(np.mean(r * r)))


TURNED_ANGLES_DEG = (90.0, 180.0, 270.0)
TURNED_DISTINCT_DEG = 10.0  # a turned placement ICP brings back within this of T is no alternative
TURNED_MIN_OVERLAP = 30  # fine-level source points near the target, for the overlap's principal axes


def turned_placements(source: IcpCloud, target: IcpCloud, T: NDArray) -> list[NDArray[np.float64]]:
    """``T`` (4, 4, target <- source) turned by ``TURNED_ANGLES_DEG`` about each principal axis
    of the source's overlap with the target under ``T``, through the overlap's centre (the
    fine-level source points within 2 voxels of the target): 9 placements, none when fewer than
    ``TURNED_MIN_OVERLAP`` points overlap."""
    level = len(LEVELS) - 1
    moved = source.points[level] @ T[:3, :3].T + T[:3, 3]
    dist, _ = target.trees[level].query(moved, distance_upper_bound=2.0 * source.voxel_size)
    near = moved[np.isfinite(dist)]
    if len(near) < TURNED_MIN_OVERLAP:
        return []
    centre = near.mean(axis=0)
    _, axes = np.linalg.eigh(np.cov((near - centre).T))
    out = []
    for axis in axes.T:
        for angle in TURNED_ANGLES_DEG:
            R = Rotation.from_rotvec(np.radians(angle) * axis).as_matrix()
            out.append(make_transform(R, centre - R @ centre) @ T)
    return out


def best_turned(source: IcpCloud, target: IcpCloud, T: NDArray, distance_voxels: float = 1.0
                ) -> tuple[float, NDArray[np.float64] | None] | None:
    """The best turned placement of the source and how well it fits: (the best fitness
    (:func:`alignment_fitness` within ``distance_voxels``) of its :func:`turned_placements`,
    each refined by :func:`refine_icp`, over the fitness of ``T`` itself; that placement (4, 4,
    target <- source)). Placements that ICP brings back within ``TURNED_DISTINCT_DEG`` of ``T``
    do not count ((0.0, None) when none is distinct). None when too little overlaps to turn or
    ``T`` fits nothing. Costs nine ICPs (about 0.3-0.6 s at the 3DMatch voxel)."""
    fit, _ = alignment_fitness(source, target, T, distance_voxels)
    starts = turned_placements(source, target, T)
    if not starts or fit <= 0:
        return None
    best, best_T = 0.0, None
    for start in starts:
        U = refine_icp(source, target, start).T_target_source
        if transform_errors(U, T)[0] > TURNED_DISTINCT_DEG:
            f = alignment_fitness(source, target, U, distance_voxels)[0]
            if f > best:
                best, best_T = f, U
    return best / fit, best_T


def turned_fit(source: IcpCloud, target: IcpCloud, T: NDArray, distance_voxels: float = 1.0) -> float | None:
    """How well the source fits turned: the ratio of :func:`best_turned`. Near 1 or above: a
    turned placement fits as well (a symmetric room), so the fit of ``T`` is no evidence that
    it is the right one. None when too little overlaps to turn or ``T`` fits nothing."""
    turned = best_turned(source, target, T, distance_voxels)
    return None if turned is None else turned[0]


DEGENERATE_CONDITIONING = 0.01
"""Below this, :func:`overlap_conditioning` calls the overlap degenerate."""


def overlap_conditioning(source: IcpCloud, target: IcpCloud, T: NDArray,
                         distance_voxels: float = 2.0) -> float:
    """How well the overlap pins the transform down, in [0, 1]: the smallest over the largest
    eigenvalue of the point-to-plane information matrix sum J^T J, J = [(p - c) x n / rho, n],
    over the source points within ``distance_voxels`` of the target (c their centre, rho their
    RMS distance to it, so rotations count as displacements). Near 0 the overlap is planar or
    otherwise sliding (a plane, a corridor, a cylinder): some motion leaves it unchanged."""
    level = len(LEVELS) - 1
    moved = source.points[level] @ T[:3, :3].T + T[:3, 3]
    dist, idx = target.trees[level].query(moved, distance_upper_bound=distance_voxels * source.voxel_size)
    ok = np.isfinite(dist)
    if ok.sum() < MIN_CORRESPONDENCES:
        return 0.0
    p, n = moved[ok], target.normals[level][idx[ok]]
    centred = p - p.mean(axis=0)
    rho = max(float(np.sqrt(np.mean(np.einsum("ij,ij->i", centred, centred)))), 1e-12)
    j = np.hstack([np.cross(centred, n) / rho, n])
    ev = np.linalg.eigvalsh(np.einsum("ni,nj->ij", j, j))
    return float(max(ev[0], 0.0) / max(ev[-1], 1e-300))
