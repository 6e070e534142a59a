"""Local patches and the group-equivariant binning that feeds the YOHO-PN backbone.

The backbone phi must be evaluated on the 60 rotated copies R_g · patch of every patch. Done
literally that is 60 network passes. Instead, each patch is binned *once* into a spherical
histogram whose angular bins are the 60 directions D_k = R_k u of the orbit of a generic unit
vector u (times ``n_shells`` radial shells). Because G maps the orbit onto itself, rotating the
patch by R_g only permutes the bins:

    hist(R_g · patch)[k] = hist(patch)[index(R_g^T R_k)] = hist(patch)[BIN_PERMUTATIONS[g, k]].

So the 60 rotated copies cost one gather, and phi(R_g · patch) = MLP(hist[BIN_PERMUTATIONS[g]])
is exactly equivariant: rotating the input by R_m gives f0'[g] = f0[index(R_g R_m)].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from yoho import group as G

ORBIT_SEED_DIRECTION = np.array([0.26, 0.41, 0.87])
"""A generic direction: its 60 images under G are distinct (tested)."""

BIN_DIRECTIONS: NDArray[np.float64] = G.orbit(ORBIT_SEED_DIRECTION)
"""(60, 3) unit directions D_k = R_k u."""

BIN_PERMUTATIONS: NDArray[np.int64] = G.MULTIPLICATION[G.INVERSE]
"""(60, 60): row g lists, for each bin k, the bin of the unrotated histogram it reads,
index(R_g^T R_k)."""


@dataclass(frozen=True)
class PatchConfig:
    """Sizes of the local patch and its histogram (lengths in metres)."""

    radius: float = 0.3  # patch radius r
    max_neighbours: int = 128  # K nearest support points, clipped to r
    n_shells: int = 4  # radial shells
    kappa: float = 8.0  # angular concentration of the soft direction bins
    support_voxel: float = 0.05  # voxel of the support cloud the patch is read from

    def scaled(self, factor: float) -> "PatchConfig":
        """The same patch for data in other units or at another voxel size."""
        return PatchConfig(self.radius * factor, self.max_neighbours, self.n_shells, self.kappa,
                           self.support_voxel * factor)


def patch_offsets(support: NDArray, keypoints: NDArray, cfg: PatchConfig,
                  tree: cKDTree | None = None) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Neighbour offsets x - p of every keypoint p.

    Returns:
        offsets (N, K, 3) float32 metres and a validity mask (N, K) (within the radius).
    """
    tree = tree if tree is not None else cKDTree(support)
    k = min(cfg.max_neighbours, len(support))
    dist, idx = tree.query(keypoints, k=k, distance_upper_bound=cfg.radius)
    dist = dist.reshape(len(keypoints), k)
    idx = idx.reshape(len(keypoints), k)
    valid = np.isfinite(dist) & (dist > 1e-9)
    idx = np.where(valid, idx, 0)
    offsets = (support[idx] - keypoints[:, None, :]).astype(np.float32)
    offsets[~valid] = 0.0
    return offsets, valid


def bin_patches(offsets: NDArray, valid: NDArray, cfg: PatchConfig,
                chunk: int = 1024) -> NDArray[np.float32]:
    """Soft spherical histograms of patches over the 60 orbit directions and radial shells.

    Args:
        offsets: (N, K, 3) neighbour offsets (metres).
        valid: (N, K) mask.
    Returns:
        (N, 60, n_shells) float32 histograms, each summing to 1 (0 for an empty patch).
        Rotating a patch by R_g permutes axis 1 by BIN_PERMUTATIONS[g].
    """
    n = len(offsets)
    out = np.zeros((n, 60, cfg.n_shells), dtype=np.float32)
    dirs = BIN_DIRECTIONS.astype(np.float32)
    centres = (np.arange(cfg.n_shells, dtype=np.float32) + 0.5) / cfg.n_shells
    width = 1.0 / cfg.n_shells
    for s in range(0, n, chunk):
        off = offsets[s:s + chunk]
        w = valid[s:s + chunk].astype(np.float32)
        r = np.linalg.norm(off, axis=-1)
        unit = off / np.maximum(r, 1e-9)[..., None]
        # Soft direction weights exp(kappa (cos - 1)), normalised over the 60 bins: (n, K, 60).
        ang = unit @ (cfg.kappa * dirs.T)
        ang -= np.float32(cfg.kappa)
        np.exp(ang, out=ang)
        norm = ang.sum(axis=-1, keepdims=True)
        rho = r / cfg.radius
        shell = np.clip(1.0 - np.abs(rho[..., None] - centres) / width, 0.0, None)  # (n, K, S)
        shell *= (w / np.maximum(norm[..., 0], 1e-30) / np.maximum(shell.sum(axis=-1), 1e-9))[..., None]
        hist = np.matmul(ang.transpose(0, 2, 1), shell)  # (n, 60, S)
        total = np.maximum(w.sum(axis=1), 1.0)
        out[s:s + chunk] = hist / total[:, None, None]
    return out


def patch_planarity(offsets: NDArray, valid: NDArray) -> NDArray[np.float64]:
    """Smallest PCA eigenvalue over the eigenvalue sum of each patch (0 = planar), (N,)."""
    w = valid.astype(np.float64)
    cnt = np.maximum(w.sum(axis=1), 1.0)
    mean = np.einsum("nk,nki->ni", w, offsets) / cnt[:, None]
    diff = (offsets - mean[:, None, :]) * w[..., None]
    cov = np.einsum("nki,nkj->nij", diff, diff) / cnt[:, None, None]
    ev = np.linalg.eigvalsh(cov)
    return ev[:, 0] / np.maximum(ev.sum(axis=1), 1e-12)


MIN_PATCH_POINTS = 8


def usable_patches(offsets: NDArray, valid: NDArray, planarity_min: float) -> NDArray[np.bool_]:
    """(N,) mask of patches fit for rotation estimation: at least ``MIN_PATCH_POINTS`` points
    and a smallest PCA eigenvalue ratio of at least ``planarity_min`` (the appendix's planar
    keypoint filter). Training and inference share this rule."""
    return (patch_planarity(offsets, valid) >= planarity_min) & (valid.sum(axis=1) >= MIN_PATCH_POINTS)


def select_keypoints(points: NDArray, n: int, seed: int) -> NDArray[np.int64]:
    """Seeded random choice of ``n`` point indices (all points, in order, if there are fewer)."""
    if len(points) <= n:
        return np.arange(len(points))
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(len(points), size=n, replace=False))
