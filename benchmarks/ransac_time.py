"""Time of YOHO-O's hypothesis selection, today's against the selection of 2026-12-23, in one run.

On the fragment pairs of one scene of a benchmark (features from the benchmark's cache, or
computed), with the same correspondences and hypotheses, it times ``yoho.pipeline.estimate``
(rotations, inlier counts, refits and their scores) with

* today's selection: ``REFIT_TOP`` refits, scored by inliers x overlap x the free-space factor
  (the sensors at the fragments' origins);
* the selection before 2026-12-24: 10 refits, inliers x overlap;

alternating the two on every pair, one BLAS thread, and prints the per-pair medians and their
ratio. Matching is outside both and the same.

    OMP_NUM_THREADS=1 python benchmarks/ransac_time.py --data ../shared/data/3dmatch_test_predator \\
        --weights benchmarks/weights/folds/ad5dff087bcd/7-scenes-redkitchen.npz --scene 7-scenes-redkitchen \\
        --out benchmarks/results/ransac_time_free_space_2026-12-24.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from common import write_report
from yoho.benchmark import DEFAULT_CACHE, _SceneFeatures, benchmark_cache
from yoho.datasets import load_benchmark
from yoho.matching import match_descriptors
from yoho.methods import make_method
from yoho.parallel import runner
from yoho.pipeline import SENSORS_AT_ORIGIN, estimate, overlap_verifier
from yoho.ransac import REFIT_TOP


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="a benchmark folder (e.g. ../shared/data/3dmatch_test_predator)")
    ap.add_argument("--weights", default=None, help="weights .npz (default: the shipped ones)")
    ap.add_argument("--scene", required=True)
    ap.add_argument("--benchmark", default="3DLoMatch")
    ap.add_argument("--pairs", type=int, default=100, help="the first this many pairs of the scene")
    ap.add_argument("--cache-dir", type=Path, default=DEFAULT_CACHE)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    bench = load_benchmark(args.data, args.benchmark)
    scenes = [s for s in bench.scenes if s.name == args.scene]
    if not scenes:
        ap.error(f"--scene {args.scene}: not a scene of {args.data}")
    scene = scenes[0]
    method = make_method("yoho-o", weights=args.weights)
    pairs = scene.pairs[: args.pairs]
    ids = sorted({p.i for p in pairs} | {p.j for p in pairs})
    with runner(1) as run:  # the benchmark's features at seed 0, from its cache or computed into it
        feats = _SceneFeatures(bench, scene, ids, method, benchmark_cache(args.cache_dir, method, bench, 0), 0,
                               False, int(1500e6), run)
    cfg, nets = method.config_, method.extractor.networks
    times = {"today": [], "before": []}
    for pair in pairs:
        src, tgt = feats[pair.j], feats[pair.i]
        corr = match_descriptors(src["descriptors"], tgt["descriptors"], cfg.matching)
        for name, sensors, top in (("today", SENSORS_AT_ORIGIN, REFIT_TOP), ("before", None, 10)):
            t0 = time.perf_counter()
            verify = overlap_verifier(src, tgt, cfg, sensors)
            estimate(nets, src, tgt, corr, "yoho-o", cfg.inlier_threshold, cfg.iters, 0, verify, top)
            times[name].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    report = {"scene": args.scene, "benchmark": args.benchmark, "pairs": len(times["today"]),
              "median_s": med, "mean_s": {k: float(np.mean(v)) for k, v in times.items()},
              "ratio_median": med["today"] / med["before"], "refit_top": REFIT_TOP}
    print(f"{args.scene} {args.benchmark}, {report['pairs']} pairs: estimate per pair, median "
          f"{med['today'] * 1e3:.0f} ms today ({REFIT_TOP} refits, free space) against "
          f"{med['before'] * 1e3:.0f} ms before (10 refits): x{report['ratio_median']:.2f}")
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
