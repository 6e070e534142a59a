"""A calibrated failure signal: the probability that a registration is correct.

A logistic model on the evidence every YOHO registration has (:class:`Evidence`): the
RANSAC inliers and inlier ratio, the ICP fitness (fraction of the source within 2 voxels of
the target) and residual of the final estimate, the verifier's overlap fraction, the spatial
spread of the inliers, the ambiguity (the runner-up hypothesis far from the result against
the result) and yoho's own signal, the fraction of inliers whose local rotation agrees with
the global one. It is fitted by ``benchmarks/fit_confidence.py`` on held-out development pairs
(positives and negatives: failed pairs, non-overlapping pairs and pairs from different scenes)
and shipped beside the weights as ``weights/confidence.json``, which names the features it
uses and records the weights' sha1 it was fitted for.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from yoho.errors import InputError
from yoho.geometry import apply_transform, make_transform
from yoho.icp import IcpCloud, alignment_fitness, overlap_conditioning
from yoho.visibility import MARGIN_VOXELS, RangeImage, free_space_conflict, sensor_is_plausible

FEATURES = ("log_inliers", "inlier_ratio", "icp_fitness", "icp_rmse_voxels", "overlap",
            "log_inlier_spread_voxels", "runner_up_ratio", "rotation_agreement",
            "fine_fitness_ratio", "log_icp_shift_voxels", "free_space_conflict", "log_conditioning")
"""Every feature :func:`feature_vector` can compute; a model uses those it names."""
GEOMETRIC_FIELDS = frozenset({"fine_fitness", "icp_shift", "free_space_conflict", "overlap_conditioning"})
"""The :class:`Evidence` fields :func:`alignment_evidence` measures."""
DEFAULT_PATH = Path(__file__).parent / "weights" / "confidence.json"
MODEL_PATHS = {"mutual": DEFAULT_PATH, "union": DEFAULT_PATH.with_name("confidence_union.json")}
"""The shipped model of each matching (:data:`yoho.matching.MATCHINGS`): union matches give
several times the inliers at a lower ratio, so each set has a model fitted on its own evidence."""
SECOND_MODEL_PATH = DEFAULT_PATH.with_name("confidence_two_networks.json")
"""The shipped model of registrations on two networks' mutual matches (``second_weights``):
the pick is judged by the first network's evidence as with one network, but the matches and
their inliers are both networks', so it was fitted on such registrations (TRAINING.md). A
package without it judges them by the one-network model, as the four-fold yardstick measured."""
MERGE_MODEL_PATHS = {"mutual": DEFAULT_PATH.with_name("confidence_merge.json"), "union": MODEL_PATHS["union"]}
"""The models the merge's registrations are judged by (:func:`merge_model`). They keep the
hypothesis selection of 2026-12-23 (``yoho.multiway.MERGE_REFIT_TOP``), and the mutual model
shipped with it to 2026-12-24 was fitted on that selection's registrations, so it stays theirs;
the merge was measured with it (benchmarks/RESULTS.md). Union: the model ``register`` uses."""
CONDITIONING_FLOOR = 1e-4
"""The overlap conditioning's floor in its log feature (0 means fewer overlapping points than ICP needs)."""
THRESHOLD = 0.5
"""Confident when the probability reaches this, unless the model carries its own threshold
(:attr:`ConfidenceModel.threshold`: the one its held-out pairs reached the target precision at)."""


@dataclass
class Evidence:
    """What one registration offers to judge it by.

    Attributes:
        num_inliers, num_correspondences: RANSAC inliers among the putative correspondences.
        icp_fitness, icp_rmse: of the final estimate (:func:`yoho.icp.final_alignment`;
            rmse in data units, None or NaN when nothing overlaps).
        overlap: the verifier's fraction of the source cloud within 2 voxels of the target
            under the RANSAC estimate, in [0, 1].
        inlier_spread: sqrt of the second-largest eigenvalue of the inlier keypoints' covariance
            (data units): small when the inliers crowd into one patch.
        runner_up: inliers of the best hypothesis far from the result (:class:`yoho.ransac.RansacResult`).
        rotation_agreement: fraction of the inliers whose own refined rotation lies within
            ``yoho.ransac.AGREEMENT_DEG`` of the global one, in [0, 1].
        fine_fitness: fraction of the source within 1 voxel of the target under the final
            estimate (:func:`alignment_evidence`); None when not measured.
        icp_shift: RMS distance (data units) the final estimate moves the source's points from
            where the RANSAC estimate put them; None without ICP.
        free_space_conflict: fraction of either cloud's points that the final estimate puts into
            the space the other's sensor saw through (:mod:`yoho.visibility`); None where a
            sensor is not near its cloud's frame origin.
        overlap_conditioning: how well the final estimate's overlap pins the transform down, in
            [0, 1] (:func:`yoho.icp.overlap_conditioning`; small for planar or sliding overlaps,
            where a pose can be off along the free direction and still fit); None when not measured.
    Features not measured count as the model's mean (they move no prediction).
    """

    num_inliers: int
    num_correspondences: int
    icp_fitness: float
    icp_rmse: float | None
    overlap: float = 0.0
    inlier_spread: float = 0.0
    runner_up: int = 0
    rotation_agreement: float = 0.0
    fine_fitness: float | None = None
    icp_shift: float | None = None
    free_space_conflict: float | None = None
    overlap_conditioning: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def _measured(value: float | None) -> float:
    """A measured value as a float; NaN for None (not measured)."""
    return float("nan") if value is None else float(value)


def feature_vector(evidence: Evidence, voxel_size: float, names: tuple[str, ...] = FEATURES
                   ) -> NDArray[np.float64]:
    """The features ``names`` of a registration, (len(names),): log(1 + inliers), inlier ratio,
    ICP fitness, ICP RMSE in voxels (no overlap at all counts as 2 voxels, the correspondence
    gate), overlap, log(1 + inlier spread in voxels), runner-up / inliers (0 for no inliers),
    rotation agreement, fine fitness over ICP fitness (0 without fitness), log(1 + ICP shift
    in voxels), the free-space conflict and log10 of the overlap conditioning (floored at
    1e-4; the last four NaN where not measured)."""
    e = evidence
    rmse = e.icp_rmse / voxel_size if e.icp_rmse is not None and np.isfinite(e.icp_rmse) else 2.0
    fine = _measured(e.fine_fitness)
    values = {"log_inliers": np.log1p(e.num_inliers),
              "inlier_ratio": e.num_inliers / e.num_correspondences if e.num_correspondences else 0.0,
              "icp_fitness": e.icp_fitness, "icp_rmse_voxels": rmse, "overlap": e.overlap,
              "log_inlier_spread_voxels": np.log1p(e.inlier_spread / voxel_size),
              "runner_up_ratio": min(e.runner_up / e.num_inliers, 1.0) if e.num_inliers else 1.0,
              "rotation_agreement": e.rotation_agreement,
              "fine_fitness_ratio": fine / e.icp_fitness if e.icp_fitness > 0 else (0.0 if np.isfinite(fine) else fine),
              "log_icp_shift_voxels": np.log1p(_measured(e.icp_shift) / voxel_size),
              "free_space_conflict": _measured(e.free_space_conflict),
              "log_conditioning": np.log10(max(_measured(e.overlap_conditioning), CONDITIONING_FLOOR))
              if e.overlap_conditioning is not None else float("nan")}
    return np.array([values[n] for n in names], dtype=np.float64)


@dataclass
class ConfidenceModel:
    """Standardised logistic regression: p = sigmoid(w . (x - mean) / scale + b)."""

    coef: list[float]
    intercept: float
    mean: list[float]
    scale: list[float]
    features: tuple[str, ...] = FEATURES
    info: dict = field(default_factory=dict)  # what it was fitted on, for whom, how it scores
    threshold: float = THRESHOLD  # confident at or above this probability

    def predict(self, x: NDArray) -> NDArray[np.float64]:
        """Probabilities (N,) for feature rows (N, F) in the order of ``features`` (or one
        (F,) row -> a 0-d array)."""
        z = (np.asarray(x, dtype=np.float64) - self.mean) / self.scale
        z = np.where(np.isfinite(z), z, 0.0)  # a feature not measured counts as the mean
        logit = z @ np.asarray(self.coef) + self.intercept
        return 1.0 / (1.0 + np.exp(-logit))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(asdict(self), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path = DEFAULT_PATH) -> "ConfidenceModel | None":
        """The model at ``path``, or None when there is none (the caller falls back)."""
        p = Path(path)
        if not p.exists():
            return None
        data = json.loads(p.read_text())
        data["features"] = tuple(data["features"])
        return cls(**data)


def fit(x: NDArray, y: NDArray, l2: float = 1e-2, info: dict | None = None,
        features: tuple[str, ...] = FEATURES) -> ConfidenceModel:
    """Fit the logistic model to feature rows ``x`` (N, F) (the columns named ``features``)
    and labels ``y`` (N,) in {0, 1} by minimising the mean log-loss plus ``l2`` times the
    squared coefficients. NaN entries (not measured) count as their column's mean."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if len(np.unique(y)) < 2:
        raise ValueError("fitting the confidence needs both successes and failures")
    measured = np.isfinite(x)
    count = np.maximum(measured.sum(axis=0), 1)
    mean = np.where(measured, x, 0.0).sum(axis=0) / count  # over the measured values; 0 when none is
    scale = np.sqrt(np.where(measured, (x - mean) ** 2, 0.0).sum(axis=0) / count)
    scale = np.where(scale > 1e-9, scale, 1.0)
    z = np.where(measured, (x - mean) / scale, 0.0)  # a feature not measured counts as the mean

    def loss(theta):
        w, b = theta[:-1], theta[-1]
        logits = z @ w + b
        value = np.mean(np.logaddexp(0.0, logits) - y * logits) + l2 * w @ w
        p = 1.0 / (1.0 + np.exp(-logits))
        grad = np.concatenate([z.T @ (p - y) / len(y) + 2 * l2 * w, [np.mean(p - y)]])
        return value, grad

    sol = minimize(loss, np.zeros(x.shape[1] + 1), jac=True, method="L-BFGS-B")
    return ConfidenceModel(sol.x[:-1].tolist(), float(sol.x[-1]), mean.tolist(), scale.tolist(),
                           tuple(features), info or {})


def precision_recall(p: NDArray, y: NDArray, threshold: float = THRESHOLD) -> tuple[float, float]:
    """Precision and recall of ``p >= threshold`` against the labels ``y``."""
    called = np.asarray(p) >= threshold
    y = np.asarray(y, dtype=bool)
    precision = float((called & y).sum() / called.sum()) if called.any() else float("nan")
    recall = float((called & y).sum() / y.sum()) if y.any() else float("nan")
    return precision, recall


def reliability(p: NDArray, y: NDArray, bins: int = 10) -> list[dict]:
    """Per probability bin: its range, count, mean predicted probability and observed rate."""
    p, y = np.asarray(p), np.asarray(y, dtype=np.float64)
    out = []
    for k in range(bins):
        lo, hi = k / bins, (k + 1) / bins
        m = (p >= lo) & ((p < hi) if k < bins - 1 else (p <= hi))
        if m.any():
            out.append({"lo": lo, "hi": hi, "n": int(m.sum()), "predicted": float(p[m].mean()),
                        "observed": float(y[m].mean())})
    return out


def alignment_evidence(source: IcpCloud, target: IcpCloud, T_final: NDArray, T_coarse: NDArray | None,
                       sensor_source: NDArray | None = None, sensor_target: NDArray | None = None) -> dict:
    """The geometric evidence of a final estimate ``T_final`` (4, 4, source into target): the
    :class:`Evidence` fields ``fine_fitness``, ``icp_shift`` (against ``T_coarse``, the RANSAC
    estimate; None when that is None), ``overlap_conditioning`` (:func:`yoho.icp.overlap_conditioning`)
    and ``free_space_conflict`` (with the sensors' positions in each cloud's frame, data units;
    None when either is None or far from its cloud, :func:`yoho.visibility.sensor_is_plausible`).
    The range images are of the clouds' 2-voxel ICP level."""
    fine = alignment_fitness(source, target, T_final, distance_voxels=1.0)[0]
    shift = None
    pts = source.points[-1][:: max(1, len(source.points[-1]) // 2000)]
    if T_coarse is not None and len(pts):
        moved = apply_transform(T_final, pts) - apply_transform(np.asarray(T_coarse), pts)
        shift = float(np.sqrt(np.mean(np.sum(moved ** 2, axis=1))))
    conflict = None
    level = 1  # the 2-voxel grid of yoho.icp.LEVELS
    ps, pt = source.points[level], target.points[level]
    if (sensor_source is not None and sensor_target is not None and sensor_is_plausible(ps, sensor_source)
            and sensor_is_plausible(pt, sensor_target)):
        ss, st = np.asarray(sensor_source, np.float64), np.asarray(sensor_target, np.float64)
        T = make_transform(np.eye(3), -st) @ np.asarray(T_final) @ make_transform(np.eye(3), ss)  # about the sensors
        seen, bad = free_space_conflict(RangeImage.of_scan(pt - st), pt - st, RangeImage.of_scan(ps - ss), ps - ss, T,
                                        MARGIN_VOXELS * source.voxel_size)
        conflict = bad / seen if seen else None
    return {"fine_fitness": float(fine), "icp_shift": shift, "free_space_conflict": conflict,
            "overlap_conditioning": overlap_conditioning(source, target, T_final)}


_LOADED: dict[str, ConfidenceModel | None] = {}
MODEL_ENV = "YOHO_CONFIDENCE_MODEL"
"""An environment variable naming a model file (``ConfidenceModel.save``) that replaces the
shipped mutual-matching model: how ``benchmarks/folds.py --confidence-folds`` judges each
development scene with the model fitted without it (its worker processes inherit it)."""


def shipped_model(matching: str = "mutual", second: bool = False) -> ConfidenceModel | None:
    """The shipped model for registrations on ``matching`` correspondences (loaded once a path),
    or None when the package has none; for mutual matching the file ``YOHO_CONFIDENCE_MODEL``
    names, when set. ``second``: the registrations matched two networks' descriptors
    (:data:`SECOND_MODEL_PATH`, where the package has it)."""
    override = os.environ.get(MODEL_ENV) if matching == "mutual" else None
    if override and not Path(override).is_file():
        raise InputError(f"{MODEL_ENV}={override}: no such confidence model file")
    if not override and second and matching == "mutual" and SECOND_MODEL_PATH.is_file():
        return _load(SECOND_MODEL_PATH)
    return _load(override or MODEL_PATHS[matching])


def merge_model(matching: str = "mutual") -> ConfidenceModel | None:
    """The model the merge judges its registrations on ``matching`` correspondences by
    (:data:`MERGE_MODEL_PATHS`; loaded once), or None when the package has none."""
    return _load(MERGE_MODEL_PATHS[matching])


def _load(path: str | Path) -> ConfidenceModel | None:
    key = str(path)
    if key not in _LOADED:
        _LOADED[key] = ConfidenceModel.load(path)
    return _LOADED[key]


@dataclass
class Assessment:
    """How far to trust one registration: ``confidence`` in [0, 1], ``confident`` when it
    reaches the model's threshold (:data:`THRESHOLD` without a model), and a one-line
    ``message`` with the reason when it does not."""

    confidence: float
    confident: bool
    message: str


def assess(evidence: Evidence, voxel_size: float, model: ConfidenceModel | None = None,
           min_inliers: int = 10, matching: str = "mutual", second: bool = False) -> Assessment:
    """The calibrated confidence of a registration (``model`` defaults to the shipped one of the
    ``matching`` its correspondences came from, and of two networks' matches with ``second``;
    with no model at all, the plain rule ``num_inliers >= min_inliers`` gives 0 or 1)."""
    model = model or shipped_model(matching, second)
    e = evidence
    ratio = e.num_inliers / e.num_correspondences if e.num_correspondences else 0.0
    if model is None:
        p = float(e.num_inliers >= min_inliers)
    else:
        p = float(model.predict(feature_vector(e, voxel_size, model.features)))
    if p >= (model.threshold if model is not None else THRESHOLD):
        return Assessment(p, True, "")
    why = []
    if e.num_inliers < min_inliers:
        why.append(f"only {e.num_inliers} of {e.num_correspondences} correspondences agree")
    if e.icp_fitness < 0.1:
        why.append(f"only {100 * e.icp_fitness:.0f} % of the source lies on the target after alignment")
    reason = "; ".join(why) or (f"weak evidence ({e.num_inliers} inliers, ratio {ratio:.3f}, "
                                f"ICP fitness {e.icp_fitness:.2f})")
    return Assessment(p, False, f"low confidence ({p:.2f}): {reason}; the clouds may not overlap, "
                                "or the voxel size may not suit the data")
