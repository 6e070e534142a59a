"""Screen keypoint sampling policies at equal keypoint counts (issue 14, item 3), no training.

    python benchmarks/screens/keypoint_screen.py --data ../shared/data/3dmatch_test_predator --scene SCENE \
        --weights FOLD.npz --policies uniform planarity-top planarity-weighted --out OUT.json

Policies (each gives ``--keypoints`` keypoints per fragment, drawn with seed 0):
* ``uniform``: today's ``YohoExtractor.extract`` (1.25x random candidates, planar ones dropped);
* ``planarity-top``: ``--factor`` x random candidates, planar ones dropped, the keypoints with
  the largest patch planarity score (smallest PCA eigenvalue ratio of the 0.3 m patch) kept;
* ``planarity-weighted``: the same candidates, keypoints drawn without replacement with
  probability proportional to that score (so flat regions keep some keypoints);
* ``planarity-stratified``: the same candidates binned into ``--cell`` (metres) cubes; each cube
  keeps its best-scoring share (the candidates of lowest rank / count within their cube), so
  the keypoints cover the fragment as the uniform draw does.

On the scene's RR pairs, with the descriptor weights given (held out of that scene): the
median count of correct mutual matches (within ``yoho.metrics.INLIER_DISTANCE_M``), the IR and
FMR over those pairs, and the RR of yoho-o 1k (overlap verifier) with RANSAC seeds 0, 1, 2,
without refinement and after ``yoho.icp.refine_icp`` (the benchmark's 2.5 cm ICP clouds).
"""
from __future__ import annotations

import argparse
import sys
import os
import time
from pathlib import Path

import numpy as np
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: common.py
from common import write_report  # noqa: E402

from yoho.benchmark import _pair_seed
from yoho.datasets import load_benchmark
from yoho.errors import YohoError
from yoho.features import extract_patches, patch_planarity, select_keypoints, usable_patches
from yoho.icp import prepare_icp_cloud, refine_icp
from yoho.matching import mutual_nearest_neighbours
from yoho.metrics import (
    correct_matches,
    counts_for_registration_recall,
    feature_match_recall,
    is_registration_success,
)
from yoho.methods import make_method
from yoho.pipeline import estimate, overlap_verifier

POLICIES = ("uniform", "planarity-top", "planarity-weighted", "planarity-stratified")
ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--data", required=True, help="3DMatch-layout dataset root")
ap.add_argument("--scene", required=True)
ap.add_argument("--weights", required=True)
ap.add_argument("--policies", nargs="+", choices=POLICIES, default=list(POLICIES))
ap.add_argument("--keypoints", type=int, default=5000)
ap.add_argument("--factor", type=float, default=3.0, help="candidates per keypoint for the scored policies")
ap.add_argument("--cell", type=float, default=0.3, help="cube size (metres) of planarity-stratified")
ap.add_argument("--out", required=True)
args = ap.parse_args()
if args.keypoints < 1 or args.factor < 1 or args.cell <= 0:
    ap.error("--keypoints and --factor must be at least 1, --cell above 0")
if not os.access(Path(args.out).resolve().parent, os.W_OK):
    ap.error(f"--out {args.out}: its folder is missing or not writable")
seeds = [0, 1, 2]
try:
    m = make_method("yoho-o", weights=args.weights, iters=1000, num_keypoints=args.keypoints)
except YohoError as exc:
    ap.error(str(exc))
ex = m.extractor


def features(points: np.ndarray, policy: str) -> dict:
    """yoho-o features of one fragment with the policy's keypoints (seed 0)."""
    if policy == "uniform":
        return m.extract(points, 0)
    cfg = ex.config
    t0 = time.perf_counter()
    down, support = ex._prepare(points, "fragment")
    cand = down[select_keypoints(down, int(args.keypoints * args.factor), 0)]
    patches = extract_patches(support, cand, cfg.patch)
    ok = np.flatnonzero(usable_patches(patches.offsets, patches.valid, cfg.planarity_min))
    score = patch_planarity(patches.offsets[ok], patches.valid[ok])
    n = min(args.keypoints, len(ok))
    if policy == "planarity-top":
        keep = ok[np.sort(np.argsort(-score, kind="stable")[:n])]
    elif policy == "planarity-weighted":
        rng = np.random.default_rng(0)
        keep = ok[np.sort(rng.choice(len(ok), size=n, replace=False, p=score / score.sum()))]
    else:
        _, cell = np.unique(np.floor(cand[ok] / args.cell).astype(np.int64), axis=0, return_inverse=True)
        cell = cell.ravel()
        order = np.lexsort((-score, cell))  # by cube, best score first
        rank = np.empty(len(ok))
        starts = np.searchsorted(cell[order], cell[order], side="left")
        rank[order] = np.arange(len(ok)) - starts
        share = (rank + 0.5) / np.bincount(cell)[cell]  # 0 = the cube's best
        keep = ok[np.sort(np.argsort(share, kind="stable")[:n])]
    t1 = time.perf_counter()
    f0, fl, d = ex.networks.describe(ex.histograms(patches.take(keep)), group_dtype=np.float16)
    return {"keypoints": cand[keep], "descriptors": d, "f0": f0, "fl": fl, "cloud": down.astype(np.float32),
            "timing": np.array([t1 - t0, 0.0, time.perf_counter() - t1])}


out: dict = {"weights": args.weights, "scene": args.scene, "keypoints": args.keypoints, "factor": args.factor,
             "cell": args.cell}
for policy in args.policies:
    out[policy] = {}
    for bname in ("3DMatch", "3DLoMatch"):
        try:
            b = load_benchmark(args.data, bname)
        except YohoError as exc:
            ap.error(str(exc))
        sc = next((s for s in b.scenes if s.name == args.scene), None)
        if sc is None:
            ap.error(f"no scene {args.scene} in {args.data} ({bname})")
        feats: dict = {}
        counts, irs, succ, succ_icp, feat_s, records = [], [], [], [], [], []
        icp_clouds: dict = {}
        for p in sc.pairs:
            if not counts_for_registration_recall(p.i, p.j):
                continue
            for k in (p.i, p.j):
                if k not in feats:
                    points = b.load_fragment(sc, k)  # read once: the features and the ICP cloud
                    t = time.perf_counter()
                    feats[k] = features(points, policy)
                    feat_s.append(time.perf_counter() - t)
                    icp_clouds[k] = prepare_icp_cloud(points, 0.025)
            src, tgt = feats[p.j], feats[p.i]
            corr = mutual_nearest_neighbours(src["descriptors"], tgt["descriptors"])
            ok = correct_matches(src["keypoints"][corr[:, 0]], tgt["keypoints"][corr[:, 1]], p.T_target_source)
            counts.append(int(ok.sum()))
            irs.append(float(ok.mean()) if len(ok) else 0.0)
            verify = overlap_verifier(src, tgt, m.config_)
            row, row_icp = [], []
            for seed in seeds:
                T = estimate(ex.networks, src, tgt, corr, "yoho-o", m.config_.inlier_threshold, 1000,
                             _pair_seed(seed, sc.name, p.i, p.j), verify)[0].T_target_source
                row.append(bool(is_registration_success(T, p.T_target_source, p.information)))
                T_icp = refine_icp(icp_clouds[p.j], icp_clouds[p.i], T).T_target_source
                row_icp.append(bool(is_registration_success(T_icp, p.T_target_source, p.information)))
            succ.append(row)
            succ_icp.append(row_icp)
            good = tgt["keypoints"][corr[ok, 1]]
            records.append({"i": p.i, "j": p.j, "correct": int(ok.sum()), "mutual": len(corr),
                            "correct_spread_m": float(np.sqrt(good.var(axis=0).sum())) if len(good) else 0.0,
                            "success": row, "success_icp": row_icp})
        s = {"pairs": len(counts), "correct_median": float(np.median(counts)), "IR": float(np.mean(irs)),
             "FMR": feature_match_recall(irs), "RR": float(np.mean(succ)),
             "RR_per_seed": np.mean(succ, axis=0).round(3).tolist(), "RR_icp": float(np.mean(succ_icp)),
             "RR_icp_per_seed": np.mean(succ_icp, axis=0).round(3).tolist(), "feature_s": float(np.median(feat_s))}
        print(policy, bname, s, flush=True)
        s["pairs_detail"] = records
        out[policy][bname] = s
write_report(args.out, out)
