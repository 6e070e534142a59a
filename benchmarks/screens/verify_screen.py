"""Screen of hypothesis selection rules for yoho-o (the verification round), on both validation folds.

For every RR pair of each fold's held-out scene (3DMatch and 3DLoMatch), with that fold's
weights: yoho-o's hypotheses (1000 iterations), the 10 best by inlier count, each refitted
(``refine_on_inliers``) and scored by the RR test, its inliers and the fraction of the source
fragment it lays within 2 voxels of the target (ICP's fine grid). Printed per fold and
benchmark, mean over seeds: RR when picking by inliers (the old rule), by overlap, by inliers x
overlap (taken), and the best any rule could do with these 10 refits. Writes JSON.

    python benchmarks/screens/verify_screen.py [--data ../shared/data/3dmatch_test_predator] [--seeds 0 1 2]
"""
import argparse
import json
from pathlib import Path

import numpy as np

from yoho.datasets import load_benchmark
from yoho.geometry import make_transform
from yoho.icp import alignment_fitness, prepare_icp_cloud
from yoho.matching import mutual_nearest_neighbours
from yoho.metrics import counts_for_registration_recall, is_registration_success
from yoho.pipeline import YohoMethod, one_shot_rotations
from yoho.ransac import REFIT_WIDEN, count_inliers, one_shot_hypotheses, refine_on_inliers

FOLDS = {"mit_lab": "benchmarks/weights/folds/641ddb568287/sun3d-mit_lab_hj-lab_hj_tea_nov_2_2012_scan1_erika.npz",
         "hotel_umd-maryland_hotel3": "benchmarks/weights/folds/641ddb568287/sun3d-hotel_umd-maryland_hotel3.npz"}
RULES = {"inliers": lambda r: r["inliers"], "overlap": lambda r: r["overlap"],
         "inliers x overlap": lambda r: r["inliers"] * r["overlap"]}


def refits(data: str, seed: int) -> list[dict]:
    """The 10 scored refits of every RR pair of both folds, for one seed."""
    out = []
    for key, weights in FOLDS.items():
        method = YohoMethod("yoho-o", weights=weights)
        nets, thr = method.extractor.networks, method.config_.inlier_threshold
        feats, clouds = {}, {}
        for bm in ("3DMatch", "3DLoMatch"):
            bench = load_benchmark(data, bm)
            scene = next(s for s in bench.scenes if key in s.name)
            for pair in scene.pairs:
                if not counts_for_registration_recall(pair.i, pair.j):
                    continue
                for k in (pair.i, pair.j):
                    if k not in feats:
                        pts = bench.load_fragment(scene, k)
                        feats[k], clouds[k] = method.extract(pts, seed=seed), prepare_icp_cloud(pts, 0.025)
                s, t = feats[pair.j], feats[pair.i]
                corr = mutual_nearest_neighbours(s["descriptors"], t["descriptors"])
                src, tgt = s["keypoints"][corr[:, 0]], t["keypoints"][corr[:, 1]]
                R, tr = one_shot_hypotheses(src, tgt, lambda p: one_shot_rotations(nets, s, t, corr[p]), 1000, seed)
                order = np.argsort(-count_inliers(R, tr, src, tgt, thr), kind="stable")[:10]
                T_gt, info = bench.pair_ground_truth(pair)
                rows = []
                for k in order:
                    T, inl = refine_on_inliers(make_transform(R[k], tr[k]), src, tgt, thr, widen=REFIT_WIDEN)
                    rows.append({"inliers": int(inl.sum()), "ok": bool(is_registration_success(T, T_gt, info)),
                                 "overlap": alignment_fitness(clouds[pair.j], clouds[pair.i], T)[0]})
                out.append({"fold": key, "benchmark": bm, "i": pair.i, "j": pair.j, "refits": rows})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/3dmatch_test_predator")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--out", default="benchmarks/screens/results/verify_screen.json")
    args = ap.parse_args()
    per_seed = [refits(args.data, seed) for seed in args.seeds]
    summary = {}
    for key in FOLDS:
        for bm in ("3DMatch", "3DLoMatch"):
            rr = {name: [] for name in [*RULES, "best of the 10"]}
            for pairs in per_seed:
                cell = [p["refits"] for p in pairs if p["fold"] == key and p["benchmark"] == bm]
                for name, score in RULES.items():
                    # the first refit wins ties, as in ransac._best
                    rr[name].append(np.mean([r[int(np.argmax([score(x) for x in r]))]["ok"] for r in cell]))
                rr["best of the 10"].append(np.mean([any(x["ok"] for x in r) for r in cell]))
            summary[f"{key} {bm}"] = {name: float(np.mean(v)) for name, v in rr.items()}
            print(f"{key[:10]:10s} {bm:9s} " + "  ".join(f"{n} {np.mean(v):.3f}" for n, v in rr.items()))
    Path(args.out).write_text(json.dumps({"seeds": args.seeds, "rr": summary}, indent=1) + "\n")


if __name__ == "__main__":
    main()
