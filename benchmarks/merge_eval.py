"""Merge accuracy on development scenes, where every fragment's world pose is known.

For each scene: merge its first ``--first`` fragments (or all with ``--first 0``) with
``yoho.multiway.merge_scans`` and compare each placed fragment's pose with the truth relative
to the first fragment: the fraction placed within 0.2 m and 5 degrees, the absolute trajectory
error (RMS of the translation errors over placed fragments) and the time.

    python benchmarks/merge_eval.py --data ../shared/data/3dmatch_test_predator \
        --scenes SCENE --first 20 --weights W.npz --out benchmarks/results/merge.json
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from common import write_report
from yoho.datasets import load_benchmark
from yoho.geometry import invert_transform, transform_errors
from yoho.multiway import merge_scans


def evaluate_scene(bench, scene, first: int, weights: str | None, seed: int, solver: str) -> dict:
    ids = scene.fragment_ids()
    ids = ids[:first] if first else ids
    clouds = [bench.load_fragment(scene, k) for k in ids]
    truth = [bench.fragment_pose(scene, k) for k in ids]
    t0 = time.perf_counter()
    res = merge_scans(clouds, weights=weights, seed=seed, solver=solver)
    seconds = time.perf_counter() - t0
    rows, errs = [], []
    for n, k in enumerate(ids):
        T_gt = invert_transform(truth[0]) @ truth[n]
        T = res.T_world_scan[n]
        if T is None:
            rows.append({"fragment": k, "placed": False, "reason": res.unplaced.get(n, "")})
            continue
        rre, rte = transform_errors(T, T_gt)
        if n:  # the first fragment is the world frame, exact by definition
            errs.append(rte)
        rows.append({"fragment": k, "placed": True, "RRE_deg": rre, "RTE_m": rte,
                     "correct": bool(rre <= 5.0 and rte <= 0.2)})
    others = rows[1:]  # the first fragment is the world frame, exact by definition
    return {"scene": scene.name, "n_fragments": len(ids), "seconds": seconds,
            "n_pairs_registered": len(res.pairs), "edges_used": len(res.edges_used),
            "edges_rejected": len(res.edges_rejected),
            "placed": sum(r["placed"] for r in others),
            "correct_fraction": float(np.mean([r.get("correct", False) for r in others])) if others else float("nan"),
            "wrongly_placed": sum(r["placed"] and not r["correct"] for r in others),
            "ATE_m": float(np.sqrt(np.mean(np.square(errs)))) if errs else float("nan"),
            "fragments": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--scenes", nargs="*", default=None)
    ap.add_argument("--first", type=int, default=20, help="first K fragments (0: all)")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--solver", default="auto")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    bench = load_benchmark(args.data, "3DMatch")
    out = {"first": args.first, "weights": args.weights or "shipped", "scenes": []}
    for scene in bench.scenes:
        if args.scenes and scene.name not in args.scenes:
            continue
        r = evaluate_scene(bench, scene, args.first, args.weights, args.seed, args.solver)
        out["scenes"].append(r)
        print(f"{scene.name[:40]:40s} {r['n_fragments']:3d} fragments: {r['placed']} placed, "
              f"{r['correct_fraction']:.2f} within 0.2 m / 5 deg, {r['wrongly_placed']} wrong, "
              f"ATE {r['ATE_m']:.3f} m, {r['seconds']:.0f} s ({r['n_pairs_registered']} pairs, "
              f"{r['edges_rejected']} edges rejected)", flush=True)
    write_report(args.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
