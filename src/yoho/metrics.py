"""The 3DMatch / 3DLoMatch evaluation protocol (Zeng et al. 2017; Huang et al. 2021).

Conventions: gt.log pair ``i j`` holds T with x_i = T x_j, so the *source* is fragment j and
the *target* is fragment i, and T = T_target_source.

* Inlier ratio (IR): fraction of putative correspondences (p_k in source, q_k in target) with
  ||T_gt p_k - q_k|| < tau1 = 0.1 m.
* Feature matching recall (FMR): fraction of pairs with IR > tau2 = 0.05.
* Registration recall (RR): with dT = T_gt^-1 T_est and e = [t; -q_xyz] (q the unit
  quaternion of dT's rotation, w >= 0), a pair succeeds when e^T Info e / Info[0,0] <= 0.2^2.
  Only pairs with j - i > 1 count.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from yoho.geometry import (apply_transform, invert_transform, matrix_to_quaternion, rotation_error_deg,
                           transform_errors, translation_error)

INLIER_DISTANCE_M = 0.1  # tau1
FMR_INLIER_RATIO = 0.05  # tau2
RMSE_THRESHOLD_M = 0.2  # tau_r; the test is on its square
HYPOTHESIS_RRE_DEG = 15.0  # a "correct" RANSAC hypothesis (paper Fig. 9)
HYPOTHESIS_RTE_M = 0.3


def correct_matches(
    source_points: NDArray, target_points: NDArray, T_target_source: NDArray,
    threshold: float = INLIER_DISTANCE_M,
) -> NDArray[np.bool_]:
    """(K,) mask of the correspondences (rows of (K, 3) arrays) within ``threshold`` (metres)
    under the GT: the matches the inlier ratio counts as correct."""
    src = np.asarray(source_points, dtype=np.float64).reshape(-1, 3)
    tgt = np.asarray(target_points, dtype=np.float64).reshape(-1, 3)
    return np.linalg.norm(apply_transform(T_target_source, src) - tgt, axis=1) < threshold


def inlier_ratio(
    source_points: NDArray, target_points: NDArray, T_target_source: NDArray,
    threshold: float = INLIER_DISTANCE_M,
) -> float:
    """Fraction of correspondences (rows of (K, 3) arrays) within ``threshold`` under the GT.

    Returns 0.0 for an empty correspondence set.
    """
    ok = correct_matches(source_points, target_points, T_target_source, threshold)
    return float(np.mean(ok)) if len(ok) else 0.0


def feature_match_recall(inlier_ratios: NDArray, threshold: float = FMR_INLIER_RATIO) -> float:
    """Fraction of pairs whose inlier ratio exceeds ``threshold`` (NaN for no pairs)."""
    ir = np.asarray(inlier_ratios, dtype=np.float64)
    return float(np.mean(ir > threshold)) if len(ir) else float("nan")


def transformation_rmse_sq(T_est: NDArray, T_gt: NDArray, information: NDArray) -> float:
    """The 3DMatch squared-RMSE proxy e^T Info e / Info[0, 0] of an estimate (in m^2)."""
    delta = invert_transform(T_gt) @ np.asarray(T_est, dtype=np.float64)
    q = matrix_to_quaternion(delta[:3, :3])
    e = np.concatenate([delta[:3, 3], -q[1:]])
    info = np.asarray(information, dtype=np.float64)
    return float(e @ info @ e / info[0, 0])


def information_matrix(points: NDArray) -> NDArray[np.float64]:
    """The 3DMatch information block (6, 6) of a pair from the points of its overlap (N, 3),
    metres, in the *target* fragment's frame (the points of fragment i that fragment j covers):
    sum over the points p of A^T A with A = [I, -[p]x], so that e^T Info e / Info[0, 0] is the
    mean of |A e|^2, the squared RMSE proxy of :func:`transformation_rmse_sq`. Info[0, 0] = N.
    Built as the gt.info files of 3DMatch are (their RMSE proxies agree to a few per cent on
    the development pairs: tests/test_metrics.py)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    skew = np.zeros((len(p), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -p[:, 2], p[:, 1], -p[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = p[:, 2], -p[:, 1], p[:, 0]
    a = np.concatenate([np.broadcast_to(np.eye(3), (len(p), 3, 3)), -skew], axis=2)  # (N, 3, 6)
    return np.einsum("nki,nkj->ij", a, a)


def information_is_scorable(information: NDArray | None) -> bool:
    """Whether a gt.info block can score a pair: finite, with a positive Info[0, 0] (the
    normaliser of :func:`transformation_rmse_sq`). A block of zeros, which one 3DLoMatch
    pair has, cannot: its RMSE would be 0 / 0."""
    if information is None:
        return False
    info = np.asarray(information, dtype=np.float64)
    return bool(info.shape == (6, 6) and np.isfinite(info).all() and info[0, 0] > 0)


def is_registration_success(T_est: NDArray, T_gt: NDArray, information: NDArray,
                            threshold: float = RMSE_THRESHOLD_M) -> bool:
    """True when the RMSE proxy is within ``threshold`` (metres), i.e. <= threshold^2."""
    return transformation_rmse_sq(T_est, T_gt, information) <= threshold ** 2


def counts_for_registration_recall(i: int, j: int) -> bool:
    """3DMatch counts only non-adjacent fragment pairs (j - i > 1) for RR."""
    return j - i > 1


def rre_rte(T_est: NDArray, T_gt: NDArray) -> tuple[float, float]:
    """Relative rotation error (degrees) and translation error (metres) of one pair."""
    return transform_errors(T_est, T_gt)


def first_correct_hypothesis(rotations: NDArray, translations: NDArray, T_gt: NDArray,
                             max_rre_deg: float = HYPOTHESIS_RRE_DEG,
                             max_rte: float = HYPOTHESIS_RTE_M) -> int | None:
    """How many hypotheses (in draw order) it takes to reach the first correct one.

    Args:
        rotations, translations: (H, 3, 3) and (H, 3) hypotheses T_target_source, as drawn.
        T_gt: (4, 4) ground truth. A hypothesis is correct within ``max_rre_deg`` degrees and
            ``max_rte`` (metres) of it.
    Returns:
        The 1-based count of the first correct hypothesis, or None when none is correct.
    """
    T_gt = np.asarray(T_gt, np.float64)
    ok = ((rotation_error_deg(rotations, T_gt[:3, :3]) < max_rre_deg)
          & (translation_error(translations, T_gt[:3, 3]) < max_rte))
    hits = np.flatnonzero(ok)
    return int(hits[0]) + 1 if len(hits) else None


def paired_bootstrap(differences: NDArray, strata: NDArray | None = None, *, n_boot: int = 10_000,
                     level: float = 0.95, seed: int = 0, per_stratum: bool = False) -> tuple[float, float, float]:
    """The mean of per-item paired differences and its bootstrap percentile interval.

    Args:
        differences: (P,) one item's figure under recipe B minus under recipe A (for example a
            pair's success rate over seeds), NaN-free.
        strata: (P,) labels (e.g. the held-out scene): each bootstrap draw resamples the items of
            every stratum within it, with replacement, so every fold keeps its size. None: one
            stratum.
        n_boot: bootstrap draws; level: the interval's coverage; seed: seeds the draws.
        per_stratum: the mean of the strata's means (every stratum weighs the same, as a mean
            over scenes does) instead of the mean over items.
    Returns:
        (mean, low, high): the mean difference and the interval's ends, in the differences'
        units. An empty input gives three NaNs.
    """
    d = np.asarray(differences, dtype=np.float64).reshape(-1)
    if not np.isfinite(d).all():
        raise ValueError("paired_bootstrap: the differences hold NaN or inf")
    if len(d) == 0:
        return float("nan"), float("nan"), float("nan")
    labels = np.zeros(len(d), dtype=np.int64) if strata is None else np.unique(
        np.asarray(strata), return_inverse=True)[1].reshape(-1)
    if len(labels) != len(d):
        raise ValueError(f"paired_bootstrap: {len(labels)} strata for {len(d)} differences")
    rng = np.random.default_rng(seed)
    groups = np.unique(labels)
    sums = np.zeros(n_boot)
    for s in groups:
        part = d[labels == s]
        draws = part[rng.integers(0, len(part), size=(n_boot, len(part)))]
        sums += draws.mean(axis=1) if per_stratum else draws.sum(axis=1)
    means = sums / (len(groups) if per_stratum else len(d))
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(means, [tail, 1.0 - tail])
    point = np.mean([d[labels == s].mean() for s in groups]) if per_stratum else d.mean()
    return float(point), float(low), float(high)
