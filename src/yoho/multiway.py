"""Merge many scans into one scene: descriptors once per scan, candidate pairs, pairwise YOHO
registration with ICP, and a multiview pose graph (:func:`yoho.posegraph.solve_multiview`) that
uses every registration, weighted by its confidence, and rejects wrong ones by cycle consistency.

Candidate pairs are all pairs for up to ``ALL_PAIRS_UP_TO`` scans; for larger sets each scan is
paired with its ``top_k`` most similar scans by a global descriptor (the mean of its local
descriptors), so the number of registrations grows about linearly with the number of scans,
and every scan the first solve leaves outside the scene gets ``retry_k`` more candidates before
a second solve.
The largest consistent component is the scene, in the frame of its first scan; other
components are listed in their own frames, and every scan left out has a reason.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from yoho.confidence import merge_model
from yoho.errors import DegenerateScanError, InputError
from yoho.geometry import apply_transform, invert_transform
from yoho.icp import IcpCloud, best_turned, check_refine, prepare_icp_cloud
from yoho.icp import turned_fit as measure_turned_fit
from yoho.io import validate_points
from yoho.matching import check_matching
from yoho.nn import YohoNetworks
from yoho.parallel import load_spilled, open_spilled, runner, spill_arrays
from yoho.pipeline import (METHODS, REFERENCE_VOXEL, YohoConfig, YohoExtractor, estimate_matched, judge,
                           overlap_verifier, resolve_second, resolve_voxel_size)
from yoho.pointops import from_local_origins, local_origin, voxel_downsample
from yoho.posegraph import (SOLVERS, Conflict, Edge, GroupTurn, PoseGraphResult, gross_contradictions,
                            reindex_join, solve_multiview)
from yoho.visibility import MARGIN_VOXELS, RangeImage, free_space_conflict, sensor_is_plausible

ALL_PAIRS_UP_TO = 40  # scans; beyond, top-k retrieval by global descriptor
AGREE_VOXELS = 8.0  # pose-graph residual within which an edge agrees (0.2 m at 0.025)
LENGTH_SCALE_VOXELS = 40.0  # a radian of rotation error counts as this many voxels (1 m at 0.025)
MIN_EDGE_INLIERS = 3  # a registration with fewer inliers is no estimate and enters no graph
MIN_EDGE_WEIGHT = 1e-3  # confidences are floored here as edge weights
FREE_SPACE_VOXELS = 2.0  # the scans are downsampled to this many voxels for the free-space test
JOIN_MIN_SCANS = 2  # a further component of at least this many scans is joined to the scene as a whole
JOIN_NEIGHBOURS = 3  # scans of the scene (and of a component) merged into one cloud for a join
JOIN_MAX_KEYPOINTS = 20_000  # keypoints of a merged cloud: the scans' own count per scan, up to this
MERGE_REFIT_TOP = 10
"""The merge's registrations keep the hypothesis selection of 2026-12-23: 10 refits, scored by
inliers x overlap without the free-space factor (:meth:`yoho.ransac.OverlapVerifier.score`),
which pairwise registration has used since 2026-12-24. Merged with that one (50 refits, the
free-space score; branch ``merge-free-space-selection``), procedural rooms 0-7 placed 41 scans
wrong against 26 (benchmarks/RESULTS.md), so the merge keeps this one."""
AMBIGUOUS_TURNED_FIT = 0.9
"""A registration whose best turned placement (``PairRecord.turned_fit``) fits over this
fraction of its own fit is ambiguous and vouches for no join (``yoho.posegraph.Edge``). The
turned fit is measured only on request (:func:`merge_scans` ``turned_fit``)."""
GROUP_TURN_VOXELS = 2.0
"""The group turn test (:func:`group_turn_test`) merges each group's scans at this many voxels."""
GROUP_TURN_MIN_SCANS = 2
"""By default the group turn test measures the joins of two groups of at least this many scans
each (:func:`group_turn_test`)."""
JOIN_MIN_CONFIDENCE = 0.5
"""A join (:func:`join_components`) enters the graph when at least this confident (more likely
right than wrong). A doubtful join adds little for a placement, and its mistakes are not
independent of the rest: in a nearly symmetric room the merged clouds fit turned better than
two scans do (mit_lab: the joins of 0.14-0.30 were the room turned 170-177 degrees, and as
support of that turned alternative they kept a scan out of the scene)."""


def check_solver(name: str) -> None:
    """A one-line error for an unknown solver, or Open3D's without Open3D, before any work."""
    if name not in SOLVERS:
        raise InputError(f"unknown pose-graph solver '{name}'; choose from {', '.join(SOLVERS)}")
    if name == "open3d":
        try:
            import open3d  # noqa: F401
        except ImportError:
            raise InputError("the open3d solver needs Open3D: pip install 'yoho[baselines]'") from None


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
    confident: bool  # confidence >= the confidence threshold
    icp_rmse: float | None = None
    evidence: dict = field(default_factory=dict)  # yoho.confidence.Evidence as a dict
    round: int = 0  # 0: a first candidate; 1: registered for a scan the first solve left out;
    # 2: a further component or an unplaced scan registered onto scans of the scene (join_components)
    turned_fit: float | None = None  # the best turned placement's fit over this one's; None: not measured

    def to_dict(self) -> dict:
        return {"a": self.a, "b": self.b, "T_a_b": self.T_a_b.tolist(), "num_inliers": self.num_inliers,
                "inlier_ratio": self.inlier_ratio, "icp_fitness": self.icp_fitness, "icp_rmse": self.icp_rmse,
                "confidence": self.confidence, "confident": self.confident, "evidence": self.evidence,
                "round": self.round, "turned_fit": self.turned_fit}

    @classmethod
    def from_dict(cls, d: dict) -> "PairRecord":
        return cls(d["a"], d["b"], np.array(d["T_a_b"], dtype=np.float64), d["num_inliers"], d["inlier_ratio"],
                   d["icp_fitness"], d["confidence"], d["confident"], d.get("icp_rmse"), d.get("evidence", {}),
                   d.get("round", 0), d.get("turned_fit"))


@dataclass
class MergeResult:
    """The scene: the largest consistent component, in the frame of its first scan (the world).

    Attributes:
        T_world_scan: per scan, (4, 4) for the scans of the scene, else None.
        component: per scan, 0 for the scene, 1, 2, ... for further components (placed relative
            to each other, in the frame of their own first scan), None when unplaced.
        T_component_scan: per scan, its pose in its component's frame (None when unplaced).
        anchors: per component, its first scan (the world of the scene is ``anchors[0]``).
        support: per scan, how many registrations agree with its placement.
        weak: per scan, placed on a single registration that no loop checks.
        uncertainty: per placed scan, (RMS rotation residual in degrees, RMS translation
            residual in data units) of its agreeing registrations, else None.
        unplaced: scan index -> the reason it is in no component.
        points: (M, 3) union of the scene's scans, voxel-downsampled.
        pairs: every candidate registration; ``edges_used`` / ``edges_rejected`` index it.
        joins: every join of two clusters the solve made, in order, with its evidence
            (:func:`yoho.posegraph.join_record`; its ``edge`` and ``agreeing_edges`` index
            ``pairs``).
        undone: the joins the solve undid because a verified registration contradicted them
            (:func:`yoho.posegraph.solve_multiview`), with that registration.
        contradicted: the confident registrations (indices into ``pairs``, the most confident
            first) that the solved placement of their two scans grossly contradicts
            (:func:`yoho.posegraph.gross_contradictions`): each is wrong, or one of its scans is
            placed wrong. The solve undid what a loop verified; these it could not decide.
        refused: for every two groups of scans the solve left apart, the strongest join between
            them it refused, as ``joins`` records with the ``reason``
            (:func:`yoho.posegraph.grow_clusters`).
    """

    T_world_scan: list[NDArray[np.float64] | None]
    component: list[int | None]
    T_component_scan: list[NDArray[np.float64] | None]
    anchors: list[int]
    support: list[int]
    weak: list[bool]
    uncertainty: list[tuple[float, float] | None]
    unplaced: dict[int, str]
    points: NDArray[np.float64]
    pairs: list[PairRecord] = field(default_factory=list)
    edges_used: list[int] = field(default_factory=list)
    edges_rejected: list[int] = field(default_factory=list)
    joins: list[dict] = field(default_factory=list)
    undone: list[dict] = field(default_factory=list)
    contradicted: list[int] = field(default_factory=list)
    refused: list[dict] = field(default_factory=list)

    @property
    def connected(self) -> list[bool]:
        """Per scan, whether it is placed in the scene (component 0)."""
        return [c == 0 for c in self.component]

    def not_in_scene(self) -> dict[int, str]:
        """Every scan outside the scene -> why: its reason, or the further component it is in
        and why the strongest join of it to the scene was refused (:attr:`refused`)."""
        out = dict(self.unplaced)
        for k, c in enumerate(self.component):
            if c is not None and c > 0:
                refusal = self.refusal_between(c, 0)
                why = (f"the strongest join of it to the scene was refused: {refusal['reason']}" if refusal else
                       "no confident registration proposes a join of it to the scene")
                out[k] = f"placed in further component {c} (with scan {self.anchors[c]} as its frame): {why}"
        return dict(sorted(out.items()))

    def refusal_between(self, c: int, d: int) -> dict | None:
        """The strongest refused join (:attr:`refused`) between a group of scans now in
        component ``c`` and one now in component ``d`` (by its strongest agreeing confidence,
        then its evidence), or None."""
        def side(scans: list[int]) -> set:
            return {self.component[k] for k in scans} - {None}

        found = [r for r in self.refused if (c in side(r["cluster_a"]) and d in side(r["cluster_b"]))
                 or (d in side(r["cluster_a"]) and c in side(r["cluster_b"]))]
        return max(found, key=lambda r: (r["strongest"], r["held"]), default=None)


def similarity(descriptors: list[NDArray]) -> NDArray[np.float64]:
    """(N, N) cosine similarity of the scans' global descriptors (the mean of the unit local
    descriptors, re-normalised); -inf on the diagonal and for a scan without descriptors (0, D)."""
    g = np.stack([d.mean(axis=0) if len(d) else np.zeros(d.shape[1]) for d in descriptors])
    g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    sim = g @ g.T
    empty = [k for k, d in enumerate(descriptors) if not len(d)]
    sim[empty, :] = sim[:, empty] = -np.inf
    np.fill_diagonal(sim, -np.inf)
    return sim


def candidate_pairs(descriptors: list[NDArray], top_k: int = 10,
                    all_pairs_up_to: int = ALL_PAIRS_UP_TO) -> list[tuple[int, int]]:
    """(a, b) pairs with a < b to register: all of them for up to ``all_pairs_up_to`` scans,
    else each scan with its ``top_k`` nearest scans by :func:`similarity`. A scan without
    descriptors ((0, D): its features could not be computed) is in no pair."""
    n = len(descriptors)
    if n <= all_pairs_up_to:
        usable = [k for k, d in enumerate(descriptors) if len(d)]
        return [(a, b) for i, a in enumerate(usable) for b in usable[i + 1:]]
    sim = similarity(descriptors)
    out = set()
    for a in range(n):
        for b in np.argsort(-sim[a], kind="stable")[:top_k]:
            if np.isfinite(sim[a, b]):
                out.add((min(a, int(b)), max(a, int(b))))
    return sorted(out)


def retry_pairs(descriptors: list[NDArray], outside: list[int], done: set[tuple[int, int]], top_k: int,
                retry_k: int) -> list[tuple[int, int]]:
    """More pairs for the scans ``outside`` the scene after a first solve: each with its next
    ``retry_k`` most similar scans after the first ``top_k`` (pairs in ``done`` skipped)."""
    sim = similarity(descriptors)
    out = set()
    for a in outside:
        for b in np.argsort(-sim[a], kind="stable")[top_k:top_k + retry_k]:
            pair = (min(a, int(b)), max(a, int(b)))
            if pair not in done and np.isfinite(sim[a, b]):
                out.add(pair)
    return sorted(out)


def check_merge_method(method: str) -> None:
    """InputError unless ``method`` is one of yoho's own (``yoho.pipeline.METHODS``): the pose
    graph is weighted by yoho's calibrated confidence, which the peers do not have."""
    if method not in METHODS:
        raise InputError(f"merge takes {', '.join(METHODS)}: its pose graph is weighted by yoho's calibrated "
                         f"confidence, which '{method}' does not have (compare peers pairwise: yoho register, "
                         "yoho benchmark)")


def merge_scans(clouds: list[NDArray], method: str = "yoho-o", voxel_size: float | str = REFERENCE_VOXEL,
                iters: int | None = None, seed: int = 0, weights: str | None = None,
                min_inliers: int = 10, refine: str = "icp", solver: str = "irls", free_space: bool = True,
                top_k: int = 10, retry_k: int = 10, join: bool = True, progress: bool = False,
                workers: int = 1, scheduler: str | None = None, matching: str = "mutual",
                turned_fit: bool = False, second_look: bool = False,
                second_weights: str | None = None, group_turn_min_scans: int = 0) -> MergeResult:
    """Register scans into one scene (the frame of its first scan).

    Args:
        clouds: (N_k, 3) arrays in the same units.
        method: one of ``yoho.pipeline.METHODS`` (yoho-o, yoho-c, yoho-ransac).
        iters: RANSAC hypotheses per pair (None: 1000).
        refine: "icp" refines every pairwise estimate (:mod:`yoho.icp`).
        solver: "irls" or "open3d" (:func:`yoho.posegraph.solve_multiview`).
        free_space: refuse joins that put surface into a scan's free space (each scan's sensor at
            its frame's origin; :func:`place_scans`).
        top_k: candidates per scan beyond ``ALL_PAIRS_UP_TO`` scans.
        retry_k: beyond ``ALL_PAIRS_UP_TO`` scans, every scan the first solve leaves outside
            the scene is registered with its next ``retry_k`` most similar scans too, and the
            graph is solved again with all registrations (0: one round).
        join: register every further component of ``JOIN_MIN_SCANS`` or more scans and every
            unplaced scan, as one cloud, onto the scene scans it overlaps, merged, and solve
            again with those registrations (:func:`join_components`).
        progress: show progress bars (features, pairs).
        workers, scheduler: run feature extraction and the pairwise registrations on local
            processes or on a Dask cluster (:mod:`yoho.parallel`); the result is the same.
        matching: the pairwise registrations' correspondences (:data:`yoho.matching.MATCHINGS`),
            each judged by its own confidence model. The merge's rules were measured with
            "mutual" (the default, the only one the command line offers); "union" is for
            benchmarks.
        turned_fit: measure every confident registration's turned fit, so that one that fits
            about as well turned vouches for no join (:data:`AMBIGUOUS_TURNED_FIT`; issue 41's
            rule under measurement, not yet the merge's: ``benchmarks/multiview.py --turned-fit``).
        second_look: a registration that is not confident is judged again at up to
            ``yoho.pipeline.RETRY_ALTERNATIVES`` refits far from it, the most confident kept, as
            ``register`` does. Measured on 2026-12-25 (``benchmarks/multiview.py --second-look``):
            fewer scans placed on the development scenes (0.77 -> 0.69), so not the merge's.
        second_weights: a second network describes every scan's keypoints too, and each pair's
            RANSAC gets both networks' matches (:func:`yoho.pipeline.estimate_matched`; yoho-o,
            mutual matching; "shipped": :data:`yoho.nn.SECOND_WEIGHTS`). For benchmarks: the
            merge's rules were not measured with it.
        group_turn_min_scans: from 1, refuse every join of a group of two or more scans with
            a group of this many or more whose merged clouds fit about as well turned
            (:func:`group_turn_test`; ``benchmarks/multiview.py --group-turned-fit N``); 0: no
            such test. Measured on 2026-12-25 and not the merge's: it leaves the procedural
            rooms' wrong placements as they were (benchmarks/RESULTS.md).
    Returns:
        A :class:`MergeResult`: the largest consistent component as the scene, further
        components, and the reason for every scan left out.
    """
    check_merge_method(method)
    check_refine(refine)
    check_solver(solver)
    check_matching(matching)
    clouds = [validate_points(c, f"scan {k}") for k, c in enumerate(clouds)]  # every scan, before any work
    voxel_size = resolve_voxel_size(voxel_size, clouds)
    cfg = YohoConfig(voxel_size=voxel_size, iters=1000 if iters is None else iters, min_inliers=min_inliers,
                     matching=matching)
    YohoNetworks.load(weights)  # a missing weights file fails here, before any work
    second_weights = resolve_second(second_weights, method, matching)
    if second_weights is not None:
        YohoNetworks.load(second_weights)
    networks = (weights, second_weights)  # what the tasks load (:func:`_extractor`)
    bar = functools.partial(tqdm, disable=not progress)
    with tempfile.TemporaryDirectory(prefix="yoho-merge-") as spill, runner(workers, scheduler) as run:
        jobs = [(networks, cfg, c, seed + k, f"scan {k}", str(Path(spill) / str(k)), run.parallel)
                for k, c in enumerate(clouds)]
        prepared = run.map(_extract_or_skip, bar(jobs, desc="features", unit=" scans"))
        # a scan with too little geometry to describe is left out, with the reason, not the merge
        skipped = {k: why for k, (f, _, why) in enumerate(prepared) if f is None}
        if len(skipped) > len(clouds) - 2:
            raise InputError(f"fewer than two scans can be described: {'; '.join(skipped.values())}")
        feats = [f for f, _, _ in prepared]
        icp_clouds = [c for _, c, _ in prepared]
        origins = [o for _, _, o in prepared]
        dim = next(f["descriptors"].shape[1] for f in feats if f is not None)
        descriptors = [np.zeros((0, dim)) if f is None else f["descriptors"] for f in feats]
        candidates = candidate_pairs(descriptors, top_k)
        refs = [None if f is None else run.share(load_spilled(f) if scheduler else f) for f in feats]
        icp_refs = [None if c is None else run.share(c) for c in icp_clouds]
        def register(todo):
            jobs = [(networks, cfg, method, refine, refs[a], refs[b], icp_refs[a], icp_refs[b], a, b, seed,
                     origins[a], origins[b], True, turned_fit, second_look) for a, b in todo]
            return run.map(_pair_task, bar(jobs, desc="pairs", unit=" pairs"))

        pairs = register(candidates)
        result = place_scans(clouds, pairs, voxel_size, solver, free_space, group_turn_min_scans=group_turn_min_scans)
        outside = [k for k, c in enumerate(result.component) if c != 0]
        if retry_k > 0 and outside and len(clouds) > ALL_PAIRS_UP_TO:
            more = retry_pairs(descriptors, outside, set(candidates), top_k, retry_k)
            if more:
                retried = register(more)
                for p in retried:
                    p.round = 1
                pairs = pairs + retried
                result = place_scans(clouds, pairs, voxel_size, solver, free_space,
                                     group_turn_min_scans=group_turn_min_scans)
        if join:
            result = join_components(clouds, pairs, result, cfg, method, weights, refine, seed, solver,
                                     free_space, run, turned_fit, second_look, second_weights, group_turn_min_scans)
        result.unplaced.update({k: f"not registered: {why}" for k, why in skipped.items()})
        return result


def component_cloud(clouds: list[NDArray], result: MergeResult, scans: list[int], voxel_size: float
                    ) -> NDArray[np.float64]:
    """The ``scans`` of one component of ``result``, in the frame of its first scan, as one
    cloud (M, 3), voxel-downsampled at ``voxel_size``."""
    return voxel_downsample(np.concatenate([apply_transform(result.T_component_scan[k], clouds[k]) for k in scans]),
                            voxel_size)


def join_neighbours(pairs: list[PairRecord], part: list[int], scene: list[int], count: int = JOIN_NEIGHBOURS
                    ) -> list[int]:
    """The ``count`` scans of ``scene`` that overlap the scans ``part`` most, by the inliers of
    their best registration with any of them (most first; none registered: none)."""
    best: dict[int, int] = {}
    members, placed = set(part), set(scene)
    for p in pairs:
        for x, y in ((p.a, p.b), (p.b, p.a)):
            if x in members and y in placed:
                best[y] = max(best.get(y, 0), p.num_inliers)
    return sorted(best, key=lambda k: (-best[k], k))[:count]


def join_components(clouds: list[NDArray], pairs: list[PairRecord], result: MergeResult, cfg: YohoConfig,
                    method: str, weights: str | None, refine: str, seed: int, solver: str = "irls",
                    free_space: bool = True, run=None, turned_fit: bool = False,
                    second_look: bool = False, second_weights: str | None = None,
                    group_turn_min_scans: int = 0) -> MergeResult:
    """Register what the solve left outside the scene onto the part of the scene it overlaps,
    as one cloud each: every further component of ``JOIN_MIN_SCANS`` or more scans and every
    unplaced scan, onto its ``JOIN_NEIGHBOURS`` scene scans that its registrations found most
    inliers with (:func:`join_neighbours`), merged in the scene's frame. Of a component, its
    ``JOIN_NEIGHBOURS`` scans that overlap those most are merged, in the component's frame.
    Each cloud has the scans' keypoint count per scan (up to ``JOIN_MAX_KEYPOINTS``), so
    keypoints are as dense as in a scan. The pose graph is then solved again over ``pairs`` and
    these registrations (``round`` 2, from the scene's first scan to the component's first
    scan or the unplaced scan).

    A component is what a consistent group of scans agrees on, but the registrations between
    two groups can all be wrong (little overlap between any two of their scans, or a symmetric
    room taken turned) while the clouds of several scans on each side overlap well. A join is
    evidence like any registration: weighted by its confidence, checked by the free-space test
    over every scan pair, and outweighed by a better-supported other placement
    (:func:`yoho.posegraph.grow_clusters`).

    Returns ``result`` unchanged when nothing outside the scene has a registration with it, else
    the new solve, whose ``pairs`` end with the joins (those below ``JOIN_MIN_CONFIDENCE`` kept
    out of the graph: :func:`place_scans`). ``turned_fit``, ``second_look``, ``second_weights``,
    ``group_turn_min_scans``: as :func:`merge_scans`.
    """
    if not result.anchors:
        return result
    scene = [k for k, c in enumerate(result.component) if c == 0]
    outside = [[k for k, kc in enumerate(result.component) if kc == c] for c in range(1, len(result.anchors))]
    outside = [part for part in outside if len(part) >= JOIN_MIN_SCANS]
    outside += [[k] for k, c in enumerate(result.component) if c is None]
    todo = [(join_neighbours(pairs, near, part), near) for part in outside
            if (near := join_neighbours(pairs, part, scene))]  # (its scans that overlap them most, those)
    if not todo:
        return result
    networks = (weights, second_weights)  # what the tasks load (:func:`_extractor`)
    # per join, the scene's cloud (in the frame of the scene's first scan) and the part's (in the
    # frame of its component's first scan, or the unplaced scan's own); T_a_b maps one into the
    # other. Each set of scans is extracted once (several scans can share their neighbours).
    sets: dict[tuple[int, ...], int] = {}  # each set of scans -> its place in the extraction
    index = [tuple(sets.setdefault(scans, len(sets)) for scans in (tuple(sorted(near)), tuple(sorted(part))))
             for part, near in todo]  # per join, (the scene's cloud, the part's cloud)
    frames = [part[0] if result.component[part[0]] is None else result.anchors[result.component[part[0]]]
              for part, _ in todo]
    with contextlib.ExitStack() as stack:
        if run is None:
            run = stack.enter_context(runner(1, None))
        spill = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="yoho-join-")))
        prepared = run.map(_extract_task, [
            (networks, dataclasses.replace(cfg, num_keypoints=min(cfg.num_keypoints * len(scans), JOIN_MAX_KEYPOINTS)),
             clouds[scans[0]] if result.component[scans[0]] is None else component_cloud(
                 clouds, result, list(scans), cfg.voxel_size), seed, f"join cloud {n}", str(spill / str(n)),
             run.parallel) for n, scans in enumerate(sets)])
        feats = [run.share(load_spilled(f) if run.scheduler else f) for f, _, _ in prepared]
        icp = [run.share(c) for _, c, _ in prepared]
        origins = [o for _, _, o in prepared]
        joins = run.map(_pair_task, [(networks, cfg, method, refine, feats[t], feats[q], icp[t], icp[q],
                                      result.anchors[0], b, seed, origins[t], origins[q], False, turned_fit,
                                      second_look)
                                     for (t, q), b in zip(index, frames)])
    for p in joins:
        p.round = 2
    return place_scans(clouds, pairs + joins, cfg.voxel_size, solver, free_space,
                       group_turn_min_scans=group_turn_min_scans)


_NETWORKS: dict = {}


def _networks(weights: str | None) -> YohoNetworks:
    """The networks of ``weights``, loaded once per process (per file version)."""
    key = (weights, Path(weights).stat().st_mtime_ns if weights else None)
    if key not in _NETWORKS:
        _NETWORKS[key] = YohoNetworks.load(weights)
    return _NETWORKS[key]


def _extractor(weights: tuple[str | None, str | None], cfg: YohoConfig) -> YohoExtractor:
    """The extractor of the (first, second or None) ``weights``, their networks loaded once per process."""
    first, second = weights
    return YohoExtractor(_networks(first), cfg, None if second is None else _networks(second))


def _extract_task(weights, cfg: YohoConfig, cloud: NDArray, seed: int, name: str, spill_stem: str,
                  by_path: bool) -> tuple[dict, IcpCloud, NDArray]:
    """Features of one scan, its group features spilled to ``spill_stem`` (referenced by path
    when ``by_path``, for other processes), and the scan prepared for ICP, both computed with
    the scan moved to its local origin (:func:`yoho.pointops.local_origin`), and that origin.
    ``cloud`` is validated (:func:`merge_scans`)."""
    pts = np.asarray(cloud, dtype=np.float64)
    origin = local_origin(pts, cfg.voxel_size)
    pts = pts - origin
    feats = _extractor(weights, cfg).extract(pts, seed, name)
    return spill_arrays(feats, Path(spill_stem), by_path), prepare_icp_cloud(pts, cfg.voxel_size), origin


def _extract_or_skip(*job) -> tuple[dict | None, IcpCloud | None, NDArray | str]:
    """:func:`_extract_task`, or (None, None, the reason) for a scan with too little geometry to
    describe (:class:`yoho.errors.DegenerateScanError`)."""
    try:
        return _extract_task(*job)
    except DegenerateScanError as exc:
        return None, None, str(exc)


def _pair_task(weights, cfg: YohoConfig, method: str, refine: str, fa: dict, fb: dict, ca, cb,
               a: int, b: int, seed: int, origin_a: NDArray, origin_b: NDArray, sensed: bool = True,
               measure_turned: bool = False, second_look: bool = False) -> PairRecord:
    """Register scan b onto scan a (``T_a_b``, between the scans' own frames, computed between
    their local origins) and assess it. ``sensed``: each cloud was taken from the origin of its
    frame (a scan, not a component's merged cloud), which the free-space evidence needs. With
    ``measure_turned``, a confident registration's ``turned_fit`` is measured
    (:func:`yoho.icp.turned_fit`). ``second_look``: as :func:`merge_scans`."""
    fa, fb = open_spilled(fa), open_spilled(fb)
    extractor = _extractor(weights, cfg)
    nets = extractor.networks
    verify = overlap_verifier(fb, fa, cfg)  # no free-space score: see MERGE_REFIT_TOP
    res, _, corr = estimate_matched(extractor, fb, fa, method, seed, verify, MERGE_REFIT_TOP)
    # the confidence model of this selection (the merge has not been measured with register's);
    # alternatives judged only with the second look
    judged = judge(nets, fb, fa, corr, res, verify, cb, ca, refine, cfg, (-origin_b, -origin_a) if sensed else None,
                   alternatives=None if second_look else 0, model=merge_model(cfg.matching))
    T, verdict = judged.T_target_source, judged.verdict
    # only a confident registration can vouch for a join: does it fit about as well turned?
    turned = measure_turned_fit(cb, ca, T) if measure_turned and verdict.confident else None
    T = from_local_origins(T, origin_b, origin_a)
    kept = judged.result  # RANSAC's pick, or the alternative the second look kept
    return PairRecord(a, b, T, kept.num_inliers, kept.num_inliers / max(1, len(corr)), judged.fitness,
                      verdict.confidence, verdict.confident, judged.rmse, judged.evidence.to_dict(), turned_fit=turned)


def free_space_test(clouds: list[NDArray], voxel_size: float) -> Conflict:
    """The free-space test of scan pairs (:mod:`yoho.visibility`; each scan's sensor at the
    origin of its frame): (a, b, T_a_b) -> (points of either scan in the other's claimed cells,
    those in its free space), on the scans downsampled to ``FREE_SPACE_VOXELS`` voxels. Pairs
    whose bounding spheres do not meet, or with a scan whose frame origin is far from it
    (:func:`yoho.visibility.sensor_is_plausible`: a georeferenced cloud), claim nothing: (0, 0)."""
    points = [voxel_downsample(c, FREE_SPACE_VOXELS * voxel_size) for c in clouds]
    images = [RangeImage.of_scan(p) for p in points]
    centres = [p.mean(axis=0) if len(p) else np.zeros(3) for p in points]
    radii = [float(np.linalg.norm(p - c, axis=1).max()) if len(p) else 0.0 for p, c in zip(points, centres)]
    sensed = [sensor_is_plausible(p, np.zeros(3)) for p in points]
    margin = MARGIN_VOXELS * voxel_size

    def test(a: int, b: int, T_a_b: NDArray) -> tuple[int, int]:
        if not (sensed[a] and sensed[b]) or np.linalg.norm(
                centres[a] - apply_transform(T_a_b, centres[b][None])[0]) > radii[a] + radii[b]:
            return 0, 0
        return free_space_conflict(images[a], points[a], images[b], points[b], T_a_b, margin)

    return test


def group_turn_test(clouds: list[NDArray], voxel_size: float, min_scans: int = GROUP_TURN_MIN_SCANS
                    ) -> GroupTurn:
    """The symmetric alternative of a whole group (:data:`yoho.posegraph.GroupTurn`): when a
    cluster of at least ``min_scans`` scans joins one of at least ``max(2, min_scans)`` (one
    scan on another is the pairwise rule, ``PairRecord.turned_fit``), the scans of each are merged in
    its cluster's frame (at ``GROUP_TURN_VOXELS`` voxels), and the smaller cloud is turned on
    the larger (:func:`yoho.icp.best_turned`: nine turned starts, each refined by ICP): (the
    best turned fit over the join's, that placement of B's frame in A's). A room that looks
    alike turned fits turned about as well as the join. So can a small group on a large one in
    a real room (home_at and mit_lab, 2026-12-25: right joins of two scans to a dozen at
    0.99-1.21), which is why :func:`yoho.posegraph.grow_clusters` also asks the free-space test
    of the turned placement. Each (clusters, placement) is measured once (placements within
    about a degree and a voxel are one)."""
    grid = GROUP_TURN_VOXELS * voxel_size
    points = [voxel_downsample(np.asarray(c, dtype=np.float64), grid) for c in clouds]
    measured: dict[tuple, tuple | None] = {}

    def test(A: list[int], B: list[int], pose: list[NDArray], T_AB: NDArray) -> tuple | None:
        if min(len(A), len(B)) < min_scans or max(len(A), len(B)) < 2:
            return None
        key = (tuple(sorted(A)), tuple(sorted(B)), tuple(np.round(T_AB[:3, :3], 2).ravel()),
               tuple(np.round(T_AB[:3, 3] / grid).astype(int)))
        if key not in measured:
            merged = [prepare_icp_cloud(voxel_downsample(np.concatenate([apply_transform(pose[m], points[m])
                                                                         for m in part]), grid), grid)
                      for part in (A, B)]
            if len(merged[1].points[-1]) <= len(merged[0].points[-1]):  # the smaller cloud turned
                measured[key] = best_turned(merged[1], merged[0], T_AB)
            else:  # A turned on B: B's frame in A's is the inverse of A's placement in B's
                turned = best_turned(merged[0], merged[1], invert_transform(T_AB))
                measured[key] = None if turned is None else (
                    turned[0], None if turned[1] is None else invert_transform(turned[1]))
        return measured[key]

    return test


def place_scans(clouds: list[NDArray], pairs: list[PairRecord], voxel_size: float,
                solver: str = "irls", free_space: bool = True,
                ambiguous_turned_fit: float = AMBIGUOUS_TURNED_FIT, contested: bool = True,
                group_turn_min_scans: int = 0) -> MergeResult:
    """Solve the multiview pose graph of registered ``pairs`` and merge the scene's scans.

    Every registration with at least ``MIN_EDGE_INLIERS`` inliers is an edge (a join of
    :func:`join_components` only from ``JOIN_MIN_CONFIDENCE``), weighted by its confidence;
    lengths of the solve scale with ``voxel_size`` (``AGREE_VOXELS``, ``LENGTH_SCALE_VOXELS``).
    With ``free_space`` (each scan's sensor at its frame's origin), no join of the solve may put
    one scan's surface into the space another scan's sensor saw through
    (:func:`free_space_test`, :func:`yoho.posegraph.grow_clusters`). A registration whose
    ``turned_fit`` is over ``ambiguous_turned_fit`` vouches for no join. ``contested``: leave
    out every scan another group of scans claims (:func:`yoho.posegraph.claimed_elsewhere`)
    and every group of three or more apart from the scene that no confident loop checks
    (False: the merge before 2026-12-24). ``group_turn_min_scans``: from 1, refuse every join
    of two groups whose merged clouds fit about as well turned (:func:`group_turn_test` with
    that ``min_scans``; measured, not the merge's: :func:`merge_scans`)."""
    check_solver(solver)
    n = len(clouds)
    usable = [k for k, p in enumerate(pairs) if p.num_inliers >= MIN_EDGE_INLIERS
              and (p.round < 2 or p.confidence >= JOIN_MIN_CONFIDENCE)]
    edges = [Edge(pairs[k].a, pairs[k].b, pairs[k].T_a_b, max(pairs[k].confidence, MIN_EDGE_WEIGHT),
                  pairs[k].turned_fit is not None and pairs[k].turned_fit > ambiguous_turned_fit)
             for k in usable]
    test = free_space_test(clouds, voxel_size) if free_space else None
    graph: PoseGraphResult = solve_multiview(n, edges, AGREE_VOXELS * voxel_size,
                                             LENGTH_SCALE_VOXELS * voxel_size, solver, conflict=test,
                                             contested=contested,
                                             group_turn=group_turn_test(clouds, voxel_size, group_turn_min_scans)
                                             if group_turn_min_scans > 0 else None)
    unplaced = dict(graph.reasons)
    for k in unplaced:
        own = [p for p in pairs if k in (p.a, p.b)]
        if own and not any(p.num_inliers >= MIN_EDGE_INLIERS for p in own):
            best = max(own, key=lambda p: p.num_inliers)
            unplaced[k] = f"no registration with any other scan found an estimate (best: {best.num_inliers} inliers)"
    world = graph.T_world_scan
    placed = [apply_transform(world[k], c) for k, c in enumerate(clouds) if world[k] is not None]
    merged = voxel_downsample(np.concatenate(placed), voxel_size) if placed else np.zeros((0, 3))
    used = [usable[k] for k in graph.inlier_edges]
    rejected = [usable[k] for k in graph.rejected_edges]
    return MergeResult(world, graph.component, graph.T_component_scan, graph.anchors, graph.support.tolist(),
                       graph.weak, graph.uncertainty, unplaced, merged, pairs, used, rejected,
                       [reindex_join(j, usable) for j in graph.joins],  # edge indices into ``pairs``
                       [reindex_join(j, usable) for j in graph.undone],
                       [usable[k] for k in gross_contradictions(edges, graph, AGREE_VOXELS * voxel_size)],
                       [reindex_join(j, usable) for j in graph.refused])
