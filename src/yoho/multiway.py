"""Merge many scans: pairwise YOHO registration on a maximum spanning tree of inlier counts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree

from yoho.geometry import apply_transform, invert_transform
from yoho.icp import prepare_icp_cloud, refine_icp
from yoho.matching import mutual_nearest_neighbours
from yoho.nn import YohoNetworks
from yoho.pipeline import REFERENCE_VOXEL, YohoConfig, YohoExtractor, estimate, resolve_voxel_size
from yoho.pointops import voxel_downsample


@dataclass
class MergeResult:
    """Per-scan poses in the frame of scan 0 (the world), and the merged cloud.

    Attributes:
        T_world_scan: list of (4, 4); identity for scans not connected to scan 0.
        connected: whether each scan was placed by confident registrations.
        points: (M, 3) union of the placed scans, voxel-downsampled.
        pair_inliers: (S, S) inlier counts of every pairwise registration.
    """

    T_world_scan: list[NDArray[np.float64]]
    connected: list[bool]
    points: NDArray[np.float64]
    pair_inliers: NDArray[np.int64]


def merge_scans(clouds: list[NDArray], method: str = "yoho-o", voxel_size: float | str = REFERENCE_VOXEL,
                iters: int = 1000, seed: int = 0, weights: str | None = None,
                min_inliers: int = 10, refine: str = "icp") -> MergeResult:
    """Register every pair of scans once, keep a maximum spanning tree of inlier counts, refine
    its edges with robust point-to-plane ICP (``refine="icp"``), and chain the transforms from
    scan 0."""
    voxel_size = resolve_voxel_size(voxel_size, clouds)
    cfg = YohoConfig(voxel_size=voxel_size, iters=iters, min_inliers=min_inliers)
    extractor = YohoExtractor(YohoNetworks.load(weights), cfg)
    feats = [extractor.extract(c, seed + k, f"scan {k}") for k, c in enumerate(clouds)]
    n = len(clouds)
    inliers = np.zeros((n, n), dtype=np.int64)
    T_pair: dict[tuple[int, int], NDArray] = {}
    for a in range(n):
        for b in range(a + 1, n):
            corr = mutual_nearest_neighbours(feats[b]["descriptors"], feats[a]["descriptors"])
            res, _ = estimate(extractor.networks, feats[b], feats[a], corr, method,
                              cfg.inlier_threshold, iters, seed)
            inliers[a, b] = inliers[b, a] = res.num_inliers
            T_pair[(a, b)] = res.T_target_source  # maps scan b into scan a
    graph = np.where(inliers >= min_inliers, -inliers.astype(float), 0.0)
    tree = minimum_spanning_tree(csr_matrix(np.triu(graph))).toarray()
    tree = ((tree + tree.T) != 0).astype(float)
    order, parents = breadth_first_order(csr_matrix(tree), 0, directed=False)
    poses = [np.eye(4) for _ in range(n)]
    connected = [False] * n
    connected[0] = True
    for node in order[1:]:
        parent = parents[node]
        T_parent_node = T_pair[(parent, node)] if parent < node else invert_transform(T_pair[(node, parent)])
        if refine == "icp":  # refine each tree edge on the voxelised clouds before chaining
            T_parent_node = refine_icp(prepare_icp_cloud(clouds[node], voxel_size),
                                       prepare_icp_cloud(clouds[parent], voxel_size),
                                       T_parent_node).T_target_source
        poses[node] = poses[parent] @ T_parent_node
        connected[node] = True
    placed = [apply_transform(poses[k], c) for k, c in enumerate(clouds) if connected[k]]
    merged = voxel_downsample(np.concatenate(placed), voxel_size)
    return MergeResult(poses, connected, merged, inliers)
