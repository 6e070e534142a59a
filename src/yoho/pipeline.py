"""YOHO registration: extract -> match -> estimate, as one call or step by step.

Lengths scale with ``voxel_size`` (default 0.025 m, the 3DMatch grid): the patch radius is
12 voxels, the support cloud 2 voxels, the RANSAC inlier threshold 3 voxels.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from yoho import group as G
from yoho.confidence import Assessment, ConfidenceModel, Evidence, alignment_evidence, assess, shipped_model
from yoho.errors import DegenerateScanError, InputError
from yoho.features import (PatchConfig, Patches, Support, encode_patches, extract_patches, select_keypoints,
                           support_cloud, usable_patches)
from yoho.geometry import quaternion_to_matrix, rotation_error_deg
from yoho.icp import (DEGENERATE_CONDITIONING, check_refine, final_alignment, overlap_conditioning,
                      prepare_icp_cloud)
from yoho.io import validate_points
from yoho.matching import check_matching, match_descriptors, merge_match_sets
from yoho.methods import Features, PairOutcome
from yoho.nn import YohoNetworks, second_weights_path
from yoho.pointops import auto_voxel_size, bounding_extent, from_local_origins, local_origin, voxel_downsample
from yoho.ransac import (AGREEMENT_DEG, REFIT_TOP, OverlapVerifier, RansacResult, ransac_coarse_verified, ransac_one_shot,
                         ransac_triplets)
from yoho.visibility import MARGIN_VOXELS, sensor_is_plausible

REFERENCE_VOXEL = 0.025
METHODS = ("yoho-o", "yoho-c", "yoho-ransac")
"""The estimators on yoho descriptors; ``yoho.methods.BUILTIN_METHODS`` adds the peers."""
MIN_KEYPOINTS = 20


def check_matching_for(method: str, matching: str) -> str:
    """``matching`` itself, or an InputError: not one of :data:`yoho.matching.MATCHINGS`, or
    other than mutual for a peer method, which makes its own correspondences."""
    check_matching(matching)
    if method not in METHODS and matching != "mutual":
        raise InputError(f"{method} makes its own correspondences; --matching applies to the yoho methods")
    return matching


@dataclass(frozen=True)
class YohoConfig:
    """Settings of the YOHO pipeline (lengths in the data's units, metres by default)."""

    voxel_size: float = REFERENCE_VOXEL
    num_keypoints: int = 5000
    planarity_min: float = 0.01  # drop patches whose smallest PCA eigenvalue ratio is below
    inlier_voxels: float = 3.0  # RANSAC inlier threshold in voxels
    overlap_voxels: float = 2.0  # hypothesis verification: source points within this of the target
    iters: int = 1000
    min_inliers: int = 10  # fewer inliers than this: low-confidence result
    matching: str = "mutual"  # putative correspondences, one of yoho.matching.MATCHINGS
    patch_reference: PatchConfig = PatchConfig()  # the patch at the reference voxel (0.025 m)

    @property
    def patch(self) -> PatchConfig:
        """The patch scaled to ``voxel_size``."""
        return self.patch_reference.scaled(self.voxel_size / REFERENCE_VOXEL)

    @property
    def inlier_threshold(self) -> float:
        return self.inlier_voxels * self.voxel_size

    @property
    def overlap_distance(self) -> float:
        return self.overlap_voxels * self.voxel_size


def resolve_voxel_size(voxel_size: float | str, clouds: list[NDArray]) -> float:
    """``voxel_size`` itself, or for "auto" the one :func:`yoho.pointops.auto_voxel_size` derives
    from the clouds, with a warning that names it (and the units it suggests)."""
    if voxel_size != "auto":
        v = float(voxel_size)
        if not np.isfinite(v) or v <= 0:
            raise InputError(f"voxel size must be a positive length or 'auto', got {voxel_size}")
        return v
    try:
        v = auto_voxel_size([validate_points(c, f"cloud {k}") for k, c in enumerate(clouds)])
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    ratio = v / REFERENCE_VOXEL
    units = ""
    if v > 5:
        units = "; the data looks like millimetres (a room scan in metres gets about 0.025)"
    elif not 0.2 < ratio < 5:
        units = f"; {ratio:.2g}x the trained scale (indoor scans in metres), results may suffer"
    radius = PatchConfig().radius / REFERENCE_VOXEL * v
    warnings.warn(f"--voxel-size auto: {v:g} in the data's units (patch radius {radius:g}){units}")
    return v


def check_scale(points: NDArray, voxel_size: float, name: str) -> None:
    """Warn when the cloud's extent makes the voxel size look wrong (e.g. millimetres)."""
    extent = bounding_extent(points)
    if extent > 2000 * voxel_size:
        warnings.warn(f"{name}: extent {extent:.4g} is {extent / voxel_size:.0f} voxels of "
                      f"{voxel_size}; are the units millimetres? Set --voxel-size to match your units")
    elif extent < 8 * voxel_size:
        warnings.warn(f"{name}: extent {extent:.4g} is only {extent / voxel_size:.1f} voxels of "
                      f"{voxel_size}; for a small object use a smaller --voxel-size "
                      f"(about extent / 40 = {extent / 40:.3g})")


def check_second(method: str, matching: str) -> None:
    """An InputError unless a second network's matches can join ``method``'s: yoho-o, whose
    one-shot rotations come from either network, on mutual matches (as measured)."""
    if method != "yoho-o" or matching != "mutual":
        raise InputError(f"a second network's matches take yoho-o with mutual matching, not {method} "
                         f"with {matching}")


def resolve_second(second_weights: str | None, method: str, matching: str) -> str | None:
    """The weights file of a second network for ``method`` on ``matching`` correspondences:
    None stays None; otherwise checked (:func:`check_second`) and "shipped" resolved
    (:func:`yoho.nn.second_weights_path`). Raises InputError."""
    if second_weights is None:
        return None
    check_second(method, matching)
    return second_weights_path(second_weights)


class YohoExtractor:
    """Computes YOHO features (keypoints, invariant descriptors, group features) of a cloud.

    ``second``: a second network describes the same keypoints too, its arrays kept under
    "second_" + the name (:data:`SECOND_ARRAYS`); :func:`estimate_matched` then gives RANSAC
    both networks' mutual matches."""

    def __init__(self, networks: YohoNetworks | None = None, config: YohoConfig = YohoConfig(),
                 second: YohoNetworks | None = None):
        self.networks = networks if networks is not None else YohoNetworks.load()
        # The histogram layout is part of the trained weights.
        self.config = dataclasses.replace(config, patch_reference=self.networks.patch_config)
        if second is not None:
            check_second("yoho-o", config.matching)
        self.second = None if second is None else YohoExtractor(second, config)

    def _prepare(self, points: NDArray, name: str) -> tuple[NDArray, Support]:
        """Checked, voxelised ``points`` and the support cloud patches are read from. Raises
        InputError for unusable input."""
        cfg = self.config
        pts = validate_points(points, name)
        reach = float(np.abs(pts).max())
        if reach / cfg.voxel_size > 1e12:  # voxel keys would overflow or lose all precision
            raise InputError(f"{name}: coordinates reach {reach:.3g}, too large for a {cfg.voxel_size:g} "
                             "voxel grid; check the units, or set --voxel-size")
        check_scale(pts, cfg.voxel_size, name)
        down = voxel_downsample(pts, cfg.voxel_size)
        if len(down) < MIN_KEYPOINTS:
            raise DegenerateScanError(f"{name}: only {len(down)} points remain after voxel downsampling at "
                                      f"{cfg.voxel_size}; use a smaller --voxel-size or a denser cloud")
        return down, support_cloud(down, cfg.patch)

    def patches_at(self, points: NDArray, keypoints: NDArray, name: str = "points") -> Patches:
        """The patches of ``points`` around the given (N, 3) keypoints (no planarity filter)."""
        _, support = self._prepare(points, name)
        return extract_patches(support, np.asarray(keypoints, np.float64), self.config.patch)

    def encode(self, patches: Patches) -> tuple[NDArray, NDArray, NDArray]:
        """Group features f0 (N, 60, n0), fl (N, 60, n) and invariant descriptors d (N, n) of patches."""
        return self.networks.describe(self.histograms(patches))

    def histograms(self, patches: Patches) -> NDArray[np.float32]:
        """What the weights' backbone reads of patches: (N, 60, S) histograms (their learned
        channels included), or (N, K, 12) points for the points encoding (:func:`encode_patches`)."""
        return encode_patches(patches, self.config.patch, point_channels=self.networks.point_channels)

    def extract(self, points: NDArray, seed: int = 0, name: str = "points") -> Features:
        """Features of one cloud.

        Returns:
            dict with 'keypoints' (N, 3), 'descriptors' d (N, n) unit rows, 'f0' (N, 60, n0) and
            'fl' (N, 60, n) group features (float16 to halve memory), 'cloud' (M, 3) float32 the
            voxelised points (for hypothesis verification), 'timing' (3,) seconds.
            With a ``second`` network also its 'second_descriptors', 'second_f0' and
            'second_fl' of the same keypoints, and the timing of both.
        Raises:
            InputError: empty/NaN/too-small input, or too few non-planar keypoints.
        """
        features = self._extract_one(points, seed, name)
        if self.second is None:
            return features
        other = self.second._extract_one(points, seed, name)
        if not np.array_equal(features["keypoints"], other["keypoints"]):
            raise InputError(f"{name}: the two networks kept different keypoints (their patches differ in planarity)")
        return {**features, **{"second_" + k: other[k] for k in SECOND_ARRAYS},
                "timing": features["timing"] + other["timing"]}

    def _extract_one(self, points: NDArray, seed: int, name: str) -> Features:
        """:meth:`extract` with this extractor's own network only."""
        cfg = self.config
        t0 = time.perf_counter()
        down, support = self._prepare(points, name)
        # Draw extra candidates so that planar ones can be dropped.
        candidates = down[select_keypoints(down, int(cfg.num_keypoints * 1.25), seed)]
        patches = extract_patches(support, candidates, cfg.patch)
        keep = usable_patches(patches.offsets, patches.valid, cfg.planarity_min)
        keep_idx = np.flatnonzero(keep)[: cfg.num_keypoints]
        if len(keep_idx) < MIN_KEYPOINTS:
            raise DegenerateScanError(
                f"{name}: only {len(keep_idx)} keypoints have non-planar neighbourhoods; the "
                "geometry is degenerate (planar or too sparse) for rotation estimation")
        t1 = time.perf_counter()
        hist = self.histograms(patches.take(keep_idx))
        t2 = time.perf_counter()
        f0, fl, d = self.networks.describe(hist, group_dtype=np.float16)
        t3 = time.perf_counter()
        return {"keypoints": candidates[keep_idx], "descriptors": d, "f0": f0, "fl": fl,
                "cloud": down.astype(np.float32), "timing": np.array([t1 - t0, t2 - t1, t3 - t2])}


_CHUNK = 1024
FEATURE_ARRAYS = ("keypoints", "descriptors", "f0", "fl", "cloud", "timing")  # of YohoExtractor.extract

SECOND_ARRAYS = ("descriptors", "f0", "fl")
"""What a second network adds to a keypoint's features, under "second_" + the name."""


def second_view(features: Features) -> Features:
    """The features as the second network describes them (its arrays under the usual names)."""
    return {**features, **{k: features["second_" + k] for k in SECOND_ARRAYS}}


def _pair_group_features(source: Features, target: Features, corr: NDArray
                         ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """float32 (f0_q, fl_q, f0_p, fl_p), each (C, 60, n0), of the correspondences' keypoints."""
    src, tgt = corr[:, 0], corr[:, 1]
    return (target["f0"][tgt].astype(np.float32), target["fl"][tgt].astype(np.float32),
            source["f0"][src].astype(np.float32), source["fl"][src].astype(np.float32))


def _coarse_index(fl_q: NDArray, fl_p: NDArray) -> NDArray[np.int64]:
    return np.argmax(G.coarse_rotation_scores(fl_q, fl_p), axis=1)


def _refined(networks: YohoNetworks, feats: tuple, coarse: NDArray) -> NDArray[np.float64]:
    q = networks.regress_coarse_aligned(*feats, coarse)
    return quaternion_to_matrix(q) @ G.ROTATIONS[coarse]


def coarse_rotations(source: Features, target: Features, corr: NDArray, feature: str = "fl"
                     ) -> NDArray[np.int64]:
    """Coarse rotation index (argmax over the 60 permutations of the group feature ``feature``,
    f_l by default; "f0" for the backbone's) of each correspondence."""
    out = np.empty(len(corr), dtype=np.int64)
    for s in range(0, len(corr), _CHUNK):
        c = corr[s:s + _CHUNK]
        out[s:s + _CHUNK] = _coarse_index(target[feature][c[:, 1]].astype(np.float32),
                                          source[feature][c[:, 0]].astype(np.float32))
    return out


def refined_rotations(networks: YohoNetworks, source: Features, target: Features, corr: NDArray,
                      coarse: NDArray) -> NDArray[np.float64]:
    """Refined rotations R_r = R_eps R_c (C, 3, 3) from the rotation residual regressor."""
    out = np.empty((len(corr), 3, 3))
    for s in range(0, len(corr), _CHUNK):
        feats = _pair_group_features(source, target, corr[s:s + _CHUNK])
        out[s:s + _CHUNK] = _refined(networks, feats, coarse[s:s + _CHUNK])
    return out


def one_shot_rotations(networks: YohoNetworks, source: Features, target: Features,
                       corr: NDArray) -> NDArray[np.float64]:
    """Coarse then refined rotation (C, 3, 3) of each correspondence, gathering features once."""
    out = np.empty((len(corr), 3, 3))
    for s in range(0, len(corr), _CHUNK):
        feats = _pair_group_features(source, target, corr[s:s + _CHUNK])
        out[s:s + _CHUNK] = _refined(networks, feats, _coarse_index(feats[1], feats[3]))
    return out


def overlap_verifier(source: Features, target: Features, config: YohoConfig,
                     sensors: tuple[NDArray, NDArray] | None = None) -> OverlapVerifier:
    """The hypothesis verifier of a pair: how much of the source's voxelised cloud a transform
    lays within ``config.overlap_distance`` of the target's, and, with ``sensors`` (each cloud's
    sensor (3,) in its own frame, data units), how much of either it puts into the other's free
    space (margin ``MARGIN_VOXELS`` voxels). Sensors far from their cloud
    (:func:`yoho.visibility.sensor_is_plausible`: a georeferenced frame) are left out."""
    src, tgt = source["cloud"], target["cloud"]
    if sensors is not None and not (sensor_is_plausible(src, sensors[0]) and sensor_is_plausible(tgt, sensors[1])):
        sensors = None
    return OverlapVerifier(src, tgt, config.overlap_distance, sensors, MARGIN_VOXELS * config.voxel_size)


AGREEMENT_INLIERS = 256  # inliers whose local rotations are checked against the global one


def ransac_evidence(networks: YohoNetworks, source: Features, target: Features, corr: NDArray,
                    res: RansacResult, verify: OverlapVerifier | None) -> dict:
    """What a RANSAC result offers the confidence besides its inliers (see
    :class:`yoho.confidence.Evidence`): overlap, inlier spread (data units), runner-up inliers
    and the rotation agreement (YOHO-O's own, from its hypotheses; for the other estimators,
    that of the first ``AGREEMENT_INLIERS`` inliers' refined rotations)."""
    T = res.T_target_source
    inl = np.flatnonzero(res.inliers)
    spread = 0.0
    if len(inl) >= 3:
        pts = source["keypoints"][corr[inl, 0]].astype(np.float64)
        spread = float(np.sqrt(max(np.linalg.eigvalsh(np.cov(pts.T))[1], 0.0)))
    agreement = res.rotation_agreement  # YOHO-O has it from its own hypotheses
    if agreement is None:
        agreement = 0.0
        if len(inl):
            R = one_shot_rotations(networks, source, target, corr[inl[:AGREEMENT_INLIERS]])
            agreement = float(np.mean(rotation_error_deg(R, T[:3, :3]) <= AGREEMENT_DEG))
    return {"overlap": verify(T) if verify is not None else 0.0, "inlier_spread": spread,
            "runner_up": int(res.runner_up), "rotation_agreement": agreement}


def estimate(networks: YohoNetworks, source: Features, target: Features, corr: NDArray,
             method: str, threshold: float, iters: int, seed: int,
             verify: OverlapVerifier | None = None, refine_top: int = REFIT_TOP
             ) -> tuple[RansacResult, dict]:
    """Run one estimator on matched features; returns the RANSAC result and timings.

    ``verify`` (:func:`overlap_verifier`) picks among the ``refine_top`` refitted best
    hypotheses by inliers x :meth:`yoho.ransac.OverlapVerifier.score`; without it by inliers
    alone."""
    if method not in METHODS:
        raise InputError(f"unknown method '{method}'; choose from {', '.join(METHODS)}")
    src = source["keypoints"][corr[:, 0]]
    tgt = target["keypoints"][corr[:, 1]]
    t0 = time.perf_counter()
    info: dict = {}
    if method == "yoho-ransac":
        res = ransac_triplets(src, tgt, threshold, iters, seed, verify, refine_top)
    elif method == "yoho-c":
        coarse = coarse_rotations(source, target, corr)
        res = ransac_coarse_verified(src, tgt, coarse, threshold, iters, seed, verify, refine_top)
    else:
        def rotations_of(pick: NDArray) -> NDArray:  # only the sampled correspondences
            return one_shot_rotations(networks, source, target, corr[pick])

        res = ransac_one_shot(src, tgt, rotations_of, threshold, iters, seed, verify, refine_top)
    info["estimate_s"] = time.perf_counter() - t0
    return res, info


def estimate_matched(extractor: YohoExtractor, source: Features, target: Features, method: str, seed: int,
                     verify: OverlapVerifier | None = None, refine_top: int = REFIT_TOP
                     ) -> tuple[RansacResult, dict, NDArray]:
    """Match the features of ``extractor`` and run one estimator on the matches (:func:`estimate`):
    (result, timings, the (C, 2) matches). With the extractor's ``second`` network (yoho-o
    only), RANSAC gets the first network's matches and then the second's not among them, each
    match's rotation from the network that matched it; the first network's rotations give the
    evidence that judges the pick (``benchmarks/folds.py --second-recipe``)."""
    cfg = extractor.config
    if extractor.second is not None:
        check_second(method, cfg.matching)
    t0 = time.perf_counter()
    corr = match_descriptors(source["descriptors"], target["descriptors"], cfg.matching)
    if extractor.second is None:
        matching_s = time.perf_counter() - t0
        res, info = estimate(extractor.networks, source, target, corr, method, cfg.inlier_threshold,
                             cfg.iters, seed, verify, refine_top)
        return res, {"matching_s": matching_s, **info}, corr
    views = second_view(source), second_view(target)
    corr, from_second = merge_match_sets(corr, match_descriptors(views[0]["descriptors"],
                                                                 views[1]["descriptors"], "mutual"))
    matching_s = time.perf_counter() - t0
    nets = extractor.networks, extractor.second.networks

    def rotations_of(pick: NDArray) -> NDArray:
        out = np.empty((len(pick), 3, 3))
        for net, (s, t), mine in ((nets[0], (source, target), ~from_second[pick]),
                                  (nets[1], views, from_second[pick])):
            if mine.any():
                out[mine] = one_shot_rotations(net, s, t, corr[pick[mine]])
        return out

    t1 = time.perf_counter()
    res = ransac_one_shot(source["keypoints"][corr[:, 0]], target["keypoints"][corr[:, 1]], rotations_of,
                          cfg.inlier_threshold, cfg.iters, seed, verify, refine_top)
    return res, {"matching_s": matching_s, "estimate_s": time.perf_counter() - t1,
                 "second_matches": int(from_second.sum())}, corr


RETRY_ALTERNATIVES = 3
"""When RANSAC's pick is not confident, :func:`judge` also judges up to this many refits far
from it (:meth:`yoho.ransac.RansacResult.alternatives`) and keeps the most confident. Screened
on one development scene's 3DLoMatch pairs first (kitchen: with 1, 2 and 3 the registrations
right after ICP rose from 0.702 to 0.729, 0.740 and 0.748; TRAINING.md)."""


@dataclass
class Judged:
    """A RANSAC result as the confidence judged it: ``T_target_source`` (4, 4) the final
    estimate (after ICP for refine "icp"), the :class:`yoho.confidence.Evidence` (its ICP
    fitness and rmse those of the final estimate) and the verdict (``confidence``,
    ``confident``, ``message``)."""

    result: RansacResult
    T_target_source: NDArray[np.float64]
    evidence: Evidence
    verdict: Assessment
    ransac_extra: dict = field(default_factory=dict)  # ransac_evidence's fields, as the benchmark records them

    @property
    def fitness(self) -> float:
        return self.evidence.icp_fitness

    @property
    def rmse(self) -> float | None:
        return self.evidence.icp_rmse


def judge(networks: YohoNetworks, source: Features, target: Features, corr: NDArray, res: RansacResult,
          verify: OverlapVerifier | None, source_icp, target_icp, refine: str, config: YohoConfig,
          sensors: tuple[NDArray, NDArray] | None = None, alternatives: int | None = None,
          model: ConfidenceModel | None = None) -> Judged:
    """The final alignment and confidence of RANSAC's result ``res``; when it is not confident,
    also of up to ``alternatives`` (default ``RETRY_ALTERNATIVES``) refits far from it: the most
    confident wins (the result itself on ties). ``source_icp``/``target_icp``: the clouds
    prepared by :func:`yoho.icp.prepare_icp_cloud`; ``sensors``: each cloud's sensor (3,) in its
    frame for the free-space evidence, or None; ``model``: the confidence model (default: the
    shipped one of ``config.matching``)."""
    alternatives = RETRY_ALTERNATIVES if alternatives is None else alternatives

    def one(r: RansacResult) -> Judged:
        extra = ransac_evidence(networks, source, target, corr, r, verify)
        T, fitness, rmse = final_alignment(source_icp, target_icp, r.T_target_source, refine)
        geometry = alignment_evidence(source_icp, target_icp, T, r.T_target_source if refine == "icp" else None,
                                      *(sensors or (None, None)))
        evidence = Evidence(r.num_inliers, len(corr), fitness, rmse, **extra, **geometry)
        verdict = assess(evidence, config.voxel_size, model, min_inliers=config.min_inliers, matching=config.matching)
        return Judged(r, T, evidence, verdict, extra)

    best = one(res)
    if best.verdict.confident:
        return best
    for alt in res.alternatives(alternatives):
        other = one(alt)
        if other.verdict.confidence > best.verdict.confidence:
            best = other
    return best


SENSORS_AT_ORIGIN = (np.zeros(3), np.zeros(3))
"""A benchmark's fragments were taken from the origins of their frames (3DMatch: the first camera)."""


class YohoMethod:
    """A YOHO estimator as a benchmark method (see :mod:`yoho.methods`).

    ``second_weights`` (yoho-o, mutual matching only): a second network describes the same
    keypoints, and RANSAC gets both networks' mutual matches (:func:`estimate_matched`)."""

    def __init__(self, variant: str = "yoho-o", iters: int = 1000, num_keypoints: int = 5000,
                 weights: str | None = None, voxel_size: float = REFERENCE_VOXEL, matching: str = "mutual",
                 second_weights: str | None = None):
        check_matching(matching)
        second_weights = resolve_second(second_weights, variant, matching)
        self.name = variant
        self.weights = weights
        config = YohoConfig(voxel_size=voxel_size, num_keypoints=num_keypoints, iters=iters, matching=matching)
        self.extractor = YohoExtractor(YohoNetworks.load(weights), config,
                                       None if second_weights is None else YohoNetworks.load(second_weights))
        self.config_ = self.extractor.config

    @property
    def second(self) -> YohoExtractor | None:
        """The second network's extractor, or None."""
        return self.extractor.second

    def config(self) -> dict:
        c = self.config_
        return {"method": self.name, "voxel_size": c.voxel_size, "num_keypoints": c.num_keypoints,
                "iters": c.iters, "matching": c.matching, "inlier_threshold": c.inlier_threshold,
                "overlap_distance": c.overlap_distance, "planarity_min": c.planarity_min, "patch": c.patch.__dict__,
                "weights": self.weights or "shipped",
                "weights_tag": self.extractor.networks.config.get("tag", ""),
                "weights_sha1": self.extractor.networks.config["sha1"],
                **({"second_weights_sha1": self.second.networks.config["sha1"],
                    "second_patch": self.second.config.patch.__dict__} if self.second else {})}

    def feature_config(self) -> dict:
        """What the features depend on (not the estimator): the cache key of the harness."""
        cfg = self.config()
        for key in ("method", "iters", "matching", "inlier_threshold", "overlap_distance", "weights"):  # weights: by sha1
            cfg.pop(key)
        cfg["arrays"] = FEATURE_ARRAYS  # what a cache entry holds
        return cfg

    def extract(self, points: NDArray, seed: int = 0) -> Features:
        return self.extractor.extract(points, seed)

    def register(self, source: Features, target: Features, seed: int = 0) -> PairOutcome:
        """RANSAC's result as :func:`register` picks it (:func:`judge`, with ICP on the
        features' voxelised clouds), unrefined: the harness refines and scores it itself."""
        cfg = self.config_
        verify = overlap_verifier(source, target, cfg, SENSORS_AT_ORIGIN)
        res, info, corr = self._estimate(source, target, seed, verify)
        t0 = time.perf_counter()
        if RETRY_ALTERNATIVES > 0:
            clouds = [prepare_icp_cloud(f["cloud"].astype(np.float64), cfg.voxel_size) for f in (source, target)]
            judged = judge(self.extractor.networks, source, target, corr, res, verify, *clouds, "icp", cfg,
                           SENSORS_AT_ORIGIN, model=shipped_model(cfg.matching, self.extractor.second is not None))
            res, info["evidence"] = judged.result, judged.ransac_extra
        else:
            info["evidence"] = ransac_evidence(self.extractor.networks, source, target, corr, res, verify)
        info["judge_s"] = time.perf_counter() - t0
        info["matching"] = cfg.matching  # which confidence model judges it
        info["second"] = self.extractor.second is not None
        return PairOutcome(res.T_target_source, corr, res.num_inliers, info)

    def _estimate(self, source: Features, target: Features, seed: int, verify: OverlapVerifier
                  ) -> tuple[RansacResult, dict, NDArray]:
        """RANSAC's pick before :func:`judge`: :func:`estimate_matched` (a screen overrides it)."""
        return estimate_matched(self.extractor, source, target, self.name, seed, verify)


YOHO_O = functools.partial(YohoMethod, "yoho-o")
YOHO_C = functools.partial(YohoMethod, "yoho-c")
YOHO_RANSAC = functools.partial(YohoMethod, "yoho-ransac")  # the benchmark methods (yoho.methods.BUILTIN_METHODS)


@dataclass
class RegistrationResult:
    """The outcome of :func:`register`.

    Attributes:
        T_target_source: (4, 4) maps source points into the target frame.
        num_inliers: correspondences within the inlier threshold of the RANSAC estimate.
        num_correspondences: putative correspondences (nearest descriptors, of ``matching``).
        inlier_ratio: num_inliers / num_correspondences.
        confidence: estimated probability in [0, 1] that T is correct (:mod:`yoho.confidence`).
        confident: confidence >= 0.5; when False, ``message`` says why.
        method, seed, refine: what produced it. timings: seconds per step.
        icp_fitness, icp_rmse: the fraction of source points (v grid) within 2 voxels of the
            target under the final T and their RMS point-to-plane residual (data units); with
            ``refine="none"`` they are measured for the RANSAC estimate.
        overlap_conditioning, degenerate: how well the overlap constrains T
            (:func:`yoho.icp.overlap_conditioning`, in [0, 1]) and whether it is below
            ``DEGENERATE_CONDITIONING`` (planar or sliding overlap; ``message`` says so).
    """

    T_target_source: NDArray[np.float64]
    num_inliers: int
    num_correspondences: int
    inlier_ratio: float
    confidence: float
    confident: bool
    method: str
    seed: int
    timings: dict = field(default_factory=dict)
    message: str = ""
    refine: str = "none"
    icp_fitness: float = 0.0
    icp_rmse: float | None = None
    overlap_conditioning: float = 1.0
    degenerate: bool = False

    def to_dict(self) -> dict:
        return {"T_target_source": self.T_target_source.tolist(), "num_inliers": self.num_inliers,
                "num_correspondences": self.num_correspondences, "inlier_ratio": self.inlier_ratio,
                "confidence": self.confidence if np.isfinite(self.confidence) else None,  # None: not calibrated (peers)
                "confident": self.confident, "method": self.method, "seed": self.seed,
                "refine": self.refine, "icp_fitness": self.icp_fitness, "icp_rmse": self.icp_rmse,
                "overlap_conditioning": self.overlap_conditioning, "degenerate": self.degenerate,
                "timings": self.timings, "message": self.message}


def register(source: NDArray, target: NDArray, method: str = "yoho-o", *,
             voxel_size: float | str = REFERENCE_VOXEL, iters: int | None = None, seed: int = 0,
             num_keypoints: int = 5000, weights: str | None = None, refine: str = "icp",
             matching: str = "mutual", free_space: bool = True,
             second_weights: str | None = None) -> RegistrationResult:
    """Register ``source`` onto ``target`` (both (N, 3) arrays in the same units).

    Args:
        method: any name of :data:`yoho.methods.BUILTIN_METHODS`: "yoho-o" (one-shot),
            "yoho-c" (coarse-rotation-verified), "yoho-ransac" (yoho descriptors, classic
            3-point RANSAC), or the peers "fpfh-ransac" (the baselines extra) and
            "kiss-matcher" (the kiss extra). The peers run at ``PEER_VOXEL_RATIO`` times
            ``voxel_size`` (their 3DMatch recipe: 5 cm beside yoho's 2.5 cm) and have no
            calibrated confidence: their ``confidence`` is NaN and ``confident`` False.
        voxel_size: grid of the keypoints, in the data's units; other lengths scale with it.
            "auto" derives it from the clouds (:func:`resolve_voxel_size`).
        iters: RANSAC hypotheses (None: the method's own, 1000 for yoho, 50000 for fpfh-ransac;
            kiss-matcher has no budget).
        seed: makes keypoint sampling and RANSAC reproducible.
        refine: "icp" (default): robust coarse-to-fine point-to-plane ICP (:mod:`yoho.icp`)
            on the voxelised clouds, from the RANSAC estimate; "none": the RANSAC estimate.
        matching: the putative correspondences of the yoho methods (:data:`yoho.matching.MATCHINGS`):
            "mutual" (default) or "union", every keypoint's nearest neighbour both ways, which
            registers more pairs at 1.35-2 times the estimation time; each has its own calibrated
            confidence.
        free_space: take each cloud's sensor at the origin of its frame (depth cameras, 3DMatch
            fragments, LiDAR sweeps) and use the free space it saw: to score RANSAC's hypotheses
            (:meth:`yoho.ransac.OverlapVerifier.score`) and as evidence of the confidence. False for
            clouds whose frame origin is not where they were taken from (a map).
        second_weights: a second network's weights (yoho-o, mutual matching), or "shipped"
            (:data:`yoho.nn.SECOND_WEIGHTS`): it describes the same keypoints and RANSAC gets
            both networks' matches (:func:`estimate_matched`), at about 2.7 times the feature
            time (3.8 s a fragment against 1.4 s). The confidence judges the pick by the first
            network's evidence, as it was measured (``benchmarks/folds.py --second-recipe``),
            with the model fitted on two networks' registrations
            (:data:`yoho.confidence.SECOND_MODEL_PATH`).
    Returns:
        A :class:`RegistrationResult`; check ``confident`` before trusting the transform.
    """
    from yoho.methods import make_method, method_factory

    peer = method not in METHODS
    factory = method_factory(method) if peer else None  # an unknown name fails here
    check_refine(refine)
    check_matching_for(method, matching)
    if not peer:  # a YOHO_CONFIDENCE_MODEL that names no file fails here, before the work
        model = shipped_model(matching, second=second_weights is not None)
    second_weights = resolve_second(second_weights, method, matching)
    if peer and iters is not None and "iters" not in inspect.signature(factory).parameters:
        raise InputError(f"{method} has no iteration budget; leave out iters (--iters)")
    iters_or_own = {} if iters is None else {"iters": iters}
    iters = 1000 if iters is None else iters
    for name, count in (("iters", iters), ("num_keypoints", num_keypoints)):
        if int(count) < 1:
            raise InputError(f"{name} must be at least 1, got {count}")
    source, target = validate_points(source, "source"), validate_points(target, "target")
    voxel_size = resolve_voxel_size(voxel_size, [source, target])
    # Work near the origin (large georeferenced coordinates), and move T back at the end.
    o_src, o_tgt = local_origin(source, voxel_size), local_origin(target, voxel_size)
    source, target = source - o_src, target - o_tgt
    if peer:
        res = _register_peer(make_method(method, voxel_size=PEER_VOXEL_RATIO * voxel_size, **iters_or_own),
                             source, target, voxel_size, seed, refine)
        res.T_target_source = from_local_origins(res.T_target_source, o_src, o_tgt)
        return res
    extractor = YohoExtractor(YohoNetworks.load(weights), YohoConfig(
        voxel_size=voxel_size, num_keypoints=num_keypoints, iters=iters, matching=matching),
        None if second_weights is None else YohoNetworks.load(second_weights))
    cfg = extractor.config
    t0 = time.perf_counter()
    src_f = extractor.extract(source, seed, "source")
    tgt_f = extractor.extract(target, seed + 1, "target")
    t1 = time.perf_counter()
    sensors = (-o_src, -o_tgt) if free_space else None  # the sensors at the files' origins
    verify = overlap_verifier(src_f, tgt_f, cfg, sensors)
    res, info, corr = estimate_matched(extractor, src_f, tgt_f, method, seed, verify)
    t3 = time.perf_counter()
    timings = {"features_s": t1 - t0, "matching_s": info["matching_s"], "ransac_s": t3 - t1 - info["matching_s"]}
    src_icp = prepare_icp_cloud(source, cfg.voxel_size)
    tgt_icp = prepare_icp_cloud(target, cfg.voxel_size)
    judged = judge(extractor.networks, src_f, tgt_f, corr, res, verify, src_icp, tgt_icp, refine, cfg, sensors,
                   model=model)
    res, T, fitness, rmse, verdict = judged.result, judged.T_target_source, judged.fitness, judged.rmse, judged.verdict
    if refine == "icp":
        timings["icp_s"] = time.perf_counter() - t3  # with any alternatives judged
    n_corr = len(corr)
    ratio = res.num_inliers / n_corr if n_corr else 0.0
    conditioning = judged.evidence.overlap_conditioning
    degenerate = conditioning < DEGENERATE_CONDITIONING
    message = verdict.message
    if degenerate:
        message = "; ".join(m for m in (message, _degenerate_note(conditioning)) if m)
    T = from_local_origins(T, o_src, o_tgt)
    return RegistrationResult(T, res.num_inliers, n_corr, ratio, verdict.confidence, verdict.confident,
                              method, seed, timings, message, refine, fitness, rmse, conditioning, degenerate)


def _degenerate_note(conditioning: float) -> str:
    """The result message's note on an overlap below :data:`yoho.icp.DEGENERATE_CONDITIONING`."""
    return (f"degenerate overlap (conditioning {conditioning:.2g} < {DEGENERATE_CONDITIONING}): planar "
            "or sliding geometry leaves the transform loosely constrained along some direction")


PEER_VOXEL_RATIO = 2.0
"""The peers' voxel against yoho's keypoint grid in :func:`register` (5 cm beside 2.5 cm on 3DMatch)."""


def _register_peer(method, source: NDArray, target: NDArray, voxel_size: float, seed: int,
                   refine: str) -> RegistrationResult:
    """:func:`register` with a peer method of :mod:`yoho.methods` (clouds near their local
    origins): its own features and estimate, then the same final alignment and overlap check
    as yoho's. The calibrated confidence is fitted on yoho's evidence (rotation agreement,
    verifier overlap, ...), which a peer does not have: it reports NaN, never a made-up value."""
    t0 = time.perf_counter()
    src_f, tgt_f = method.extract(source, seed), method.extract(target, seed + 1)
    t1 = time.perf_counter()
    out = method.register(src_f, tgt_f, seed)
    t2 = time.perf_counter()
    timings = {"features_s": t1 - t0, "estimate_s": t2 - t1}
    src_icp, tgt_icp = prepare_icp_cloud(source, voxel_size), prepare_icp_cloud(target, voxel_size)
    T, fitness, rmse = final_alignment(src_icp, tgt_icp, out.T_target_source, refine)
    if refine == "icp":
        timings["icp_s"] = time.perf_counter() - t2
    n_corr = len(out.correspondences)
    conditioning = overlap_conditioning(src_icp, tgt_icp, T)
    degenerate = conditioning < DEGENERATE_CONDITIONING
    messages = [f"{method.name} has no calibrated confidence (yoho's is fitted on yoho's own evidence); "
                "judge the alignment by its fitness and RMSE"]
    if degenerate:
        messages.append(_degenerate_note(conditioning))
    return RegistrationResult(T, out.num_inliers, n_corr, out.num_inliers / n_corr if n_corr else 0.0,
                              float("nan"), False, method.name, seed, timings, "; ".join(messages), refine,
                              fitness, rmse, conditioning, degenerate)
