"""Speed-up of 2 local workers against 1, in one run, for ``yoho merge`` and ``yoho benchmark``,
with a check that both give the same result bit for bit.

    python benchmarks/parallel_speedup.py --data ../shared/data/3dmatch_test_predator \
        --fragments 8 --pairs 12 --out benchmarks/results/parallel_speedup.json

Merge: the first ``--fragments`` fragments of the first scene. Benchmark: yoho-o on its first
``--pairs`` 3DMatch pairs, with no feature cache (so features are computed in the timed run).
The 1-worker run goes first, then the 2-worker run; the ratio is wall(1) / wall(2).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from common import write_report
from yoho.benchmark import run_benchmark
from yoho.datasets import load_benchmark
from yoho.methods import make_method
from yoho.multiway import merge_scans


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--fragments", type=int, default=8)
    ap.add_argument("--pairs", type=int, default=12)
    ap.add_argument("--weights", default=None)
    ap.add_argument("--out", default="benchmarks/results/parallel_speedup.json")
    args = ap.parse_args(argv)
    bench = load_benchmark(args.data, "3DMatch")
    scene = bench.scenes[0]
    clouds = [bench.load_fragment(scene, k) for k in scene.fragment_ids()[: args.fragments]]
    report: dict = {"scene": scene.name, "fragments": len(clouds), "pairs": args.pairs}
    merges, wall = {}, {}
    for workers in (1, 2):
        t0 = time.perf_counter()
        merges[workers] = merge_scans(clouds, weights=args.weights, seed=0, solver="irls", workers=workers)
        wall[workers] = time.perf_counter() - t0
        print(f"merge, {workers} worker(s): {wall[workers]:.1f} s", flush=True)
    same = all((a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))
               for a, b in zip(merges[1].T_world_scan, merges[2].T_world_scan))
    report["merge"] = {"wall_s": wall, "speedup": wall[1] / wall[2], "identical": bool(same)}
    runs = {}
    for workers in (1, 2):
        method = make_method("yoho-o", weights=args.weights)
        runs[workers] = run_benchmark(args.data, "3DMatch", method, scenes=[scene.name], max_pairs=args.pairs,
                                      cache_dir=None, progress=False, workers=workers)
        print(f"benchmark, {workers} worker(s): {runs[workers]['timing']['wall_s']:.1f} s", flush=True)
    w = {k: r["timing"]["wall_s"] for k, r in runs.items()}
    report["benchmark"] = {"wall_s": w, "speedup": w[1] / w[2],
                           "identical": runs[1]["pairs"] == runs[2]["pairs"]}
    print(f"speed-up of 2 workers against 1: merge x{report['merge']['speedup']:.2f} "
          f"(identical: {same}), benchmark x{report['benchmark']['speedup']:.2f} "
          f"(identical: {report['benchmark']['identical']})")
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
