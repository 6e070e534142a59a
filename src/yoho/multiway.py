"""Merge many scans into one scene: descriptors once per scan, candidate pairs, pairwise YOHO
registration with ICP, and a robust pose graph that rejects wrong edges through loops.

Candidate pairs are all pairs for small sets; for larger ones each scan is paired with its
``top_k`` most similar scans by a global descriptor (the mean of its local descriptors), so the
number of registrations grows about linearly with the number of scans.
"""

from __future__ import annotations

import functools
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from yoho.confidence import assess
from yoho.errors import InputError
from yoho.geometry import apply_transform
from yoho.icp import IcpCloud, check_refine, final_alignment, prepare_icp_cloud
from yoho.matching import mutual_nearest_neighbours
from yoho.nn import YohoNetworks
from yoho.parallel import load_spilled, open_spilled, runner, spill_arrays
from yoho.pipeline import (REFERENCE_VOXEL, YohoConfig, YohoExtractor, estimate, overlap_verifier,
                           resolve_voxel_size)
from yoho.pointops import voxel_downsample
from yoho.posegraph import SOLVERS, Edge, component_of_zero, optimise_open3d, optimise_scipy

ALL_PAIRS_UP_TO = 12  # scans; beyond, top-k retrieval by global descriptor
PRUNE_VOXELS = 8.0  # pose-graph residual beyond which an edge is wrong (0.2 m at 0.025)
LENGTH_SCALE_VOXELS = 40.0  # a radian of rotation error counts as this many voxels (1 m at 0.025)


def _solver(name: str):
    """The pose-graph solver: Open3D's when asked for or, for "auto", when installed."""
    if name not in SOLVERS:
        raise InputError(f"unknown pose-graph solver '{name}'; choose from {', '.join(SOLVERS)}")
    if name == "scipy":
        return optimise_scipy
    try:
        import open3d  # noqa: F401
    except ImportError:
        if name == "open3d":
            raise InputError("the open3d solver needs Open3D: pip install 'yoho[baselines]'") from None
        return optimise_scipy
    return optimise_open3d


@dataclass
class PairRecord:
    """One candidate registration: ``T_a_b`` maps scan b into scan a."""

    a: int
    b: int
    T_a_b: NDArray[np.float64]
    num_inliers: int
    inlier_ratio: float
    icp_fitness: float
    confidence: float  # calibrated probability that T_a_b is right (yoho.confidence)
    accepted: bool  # confident enough to enter the pose graph


@dataclass
class MergeResult:
    """Per-scan poses in the frame of scan 0 (the world), and the merged cloud.

    Attributes:
        T_world_scan: per scan, (4, 4), or None when it could not be placed.
        unplaced: scan index -> the reason it was not placed.
        points: (M, 3) union of the placed scans, voxel-downsampled.
        pairs: every candidate registration; ``edges_used`` / ``edges_rejected`` index it.
    """

    T_world_scan: list[NDArray[np.float64] | None]
    unplaced: dict[int, str]
    points: NDArray[np.float64]
    pairs: list[PairRecord] = field(default_factory=list)
    edges_used: list[int] = field(default_factory=list)
    edges_rejected: list[int] = field(default_factory=list)

    @property
    def connected(self) -> list[bool]:
        return [T is not None for T in self.T_world_scan]


def candidate_pairs(descriptors: list[NDArray], top_k: int = 6,
                    all_pairs_up_to: int = ALL_PAIRS_UP_TO) -> list[tuple[int, int]]:
    """(a, b) pairs with a < b to register: all of them for up to ``all_pairs_up_to`` scans,
    else each scan with its ``top_k`` nearest scans by cosine similarity of the global
    descriptors (mean of the unit local descriptors, re-normalised)."""
    n = len(descriptors)
    if n <= all_pairs_up_to:
        return [(a, b) for a in range(n) for b in range(a + 1, n)]
    g = np.stack([d.mean(axis=0) for d in descriptors])
    g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    sim = g @ g.T
    np.fill_diagonal(sim, -np.inf)
    out = set()
    for a in range(n):
        for b in np.argsort(-sim[a], kind="stable")[:top_k]:
            out.add((min(a, int(b)), max(a, int(b))))
    return sorted(out)


def _contested(n: int, edges: list[Edge], inliers: list[int], rejected: list[int]) -> dict[int, str]:
    """Scans whose placement the graph cannot vouch for: exactly one kept edge while others
    were rejected (one edge against disagreeing ones is no loop check; two or more kept edges
    close a loop through the scan), and the scans that only they connect to scan 0."""
    out: dict[int, str] = {}
    for k in range(1, n):
        kept = sum(k in (edges[e].a, edges[e].b) for e in inliers)
        lost = sum(k in (edges[e].a, edges[e].b) for e in rejected)
        if kept == 1 and lost > 0:
            out[k] = (f"its registrations disagree (1 consistent with the others, {lost} rejected "
                      "by the pose graph): placement not verified")
    if out:
        reach = component_of_zero(n, edges, [e for e in inliers
                                             if edges[e].a not in out and edges[e].b not in out])
        for k in range(1, n):
            if k not in reach and k not in out and any(k in (edges[e].a, edges[e].b) for e in inliers):
                out[k] = "connected to scan 0 only through scans whose placement is not verified"
    return out


BRIDGE_CONFIDENCE = 0.9
"""An edge that no loop checks (a bridge of the kept graph) must be at least this confident."""


def _weak_bridges(n: int, edges: list[Edge], inliers: list[int], unplaced: dict[int, str]) -> dict[int, str]:
    """Scans joined to scan 0 only through a bridge edge (one that no loop checks) whose
    confidence is below ``BRIDGE_CONFIDENCE``: loop consistency cannot vouch for it."""
    keep = [e for e in inliers if edges[e].a not in unplaced and edges[e].b not in unplaced]
    out: dict[int, str] = {}
    for e in sorted(keep, key=lambda e: edges[e].weight):
        if edges[e].weight >= BRIDGE_CONFIDENCE:
            break
        reach = component_of_zero(n, edges, keep)
        without = [f for f in keep if f != e]
        cut = reach - component_of_zero(n, edges, without)
        if cut:  # a bridge: drop it and everything behind it
            keep = without
            for k in cut:
                out[k] = (f"joined to the others only by one registration that no loop checks "
                          f"(scans {edges[e].a}-{edges[e].b}, confidence {edges[e].weight:.2f} < "
                          f"{BRIDGE_CONFIDENCE})")
    return out


def merge_scans(clouds: list[NDArray], method: str = "yoho-o", voxel_size: float | str = REFERENCE_VOXEL,
                iters: int = 1000, seed: int = 0, weights: str | None = None,
                min_inliers: int = 10, refine: str = "icp", solver: str = "auto",
                top_k: int = 6, progress: bool = False, workers: int = 1,
                scheduler: str | None = None) -> MergeResult:
    """Register scans into the frame of scan 0.

    Args:
        clouds: (N_k, 3) arrays in the same units.
        refine: "icp" refines every pairwise estimate (:mod:`yoho.icp`).
        solver: "scipy", "open3d" or "auto" (Open3D when installed).
        top_k: candidates per scan beyond ``ALL_PAIRS_UP_TO`` scans.
        progress: show progress bars (features, pairs).
        workers, scheduler: run feature extraction and the pairwise registrations on local
            processes or on a Dask cluster (:mod:`yoho.parallel`); the result is the same.
    Returns:
        A :class:`MergeResult`; scans that no consistent edge connects to scan 0 are left
        unplaced, with the reason.
    """
    check_refine(refine)
    voxel_size = resolve_voxel_size(voxel_size, clouds)
    cfg = YohoConfig(voxel_size=voxel_size, iters=iters, min_inliers=min_inliers)
    YohoNetworks.load(weights)  # a missing weights file fails here, before any work
    bar = functools.partial(tqdm, disable=not progress)
    with tempfile.TemporaryDirectory(prefix="yoho-merge-") as spill, runner(workers, scheduler) as run:
        jobs = [(weights, cfg, c, seed + k, f"scan {k}", str(Path(spill) / str(k)), run.parallel)
                for k, c in enumerate(clouds)]
        prepared = run.map(_extract_task, bar(jobs, desc="features", unit=" scans"))
        feats = [f for f, _ in prepared]
        icp_clouds = [c for _, c in prepared]
        candidates = candidate_pairs([f["descriptors"] for f in feats], top_k)
        refs = [run.share(load_spilled(f) if scheduler else f) for f in feats]
        icp_refs = [run.share(c) for c in icp_clouds]
        pair_jobs = [(weights, cfg, method, refine, refs[a], refs[b], icp_refs[a], icp_refs[b], a, b, seed)
                     for a, b in candidates]
        pairs = run.map(_pair_task, bar(pair_jobs, desc="pairs", unit=" pairs"))
        return _place(clouds, pairs, cfg, solver, seed)


_NETWORKS: dict = {}


def _networks(weights: str | None) -> YohoNetworks:
    """The networks of ``weights``, loaded once per process (per file version)."""
    key = (weights, Path(weights).stat().st_mtime_ns if weights else None)
    if key not in _NETWORKS:
        _NETWORKS[key] = YohoNetworks.load(weights)
    return _NETWORKS[key]


def _extract_task(weights, cfg: YohoConfig, cloud: NDArray, seed: int, name: str, spill_stem: str,
                  by_path: bool) -> tuple[dict, IcpCloud]:
    """Features of one scan, its group features spilled to ``spill_stem`` (referenced by path
    when ``by_path``, for other processes), and the scan prepared for ICP."""
    feats = YohoExtractor(_networks(weights), cfg).extract(cloud, seed, name)
    return spill_arrays(feats, Path(spill_stem), by_path), prepare_icp_cloud(cloud, cfg.voxel_size)


def _pair_task(weights, cfg: YohoConfig, method: str, refine: str, fa: dict, fb: dict, ca, cb,
               a: int, b: int, seed: int) -> PairRecord:
    """Register scan b onto scan a (``T_a_b``) and assess it."""
    fa, fb = open_spilled(fa), open_spilled(fb)
    corr = mutual_nearest_neighbours(fb["descriptors"], fa["descriptors"])
    res, _ = estimate(_networks(weights), fb, fa, corr, method, cfg.inlier_threshold, cfg.iters, seed,
                      overlap_verifier(fb, fa, cfg))
    T, fitness, rmse = final_alignment(cb, ca, res.T_target_source, refine)
    verdict = assess(res.num_inliers, len(corr), fitness, rmse, cfg.voxel_size, min_inliers=cfg.min_inliers)
    return PairRecord(a, b, T, res.num_inliers, res.num_inliers / max(1, len(corr)), fitness,
                      verdict.confidence, verdict.confident)


def _place(clouds, pairs: list[PairRecord], cfg: YohoConfig, solver: str, seed: int) -> MergeResult:
    voxel_size = cfg.voxel_size
    accepted = [k for k, p in enumerate(pairs) if p.accepted]
    edges = [Edge(pairs[k].a, pairs[k].b, pairs[k].T_a_b, pairs[k].confidence) for k in accepted]
    n = len(clouds)
    graph = _solver(solver)(n, edges, prune_threshold=PRUNE_VOXELS * voxel_size,
                            length_scale=LENGTH_SCALE_VOXELS * voxel_size, seed=seed) if edges else None
    poses = list(graph.T_world_scan) if graph else [np.eye(4)] + [None] * (n - 1)
    unplaced = {}
    if graph:
        for k, why in _contested(n, edges, graph.inlier_edges, graph.rejected_edges).items():
            poses[k], unplaced[k] = None, why
        for k, why in _weak_bridges(n, edges, graph.inlier_edges, unplaced).items():
            poses[k], unplaced[k] = None, why
    for k in range(1, n):
        if poses[k] is not None or k in unplaced:
            continue
        own = [p for p in pairs if k in (p.a, p.b)]
        if not any(p.accepted for p in own):
            best = max(own, key=lambda p: p.confidence, default=None)
            unplaced[k] = ("no confident registration with any other scan" + (
                f" (best: confidence {best.confidence:.2f}, {best.num_inliers} inliers)" if best else ""))
        else:
            unplaced[k] = "its registrations do not connect it to scan 0 consistently (rejected by the pose graph)"
    placed = [apply_transform(poses[k], c) for k, c in enumerate(clouds) if poses[k] is not None]
    merged = voxel_downsample(np.concatenate(placed), voxel_size)
    used = [accepted[k] for k in graph.inlier_edges] if graph else []
    rejected = [accepted[k] for k in graph.rejected_edges] if graph else []
    return MergeResult(poses, unplaced, merged, pairs, used, rejected)
