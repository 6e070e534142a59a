"""Ablation (paper Table 4): invariance, group convolutions and the estimator, one at a time."""

from __future__ import annotations

import numpy as np

from evidence.harness import BENCHMARKS, Suite, fmt, main_run
from yoho.matching import mutual_nearest_neighbours
from yoho.methods import PairOutcome, make_method
from yoho.pipeline import coarse_rotations, overlap_verifier
from yoho.ransac import ransac_coarse_verified, ransac_triplets

ABLATION = [(0, "none", "", 50_000, "RANSAC"), (1, "group", "", 50_000, "RANSAC"),
            (2, "group", "", 1000, "CRV (f0)"), (3, "group", "yes", 1000, "CRV"),
            (4, "group", "yes", 1000, "OSE")]
"""(model id, invariance, group convolutions, iterations, estimator); 3 and 4 are yoho-c and yoho-o."""


class AblationMethod:
    """Models 0-2 of the paper's ablation on YOHO's own features: a descriptor from the
    backbone's group features f0 (0: the identity element's row, not rotation invariant;
    1, 2: the average over the group) and vanilla RANSAC (0, 1) or coarse-rotation-verified
    RANSAC with the coarse rotation taken from f0 (2)."""

    def __init__(self, model: int, weights: str, iters: int):
        self.inner = make_method("yoho-o", weights=weights)
        self.model, self.iters = model, iters
        self.name = f"ablation-{model}"

    def config(self) -> dict:
        return {**self.inner.config(), "method": self.name, "iters": self.iters}

    def feature_config(self) -> dict:
        return self.inner.feature_config()  # the same features (and cache entries) as yoho-o

    def extract(self, points, seed=0):
        return self.inner.extract(points, seed)

    def _descriptors(self, f: dict) -> np.ndarray:
        f0 = f["f0"].astype(np.float32)
        d = f0[:, 0, :] if self.model == 0 else f0.mean(axis=1)
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)

    def register(self, source, target, seed=0):
        corr = mutual_nearest_neighbours(self._descriptors(source), self._descriptors(target))
        p, q = source["keypoints"][corr[:, 0]], target["keypoints"][corr[:, 1]]
        thr = self.inner.config_.inlier_threshold
        verify = overlap_verifier(source, target, self.inner.config_)  # as the yoho methods verify
        if self.model < 2:
            res = ransac_triplets(p, q, thr, self.iters, seed, verify)
        else:
            res = ransac_coarse_verified(p, q, coarse_rotations(source, target, corr, "f0"), thr, self.iters,
                                         seed, verify)
        return PairOutcome(res.T_target_source, corr, res.num_inliers, {})


def run(suite: Suite) -> dict:
    out = {}
    seed = suite.args.seeds[0]
    for bench in BENCHMARKS:
        for model, inv, gconv, iters, estimator in ABLATION:
            if model == 3:
                result = main_run(suite, "yoho-c", 1000, bench)
            elif model == 4:
                result = main_run(suite, "yoho-o", 1000, bench)
            else:
                result = suite.run(f"ablation-{model}", iters, bench, "origin", seed,
                                   method_factory=lambda fold, m=model, it=iters: AblationMethod(m, fold.weights, it))
            out[f"{model}|{bench}"] = {"invariance": inv, "group_conv": gconv, "iters": iters,
                                       "ransac": estimator, **Suite.scores(result)}
    return out


def render(part: dict, meta: dict) -> list[str]:
    L = ["### Ablation (paper Table 4), origin, first seed: FMR / RR", "",
         "| id | invariance | group conv | iters | RANSAC | 3DMatch FMR | RR | 3DLoMatch FMR | RR |",
         "|---|---|---|---|---|---|---|---|---|"]
    for model, inv, gconv, iters, est in ABLATION:
        a, b = part[f"{model}|3DMatch"], part[f"{model}|3DLoMatch"]
        L.append(f"| {model} | {inv} | {gconv} | {iters} | {est} | {fmt(a['FMR'])} | {fmt(a['RR'])} | "
                 f"{fmt(b['FMR'])} | {fmt(b['RR'])} |")
    return L + [""]
