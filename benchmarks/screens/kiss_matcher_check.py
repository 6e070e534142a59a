"""KISS-Matcher run on its own, outside the harness: the independent figure that
``yoho benchmark --method kiss-matcher`` must match (within 0.05 RR).

For every GT pair with j - i > 1 of the chosen scenes it calls the package directly on the raw
fragments (its own voxelisation at ``--voxel-size``, no yoho code in between but the file
reader and the 3DMatch RMSE test of ``yoho.metrics``), and prints RR per scene and their mean.
With ``--harness`` (a ``yoho benchmark --out`` JSON of the same scenes and voxel size) it also
prints the difference.

    python benchmarks/screens/kiss_matcher_check.py --data ../shared/data/3dmatch_test_predator \
        --voxel-size 0.05 --harness kiss_005.json --out benchmarks/screens/results/kiss_matcher_check.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: common.py
from common import write_report  # noqa: E402
from yoho.datasets import load_benchmark
from yoho.metrics import RMSE_THRESHOLD_M, counts_for_registration_recall, information_is_scorable, transformation_rmse_sq


def main(argv=None) -> int:
    import kiss_matcher as km

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--benchmark", default="3DMatch")
    ap.add_argument("--scenes", nargs="*", default=None)
    ap.add_argument("--voxel-size", type=float, default=0.05)
    ap.add_argument("--harness", default=None, help="yoho benchmark --method kiss-matcher --out JSON to compare")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    bench = load_benchmark(args.data, args.benchmark)
    per_scene, seconds = {}, []
    for scene in bench.scenes:
        if args.scenes and scene.name not in args.scenes:
            continue
        ok = []
        for pair in scene.pairs:
            T_gt, info = bench.pair_ground_truth(pair)
            if not counts_for_registration_recall(pair.i, pair.j) or not information_is_scorable(info):
                continue
            src = bench.load_fragment(scene, pair.j).astype(np.float32)
            tgt = bench.load_fragment(scene, pair.i).astype(np.float32)
            t0 = time.perf_counter()
            sol = km.KISSMatcher(km.KISSMatcherConfig(args.voxel_size)).estimate(src, tgt)
            seconds.append(time.perf_counter() - t0)
            T = np.eye(4)
            T[:3, :3] = np.asarray(sol.rotation)
            T[:3, 3] = np.asarray(sol.translation).ravel()
            ok.append(transformation_rmse_sq(T, T_gt, info) <= RMSE_THRESHOLD_M ** 2)
        per_scene[scene.name] = {"n_rr_pairs": len(ok), "RR": float(np.mean(ok)) if ok else float("nan")}
        print(f"{scene.name[:40]:40s} RR {per_scene[scene.name]['RR']:.3f} ({len(ok)} pairs)", flush=True)
    mean_rr = float(np.mean([s["RR"] for s in per_scene.values()]))
    out = {"benchmark": args.benchmark, "voxel_size": args.voxel_size, "scenes": per_scene, "mean_RR": mean_rr,
           "s_per_pair_median": float(np.median(seconds)) if seconds else None,
           "package_version": getattr(km, "__version__", "unknown")}
    print(f"mean RR {mean_rr:.3f}; {out['s_per_pair_median']:.3f} s per pair (median, features included)")
    if args.harness:
        harness = json.loads(Path(args.harness).read_text())
        out["harness_mean_RR"] = harness["mean"]["RR"]
        out["difference"] = harness["mean"]["RR"] - mean_rr
        print(f"harness mean RR {harness['mean']['RR']:.3f}: difference {out['difference']:+.3f} (target within 0.05)")
    write_report(args.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
