"""A calibrated failure signal: the probability that a registration is correct.

A logistic model on a few numbers every registration has: the RANSAC inliers and inlier
ratio, and the ICP fitness (fraction of the source within 2 voxels of the target) and residual
of the final estimate. It is fitted by ``benchmarks/fit_confidence.py`` on development pairs
(positives and negatives: failed pairs, non-overlapping pairs and pairs from different
scenes) and shipped beside the weights as ``weights/confidence.json``, which records the
weights' sha1 it was fitted for.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

FEATURES = ("log_inliers", "inlier_ratio", "icp_fitness", "icp_rmse_voxels")
DEFAULT_PATH = Path(__file__).parent / "weights" / "confidence.json"
THRESHOLD = 0.5  # confident when the probability reaches this


def feature_vector(num_inliers: float, inlier_ratio: float, icp_fitness: float, icp_rmse: float,
                   voxel_size: float) -> NDArray[np.float64]:
    """The model's inputs, (4,): log(1 + inliers), inlier ratio, ICP fitness, ICP RMSE in voxels
    (a missing residual, no overlap at all, counts as 2 voxels, the correspondence gate)."""
    rmse = icp_rmse / voxel_size if icp_rmse is not None and np.isfinite(icp_rmse) else 2.0
    return np.array([np.log1p(num_inliers), inlier_ratio, icp_fitness, rmse], dtype=np.float64)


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
        """Probabilities (N,) for feature rows (N, 4) (or one (4,) row -> a 0-d array)."""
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


def fit(x: NDArray, y: NDArray, l2: float = 1e-2, info: dict | None = None) -> ConfidenceModel:
    """Fit the logistic model to feature rows ``x`` (N, 4) and labels ``y`` (N,) in {0, 1}
    by minimising the mean log-loss plus ``l2`` times the squared coefficients."""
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
                           FEATURES, info or {})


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


def assess(num_inliers: int, num_correspondences: int, icp_fitness: float, icp_rmse: float | None,
           voxel_size: float, model: ConfidenceModel | None = None, min_inliers: int = 10) -> Assessment:
    """The calibrated confidence of a registration (``model`` defaults to the shipped one; with
    no model at all, the plain rule ``num_inliers >= min_inliers`` gives 0 or 1)."""
    model = model or shipped_model()
    ratio = num_inliers / num_correspondences if num_correspondences else 0.0
    if model is None:
        p = float(num_inliers >= min_inliers)
    else:
        p = float(model.predict(feature_vector(num_inliers, ratio, icp_fitness, icp_rmse, voxel_size)))
    if p >= THRESHOLD:
        return Assessment(p, True, "")
    why = []
    if num_inliers < min_inliers:
        why.append(f"only {num_inliers} of {num_correspondences} correspondences agree")
    if icp_fitness < 0.1:
        why.append(f"only {100 * icp_fitness:.0f} % of the source lies on the target after alignment")
    reason = "; ".join(why) or (f"weak evidence ({num_inliers} inliers, ratio {ratio:.3f}, "
                                f"ICP fitness {icp_fitness:.2f})")
    return Assessment(p, False, f"low confidence ({p:.2f}): {reason}; the clouds may not overlap, "
                                "or the voxel size may not suit the data")
