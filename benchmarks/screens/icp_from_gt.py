"""The ceiling of `--refine icp`: the shipped ICP started at the ground truth itself.

For every RR pair (j - i > 1) of every scene, ``refine_icp`` runs from the GT transform, as
`yoho benchmark --refine icp` runs it from a RANSAC estimate (same clouds, same schedule). A
pair that fails the RR test from there fails from any start: the point-to-plane optimum of its
fragments lies away from the GT (GT error or distorted fragments), and no estimator + this ICP
can register it. Printed per scene and benchmark: the RR from the truth, how many pairs ICP
moves out of success, their median RRE / RTE after ICP, and how often ICP's fitness there is
higher than at the GT (the geometry prefers the moved pose). Writes JSON.

    python benchmarks/screens/icp_from_gt.py [--data ../shared/data/3dmatch_test_predator]
"""
import argparse
from pathlib import Path
import sys
import time

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: common.py
from common import write_report  # noqa: E402
from yoho.datasets import BENCHMARKS, load_benchmark
from yoho.icp import alignment_fitness, prepare_icp_cloud, refine_icp
from yoho.metrics import counts_for_registration_recall, is_registration_success, rre_rte

VOXEL = 0.025  # the benchmark's ICP grid (its --voxel-size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/3dmatch_test_predator")
    ap.add_argument("--out", default="benchmarks/screens/results/icp_from_gt.json")
    args = ap.parse_args()
    t_start = time.perf_counter()
    report = {"data": args.data, "voxel_size": VOXEL, "scenes": {}}
    clouds = {}
    for name in BENCHMARKS:
        bench = load_benchmark(args.data, name)
        for scene in bench.scenes:
            moved_out, errors, prefers_moved, n = [], [], 0, 0
            for pair in scene.pairs:
                if not counts_for_registration_recall(pair.i, pair.j):
                    continue
                for k in (pair.i, pair.j):
                    if (scene.name, k) not in clouds:
                        clouds[scene.name, k] = prepare_icp_cloud(bench.load_fragment(scene, k), VOXEL)
                src, tgt = clouds[scene.name, pair.j], clouds[scene.name, pair.i]
                T_gt, info = bench.pair_ground_truth(pair)
                icp = refine_icp(src, tgt, T_gt)
                n += 1
                if not is_registration_success(icp.T_target_source, T_gt, info):
                    moved_out.append([pair.i, pair.j])
                    errors.append(rre_rte(icp.T_target_source, T_gt))
                    prefers_moved += icp.fitness > alignment_fitness(src, tgt, T_gt)[0]
            med = np.median(errors, axis=0) if errors else [float("nan")] * 2
            row = {"pairs": n, "rr_from_gt": 1.0 - len(moved_out) / max(n, 1), "failed_pairs": moved_out,
                   "failed_median_rre_deg": float(med[0]), "failed_median_rte_m": float(med[1]),
                   "failed_with_higher_fitness": int(prefers_moved)}
            report["scenes"].setdefault(scene.name, {})[name] = row
            print(f"{name:9s} {scene.name}: RR from the GT {row['rr_from_gt']:.3f} ({len(moved_out)} of {n} "
                  f"pairs fail; median RRE {med[0]:.1f} deg, RTE {med[1]:.2f} m; "
                  f"{prefers_moved} fit better there than at the GT)", flush=True)
    report["wall_s"] = time.perf_counter() - t_start
    write_report(args.out, report)


if __name__ == "__main__":
    main()
