"""Vectorised, seeded RANSAC estimators over putative correspondences.

* ``ransac_triplets``: classic 3-point RANSAC (uniform triplets, Kabsch per triplet).
* ``ransac_coarse_verified`` (YOHO-C): triplets drawn only among correspondences that share
  the same coarse rotation (group element).
* ``ransac_one_shot`` (YOHO-O): one correspondence per hypothesis, R = R_r, t = q - R p.

Every estimator scores hypotheses by the number of correspondences within
``inlier_threshold`` (metres), refits its ``REFIT_TOP`` best by iterated least squares on their inliers
(:func:`refine_on_inliers`) and keeps the refit with the most inliers; given an
:class:`OverlapVerifier` (the two clouds), the one with the most inliers times its
:meth:`OverlapVerifier.score`: the fraction of the source cloud it lays onto the target, lowered
where it puts either cloud into free space the other's sensor saw through. The refits far from
the one kept are there on request (:meth:`RansacResult.alternatives`), for a caller that judges
them otherwise (:func:`yoho.pipeline.judge`: by the calibrated confidence after ICP).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from yoho.geometry import kabsch, make_transform, rotation_error_deg
from yoho.pointops import capped_subset
from yoho.visibility import RangeImage, free_space_conflict

VERIFY_SOURCE_POINTS = 5000  # source points an OverlapVerifier tests (a seeded subset)


@dataclass
class RansacResult:
    """T_target_source, the inlier mask over correspondences, and search statistics.

    ``runner_up`` is the most inliers of a hypothesis far from the result (its rotation more
    than ``FAR_ROTATION_DEG`` away, or the correspondences' centroid moved more than
    ``FAR_THRESHOLDS`` inlier thresholds apart): a second, different answer that the data
    nearly supports as well makes the result ambiguous."""

    T_target_source: NDArray[np.float64]
    inliers: NDArray[np.bool_]
    num_hypotheses: int
    runner_up: int = 0
    rotation_agreement: float | None = None  # YOHO-O: see ransac_one_shot
    _others: Callable[[int], list[RansacResult]] | None = field(default=None, repr=False, compare=False)

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())

    def alternatives(self, k: int) -> list[RansacResult]:
        """Up to ``k`` more of the refits (the ``refine_top`` best hypotheses refitted), each far
        from the result and from the ones before it (as
        ``runner_up`` means far), the best-scoring first: what :func:`yoho.pipeline.register`
        judges when the result is not confident. Scored only when asked for; each has its own
        ``runner_up`` and ``rotation_agreement``."""
        return self._others(k) if self._others is not None and k > 0 else []


def count_inliers(rotations: NDArray, translations: NDArray, source: NDArray, target: NDArray,
                  threshold: float, chunk: int = 2048) -> NDArray[np.int64]:
    """Inlier counts of H hypotheses ((H, 3, 3), (H, 3)) over C correspondences ((C, 3) each).

    Expands ||R p + t - q||^2 = |p|^2 + |q|^2 + |t|^2 + 2 p.(R^T t) - 2 t.q - 2 <R, q p^T>,
    so that all H x C squared residuals come from one (H, 17) @ (17, C) product (the two
    squared-norm terms ride along as a column of ones on either side), leaving a single
    comparison pass over the residuals. Points are centred first (which shifts t) to keep the
    expansion well conditioned; everything stays float64.
    """
    p_mean, q_mean = source.mean(axis=0), target.mean(axis=0)
    p = np.asarray(source, np.float64) - p_mean
    q = np.asarray(target, np.float64) - q_mean
    rot = np.asarray(rotations, np.float64)
    t = np.asarray(translations, np.float64) + rot @ p_mean - q_mean
    ones = np.ones((len(p), 1))
    per_corr = np.ascontiguousarray(np.concatenate(
        [np.einsum("ci,cj->cij", q, p).reshape(-1, 9), p, q,
         ((p * p).sum(axis=1) + (q * q).sum(axis=1))[:, None], ones], axis=1).T)  # (17, C)
    thr2 = threshold * threshold
    counts = np.empty(len(rot), dtype=np.int64)
    for s in range(0, len(rot), chunk):
        r, tt = rot[s:s + chunk], t[s:s + chunk]
        per_hyp = np.concatenate([-2.0 * r.reshape(-1, 9), 2.0 * np.einsum("hji,hj->hi", r, tt), -2.0 * tt,
                                  np.ones((len(r), 1)), (tt * tt).sum(axis=1)[:, None]], axis=1)  # (h, 17)
        counts[s:s + chunk] = np.count_nonzero(per_hyp @ per_corr < thr2, axis=1)
    return counts


def refine_on_inliers(T: NDArray, source: NDArray, target: NDArray, threshold: float,
                      rounds: int = 3, widen: float = 1.0
                      ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Least-squares refits on the inliers of T (a local optimisation of one hypothesis).

    The refit thresholds shrink geometrically from ``widen * threshold`` to ``threshold`` over
    ``rounds`` refits, then ``rounds`` more at ``threshold``: a wider first refit lets a roughly
    right hypothesis (a one-shot rotation a few degrees off) gather the true inliers it just
    misses. The refit with the most inliers at ``threshold`` is kept (the first on ties).

    Returns:
        T_target_source (4, 4) and its inlier mask at ``threshold``.
    """
    best_T, best_inliers = T, _inlier_mask(T, source, target, threshold)
    current, last = T, None  # last: (threshold, support) of the previous refit
    for thr in np.concatenate([np.geomspace(widen, 1.0, rounds), np.ones(rounds)]) * threshold:
        support = _inlier_mask(current, source, target, thr)
        if support.sum() < 3:
            break
        if last is not None and last[0] == thr and np.array_equal(last[1], support):
            break  # a fixed point: this refit would repeat the last one, and so would the rest
        last = (thr, support)
        current = kabsch(source[support], target[support])
        inliers = _inlier_mask(current, source, target, threshold)
        if inliers.sum() > best_inliers.sum():
            best_T, best_inliers = current, inliers
    return best_T, best_inliers


def _inlier_mask(T: NDArray, source: NDArray, target: NDArray, threshold: float) -> NDArray[np.bool_]:
    d = np.linalg.norm(source @ T[:3, :3].T + T[:3, 3] - target, axis=1)
    return d < threshold


FAR_ROTATION_DEG = 15.0
FAR_THRESHOLDS = 5.0


def runner_up_inliers(rotations: NDArray, translations: NDArray, counts: NDArray, T: NDArray,
                      source: NDArray, threshold: float) -> int:
    """The most inliers (``counts`` (H,)) among hypotheses (H, 3, 3), (H, 3) far from T (see
    :class:`RansacResult`); 0 when none is far."""
    if len(rotations) == 0:
        return 0
    far = _far(rotations, translations, T, source.mean(axis=0), threshold)
    return int(counts[far].max()) if far.any() else 0


def _far(rotations: NDArray, translations: NDArray, T: NDArray, centre: NDArray, threshold: float
         ) -> NDArray[np.bool_]:
    """(H,) whether each hypothesis (H, 3, 3), (H, 3) is far from T (4, 4): its rotation more
    than ``FAR_ROTATION_DEG`` away, or ``centre`` (3,) moved more than ``FAR_THRESHOLDS`` x
    ``threshold`` from where T puts it."""
    angle = rotation_error_deg(rotations, T[:3, :3])
    moved = rotations @ centre + translations - (T[:3, :3] @ centre + T[:3, 3])
    return (angle > FAR_ROTATION_DEG) | (np.linalg.norm(moved, axis=1) > FAR_THRESHOLDS * threshold)


REFIT_WIDEN = 3.0
"""First-refit threshold of the local optimisation, in multiples of the inlier threshold
(chosen on the validation scene: 1, 2 and 3 were tried; 3 helped YOHO-O on 3DLoMatch most)."""


REFIT_TOP = 50
"""Hypotheses refitted (the most inliers first), of which :func:`_best` keeps one (10 before
2026-12-24; 10, 20, 30 and 50 tried on the development scenes' YOHO-O records, TRAINING.md)."""

FREE_SPACE_WEIGHT = 4.0
"""How much a hypothesis's free-space conflict lowers its score (:meth:`OverlapVerifier.score`):
times max(0, 1 - FREE_SPACE_WEIGHT x conflict). Chosen on one development scene's 3DLoMatch pairs
(kitchen, its fold model; 1, 2 and 4 tried), then checked on the other three (TRAINING.md)."""


class OverlapVerifier:
    """The fraction of a source cloud that a transform lays within ``distance`` of a target cloud,
    and, given the sensors, how much of either cloud it puts into the other's free space.

    Args:
        source_cloud: (M, 3) source points (a seeded subset of ``VERIFY_SOURCE_POINTS`` is tested).
        target_cloud: (M', 3) target points.
        distance: how near a target point must be (data units; 2 voxels in the pipeline).
        sensors: (sensor of the source, sensor of the target), each (3,) in its cloud's frame,
            or None: the free-space test (:mod:`yoho.visibility`) is then left out.
        margin: the free-space test's margin (data units); needed with ``sensors``.
    """

    def __init__(self, source_cloud: NDArray, target_cloud: NDArray, distance: float,
                 sensors: tuple[NDArray, NDArray] | None = None, margin: float | None = None):
        src = np.asarray(source_cloud, np.float64)
        tgt = np.asarray(target_cloud, np.float64)
        self.source = src[capped_subset(len(src), VERIFY_SOURCE_POINTS)]
        self.tree = cKDTree(tgt)
        self.distance = float(distance)
        self._free_space = None
        if sensors is not None and len(src) and len(tgt):
            if margin is None:
                raise ValueError("OverlapVerifier: the free-space test needs a margin")
            ss, st = (np.asarray(c, np.float64) for c in sensors)
            # both clouds about their sensors; T_target_source becomes T' = T(-st) T T(ss)
            src_s, tgt_s = src - ss, tgt - st
            self._free_space = (RangeImage.of_scan(tgt_s), tgt_s[capped_subset(len(tgt_s), VERIFY_SOURCE_POINTS)],
                                RangeImage.of_scan(src_s), src_s[capped_subset(len(src_s), VERIFY_SOURCE_POINTS)],
                                ss, st, float(margin))

    def __call__(self, T: NDArray) -> float:
        """Overlap fraction in [0, 1] of T_target_source (4, 4); 0 for an empty cloud."""
        if len(self.source) == 0 or self.tree.n == 0:
            return 0.0
        moved = self.source @ T[:3, :3].T + T[:3, 3]
        dist, _ = self.tree.query(moved, distance_upper_bound=self.distance)
        return float(np.isfinite(dist).mean())

    def conflict(self, T: NDArray) -> float | None:
        """Of the tested points of either cloud that land where the other's sensor looked, the
        fraction T_target_source (4, 4) puts into its free space; None without sensors, 0 when
        none lands in view."""
        if self._free_space is None:
            return None
        image_t, pts_t, image_s, pts_s, ss, st, margin = self._free_space
        T_about = np.asarray(T, np.float64).copy()
        T_about[:3, 3] = T_about[:3, :3] @ ss + T_about[:3, 3] - st
        seen, bad = free_space_conflict(image_t, pts_t, image_s, pts_s, T_about, margin)
        return bad / seen if seen else 0.0

    def score(self, T: NDArray) -> float:
        """What a hypothesis's inlier count is weighed by: the overlap fraction, times
        max(0, 1 - ``FREE_SPACE_WEIGHT`` x :meth:`conflict`) when the sensors are known."""
        overlap = self(T)
        conflict = self.conflict(T)
        return overlap if conflict is None else overlap * max(0.0, 1.0 - FREE_SPACE_WEIGHT * conflict)


def _best(rotations, translations, source, target, threshold, refine_top: int = REFIT_TOP,
          verify: OverlapVerifier | None = None) -> RansacResult:
    """Refit the ``refine_top`` best-scoring hypotheses on their inliers; keep the best refit.

    Each refit is a local optimisation (:func:`refine_on_inliers`, first with a wider
    threshold). Refitting runners-up as well as the winner costs little and rescues cases
    where a slightly wrong hypothesis has the most inliers but another refits better.
    The best refit has the most inliers, or with ``verify`` the most inliers x
    :meth:`OverlapVerifier.score` (a wrong pose that gathers chance inliers among the
    correspondences lays little of the source cloud onto the target, or lays it into space the
    target's sensor saw through).
    """
    if len(rotations) == 0:
        return _empty(len(source))
    counts = count_inliers(rotations, translations, source, target, threshold)
    order = np.argsort(-counts, kind="stable")[:refine_top]  # ties: first hypothesis first
    refits = [refine_on_inliers(make_transform(rotations[k], translations[k]), source, target, threshold,
                                widen=REFIT_WIDEN) for k in order]
    n_inliers = np.array([inliers.sum() for _, inliers in refits])
    # The highest score wins, the first refit on ties. A score is at most the refit's inlier
    # count, so the refits are scored from the most inliers down, until none left can win;
    # refits that converged to the same pose (many do) are scored once.
    best, best_score = 0, -1.0
    scored: dict[bytes, float] = {}
    for i in np.argsort(-n_inliers, kind="stable"):
        if n_inliers[i] < best_score:
            break
        if n_inliers[i] == best_score and i > best:
            continue  # it could at most tie, and it comes later
        key = refits[i][0].tobytes()
        if key not in scored:
            scored[key] = n_inliers[i] * (verify.score(refits[i][0]) if verify is not None else 1.0)
        score = scored[key]
        if score > best_score or (score == best_score and i < best):
            best, best_score = int(i), score
    T, inliers = refits[best]
    runner_up = runner_up_inliers(rotations, translations, counts, T, source, threshold)

    def others(k: int) -> list[RansacResult]:
        for i, (T_i, _) in enumerate(refits):  # every refit scored now (the search above stopped early)
            key = T_i.tobytes()
            if key not in scored:
                scored[key] = n_inliers[i] * (verify.score(T_i) if verify is not None else 1.0)
        scores = np.array([scored[T_i.tobytes()] for T_i, _ in refits])
        heads = [refits[best][0]]
        out = []
        centre = source.mean(axis=0)
        for i in np.argsort(-scores, kind="stable"):  # ties: the first refit first
            T_i, inliers_i = refits[i]
            if len(out) == k or scores[i] <= 0:
                break
            if all(_far(T_i[None, :3, :3], T_i[None, :3, 3], H, centre, threshold)[0] for H in heads):
                heads.append(T_i)
                out.append(RansacResult(T_i, inliers_i, len(rotations), runner_up_inliers(
                    rotations, translations, counts, T_i, source, threshold)))
        return out

    return RansacResult(T, inliers, len(rotations), runner_up, _others=others)


def _empty(n: int) -> RansacResult:
    return RansacResult(np.eye(4), np.zeros(n, dtype=bool), 0)


def _triplets_kabsch(source, target, triplets):
    T = kabsch(source[triplets], target[triplets])
    return T[:, :3, :3], T[:, :3, 3]


def triplet_hypotheses(source: NDArray, target: NDArray, iters: int, seed: int = 0
                       ) -> tuple[NDArray, NDArray]:
    """The hypotheses of classic RANSAC, in draw order: rotations (H, 3, 3) and translations
    (H, 3) of ``iters`` uniform 3-correspondence Kabsch fits (H = 0 for fewer than 3)."""
    c = len(source)
    if c < 3:
        return np.zeros((0, 3, 3)), np.zeros((0, 3))
    triplets = _distinct_triplets(np.random.default_rng(seed), c, iters)
    return _triplets_kabsch(source, target, triplets)


def ransac_triplets(source: NDArray, target: NDArray, threshold: float, iters: int = 1000,
                    seed: int = 0, verify: OverlapVerifier | None = None,
                    refine_top: int = REFIT_TOP) -> RansacResult:
    """Classic RANSAC: ``iters`` random 3-correspondence hypotheses.

    Args:
        source, target: (C, 3) corresponding points (metres).
        threshold: inlier distance (metres).
        refine_top: hypotheses refitted, of which one is kept (:func:`_best`).
    """
    if len(source) < 3:
        return _empty(len(source))
    return _best(*triplet_hypotheses(source, target, iters, seed), source, target, threshold, refine_top, verify)


def _distinct_triplets(rng: np.random.Generator, n: int, count: int) -> NDArray[np.int64]:
    """(count, 3) index triplets with three distinct entries each, drawn from range(n)."""
    a = rng.integers(0, n, size=count)
    b = (a + rng.integers(1, n, size=count)) % n
    c = rng.integers(0, n - 2, size=count)
    # Map c into range(n) minus {a, b}: skip past the smaller, then the larger, of a and b.
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    c = c + (c >= lo)
    c = c + (c >= hi)
    return np.stack([a, b, c], axis=1)


def coarse_verified_hypotheses(source: NDArray, target: NDArray, coarse_index: NDArray, iters: int,
                               seed: int = 0) -> tuple[NDArray, NDArray]:
    """The hypotheses of YOHO-C, in draw order: Kabsch fits (H, 3, 3), (H, 3) of triplets whose
    three correspondences share one coarse rotation ((C,) group indices ``coarse_index``);
    uniform triplets when no rotation has 3 correspondences."""
    rng = np.random.default_rng(seed)
    groups = [np.flatnonzero(coarse_index == g) for g in np.unique(coarse_index)]
    groups = [m for m in groups if len(m) >= 3]
    if not groups:
        return triplet_hypotheses(source, target, iters, seed)
    sizes = np.array([len(m) for m in groups], dtype=np.float64)
    # Pick a group with probability proportional to its size (as drawing a first member would).
    choice = rng.choice(len(groups), size=iters, p=sizes / sizes.sum())
    triplets = np.empty((iters, 3), dtype=np.int64)
    for gi in np.unique(choice):
        rows = np.flatnonzero(choice == gi)
        members = groups[gi]
        local = _distinct_triplets(rng, len(members), len(rows))
        triplets[rows] = members[local]
    return _triplets_kabsch(source, target, triplets)


def ransac_coarse_verified(source: NDArray, target: NDArray, coarse_index: NDArray,
                           threshold: float, iters: int = 1000, seed: int = 0,
                           verify: OverlapVerifier | None = None, refine_top: int = REFIT_TOP) -> RansacResult:
    """YOHO-C: triplets whose three correspondences share one coarse rotation.

    Args:
        coarse_index: (C,) group index of each correspondence's coarse rotation.
        refine_top: hypotheses refitted, of which one is kept (:func:`_best`).
    """
    if len(source) < 3:
        return _empty(len(source))
    return _best(*coarse_verified_hypotheses(source, target, coarse_index, iters, seed),
                 source, target, threshold, refine_top, verify)


def one_shot_hypotheses(source: NDArray, target: NDArray,
                        rotations: NDArray | Callable[[NDArray], NDArray], iters: int,
                        seed: int = 0) -> tuple[NDArray, NDArray]:
    """The hypotheses of YOHO-O, in draw order: for at most ``iters`` correspondences (all of
    them, in order, if there are no more), R = R_r and t = q - R p; (H, 3, 3), (H, 3).

    Args:
        rotations: (C, 3, 3) refined rotation R_r of each correspondence (source -> target), or
            a function from (H,) correspondence indices to their (H, 3, 3) rotations, so that
            only the sampled correspondences pay for the rotation regressor.
    """
    _, rot, trans = _one_shot(source, target, rotations, iters, seed)
    return rot, trans


def _one_shot(source, target, rotations, iters: int, seed: int) -> tuple[NDArray, NDArray, NDArray]:
    """(tried correspondence indices (H,): all of them, or a seeded ``iters``; rotations
    (H, 3, 3); translations (H, 3))."""
    c = len(source)
    pick = np.arange(c) if c <= iters else np.sort(np.random.default_rng(seed).choice(c, size=iters, replace=False))
    if len(pick) == 0:
        return pick, np.zeros((0, 3, 3)), np.zeros((0, 3))
    rot = rotations(pick) if callable(rotations) else rotations[pick]
    return pick, rot, target[pick] - np.einsum("hij,hj->hi", rot, source[pick])


def ransac_one_shot(source: NDArray, target: NDArray,
                    rotations: NDArray | Callable[[NDArray], NDArray], threshold: float,
                    iters: int = 1000, seed: int = 0, verify: OverlapVerifier | None = None,
                    refine_top: int = REFIT_TOP) -> RansacResult:
    """YOHO-O: each hypothesis is one correspondence with its refined rotation
    (:func:`one_shot_hypotheses`); at most ``iters`` correspondences are tried, and
    ``refine_top`` of them refitted (:func:`_best`)."""
    if len(source) == 0:
        return _empty(0)
    pick, rot, trans = _one_shot(source, target, rotations, iters, seed)
    res = _best(rot, trans, source, target, threshold, refine_top, verify)
    _set_agreement(res, pick, rot)
    others = res._others
    if others is not None:
        def with_agreement(k: int) -> list[RansacResult]:
            alts = others(k)
            for alt in alts:
                _set_agreement(alt, pick, rot)
            return alts

        res._others = with_agreement
    return res


def _set_agreement(res: RansacResult, pick: NDArray, rot: NDArray) -> None:
    """YOHO-O's own signal, free here: of the sampled correspondences ``pick`` (H,) that are
    inliers of ``res``, the fraction whose own rotation (their hypothesis', ``rot`` (H, 3, 3))
    agrees with the result's (0 when none is an inlier)."""
    own = res.inliers[pick]
    res.rotation_agreement = (float(np.mean(rotation_error_deg(rot[own], res.T_target_source[:3, :3]) <= AGREEMENT_DEG))
                              if own.any() else 0.0)


AGREEMENT_DEG = 20.0
"""A correspondence's own rotation agrees with a transform's when within this angle."""
