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
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

FEATURES = ("log_inliers", "inlier_ratio", "icp_fitness", "icp_rmse_voxels", "overlap",
            "log_inlier_spread_voxels", "runner_up_ratio", "rotation_agreement")
"""Every feature :func:`feature_vector` can compute; a model uses those it names."""
DEFAULT_PATH = Path(__file__).parent / "weights" / "confidence.json"
THRESHOLD = 0.5  # confident when the probability reaches this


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
    """

    num_inliers: int
    num_correspondences: int
    icp_fitness: float
    icp_rmse: float | None
    overlap: float = 0.0
    inlier_spread: float = 0.0
    runner_up: int = 0
    rotation_agreement: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def feature_vector(evidence: Evidence, voxel_size: float, names: tuple[str, ...] = FEATURES
                   ) -> NDArray[np.float64]:
    """The features ``names`` of a registration, (len(names),): log(1 + inliers), inlier ratio,
    ICP fitness, ICP RMSE in voxels (no overlap at all counts as 2 voxels, the correspondence
    gate), overlap, log(1 + inlier spread in voxels), runner-up / inliers (0 for no inliers)
    and rotation agreement."""
    e = evidence
    rmse = e.icp_rmse / voxel_size if e.icp_rmse is not None and np.isfinite(e.icp_rmse) else 2.0
    values = {"log_inliers": np.log1p(e.num_inliers),
              "inlier_ratio": e.num_inliers / e.num_correspondences if e.num_correspondences else 0.0,
              "icp_fitness": e.icp_fitness, "icp_rmse_voxels": rmse, "overlap": e.overlap,
              "log_inlier_spread_voxels": np.log1p(e.inlier_spread / voxel_size),
              "runner_up_ratio": min(e.runner_up / e.num_inliers, 1.0) if e.num_inliers else 1.0,
              "rotation_agreement": e.rotation_agreement}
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

    def predict(self, x: NDArray) -> NDArray[np.float64]:
        """Probabilities (N,) for feature rows (N, F) in the order of ``features`` (or one
        (F,) row -> a 0-d array)."""
        z = (np.asarray(x, dtype=np.float64) - self.mean) / self.scale @ np.asarray(self.coef) + self.intercept
        return 1.0 / (1.0 + np.exp(-z))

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
    squared coefficients."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if len(np.unique(y)) < 2:
        raise ValueError("fitting the confidence needs both successes and failures")
    mean, scale = x.mean(axis=0), np.maximum(x.std(axis=0), 1e-9)
    z = (x - mean) / scale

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


_LOADED: dict[str, ConfidenceModel | None] = {}


def shipped_model() -> ConfidenceModel | None:
    """The shipped model (loaded once), or None when the package has none."""
    if "default" not in _LOADED:
        _LOADED["default"] = ConfidenceModel.load(DEFAULT_PATH)
    return _LOADED["default"]


@dataclass
class Assessment:
    """How far to trust one registration: ``confidence`` in [0, 1], ``confident`` when it
    reaches :data:`THRESHOLD`, and a one-line ``message`` with the reason when it does not."""

    confidence: float
    confident: bool
    message: str


def assess(evidence: Evidence, voxel_size: float, model: ConfidenceModel | None = None,
           min_inliers: int = 10) -> Assessment:
    """The calibrated confidence of a registration (``model`` defaults to the shipped one; with
    no model at all, the plain rule ``num_inliers >= min_inliers`` gives 0 or 1)."""
    model = model or shipped_model()
    e = evidence
    ratio = e.num_inliers / e.num_correspondences if e.num_correspondences else 0.0
    if model is None:
        p = float(e.num_inliers >= min_inliers)
    else:
        p = float(model.predict(feature_vector(e, voxel_size, model.features)))
    if p >= THRESHOLD:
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
