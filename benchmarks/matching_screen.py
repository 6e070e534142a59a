"""RR of yoho-o (1k) on one scene's RR pairs when its estimator gets mutual, one-way or union
nearest-neighbour matches (the metrics FMR / IR stay on the mutual ones, the paper's protocol).

    python benchmarks/matching_screen.py --data ../shared/data/3dmatch_test_predator --scene SCENE \
        --weights FOLD.npz --out benchmarks/results/matching_screen_FOLD.json

Keypoints are drawn once (seed 0); RANSAC runs with the benchmark's per-pair seeds 0, 1, 2. A
match counts as correct within ``yoho.metrics.INLIER_DISTANCE_M`` (0.1 m) under the ground truth,
the IR's test.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from common import write_report

from yoho.benchmark import _pair_seed
from yoho.datasets import load_benchmark
from yoho.geometry import apply_transform
from yoho.methods import make_method
from yoho.metrics import (
    INLIER_DISTANCE_M,
    counts_for_registration_recall,
    is_registration_success,
)
from yoho.pipeline import estimate, overlap_verifier

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--data", required=True, help="3DMatch-layout dataset root")
ap.add_argument("--scene", required=True)
ap.add_argument("--weights", required=True)
ap.add_argument("--out", required=True)
args = ap.parse_args()
root, scene_name, w, out_path = args.data, args.scene, args.weights, args.out
try:  # the output folder, before the work
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
except OSError as exc:
    ap.error(f"--out {out_path}: cannot make its folder ({exc.strerror})")
if not os.access(Path(out_path).parent, os.W_OK):
    ap.error(f"--out {out_path}: its folder is not writable")
seeds = [0, 1, 2]
m = make_method("yoho-o", weights=w, iters=1000)
feats = {}


def nn(a, b):
    """Nearest neighbours both ways of unit descriptors (the largest dot product; the mutual set
    taken from them is ``yoho.matching.mutual_nearest_neighbours``'s up to exact ties)."""
    d = a @ b.T
    return d.argmax(1), d.argmax(0)


out = {}
for bname in ("3DMatch", "3DLoMatch"):
    b = load_benchmark(root, bname)
    sc = next((s for s in b.scenes if s.name == scene_name), None)
    if sc is None:
        ap.error(f"no scene {scene_name} in {root} ({bname}); found: {', '.join(s.name for s in b.scenes)}")
    res = {k: [] for k in ("mutual", "s2t", "union")}
    counts = {k: [] for k in res}
    times = {k: [] for k in res}
    for p in sc.pairs:
        if not counts_for_registration_recall(p.i, p.j):
            continue
        for k in (p.i, p.j):
            if k not in feats:
                feats[k] = m.extract(b.load_fragment(sc, k), 0)
        src, tgt = feats[p.j], feats[p.i]
        s2t, t2s = nn(src["descriptors"].astype(np.float32), tgt["descriptors"].astype(np.float32))
        n = len(s2t)
        mutual = np.flatnonzero(t2s[s2t] == np.arange(n))
        c_mut = np.stack([mutual, s2t[mutual]], 1)
        c_s2t = np.stack([np.arange(n), s2t], 1)
        extra = np.flatnonzero(s2t[t2s] != np.arange(len(t2s)))  # target rows whose NN source is not mutual
        c_union = np.concatenate([c_s2t, np.stack([t2s[extra], extra], 1)])
        verify = overlap_verifier(src, tgt, m.config_)
        ps = apply_transform(p.T_target_source, src["keypoints"])
        for name, corr in (("mutual", c_mut), ("s2t", c_s2t), ("union", c_union)):
            ok = np.linalg.norm(ps[corr[:, 0]] - tgt["keypoints"][corr[:, 1]], axis=1) < INLIER_DISTANCE_M
            counts[name].append(int(ok.sum()))
            succ = []
            for seed in seeds:
                t0 = time.perf_counter()
                r, _ = estimate(m.extractor.networks, src, tgt, corr, "yoho-o", m.config_.inlier_threshold, 1000,
                                _pair_seed(seed, sc.name, p.i, p.j), verify)
                times[name].append(time.perf_counter() - t0)
                succ.append(bool(is_registration_success(r.T_target_source, p.T_target_source, p.information)))
            res[name].append(succ)
    summary = {k: {"RR": float(np.mean(v)), "RR_per_seed": np.mean(v, axis=0).round(3).tolist(),
                   "correct_median": float(np.median(counts[k])), "estimate_s": float(np.median(times[k]))}
               for k, v in res.items()}
    print(w, bname, len(res["mutual"]), json.dumps(summary), flush=True)
    out[bname] = summary
write_report(out_path, out)
