"""The first outdoor check: one real LiDAR pair under seeded random rigid motions.

The pair (``lidar_pair_small_gicp``: two consecutive scans of a spinning outdoor LiDAR, about
70k points each, with their pose) moves only about 0.5 m, so each trial first moves the source
by a random rigid motion M (uniform rotation, translation up to ``--max-shift`` metres); the
ground truth becomes T_target_source inv(M). Every method registers every trial through
:func:`yoho.pipeline.register` (``yoho register``'s path) or its own table entry, with and
without ICP; a trial succeeds within 5 degrees and 0.5 m. Reported per method: the success
rate, the median rotation and translation errors and the median time per pair.

    python benchmarks/outdoor.py --data ../shared/data/lidar_pair_small_gicp --trials 20 \
        --out benchmarks/results/outdoor.json

The paper's outdoor claim (ETH, trained indoors: RR 0.87-0.97) cannot be checked here: ETH,
WHU-TLS and KITTI cannot be reached from this machine; this pair is what we can show.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from statistics import median

import numpy as np

from common import write_report
from yoho.errors import InputError, YohoError
from yoho.geometry import apply_transform, invert_transform, make_transform, random_rotations, transform_errors
from yoho.io import read_point_cloud

SUCCESS = (5.0, 0.5)  # degrees, metres
METHODS = ("yoho-o", "yoho-c", "fpfh-ransac", "kiss-matcher")


def load_pair(folder: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(source (N, 3), target (M, 3), T_target_source (4, 4)) of the pair folder."""
    for name in ("source.ply", "target.ply", "T_target_source.txt"):
        if not (folder / name).exists():
            raise InputError(f"{folder}: no {name} (expected source.ply, target.ply, T_target_source.txt)")
    return (read_point_cloud(folder / "source.ply"), read_point_cloud(folder / "target.ply"),
            np.loadtxt(folder / "T_target_source.txt").reshape(4, 4))


def motions(n: int, seed: int, max_shift: float) -> list[np.ndarray]:
    """``n`` seeded rigid motions: uniform rotations, translations uniform in a cube of
    half-side ``max_shift`` metres."""
    rng = np.random.default_rng(seed)
    rots = random_rotations(n, rng)
    return [make_transform(R, rng.uniform(-max_shift, max_shift, 3)) for R in rots]


def register_pair(method: str, source, target, voxel: float, refine: str, seed: int) -> tuple[np.ndarray, float]:
    """The estimate T_target_source of one method, as ``yoho register --method METHOD
    --voxel-size VOXEL`` gives it (the peers at ``PEER_VOXEL_RATIO`` times the voxel), and the
    seconds it took."""
    from yoho.pipeline import register

    t0 = time.perf_counter()
    T = register(source, target, method=method, voxel_size=voxel, seed=seed, refine=refine).T_target_source
    return T, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="the pair folder (lidar_pair_small_gicp)")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-shift", type=float, default=5.0, help="metres")
    ap.add_argument("--voxel-size", type=float, default=0.3, help="metres (yoho register --voxel-size)")
    ap.add_argument("--methods", nargs="*", default=list(METHODS))
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    if args.trials < 1 or args.voxel_size <= 0:
        ap.error("--trials must be >= 1 and --voxel-size > 0")
    try:
        source, target, T_ts = load_pair(Path(args.data))
    except InputError as exc:
        ap.error(str(exc))
    from yoho.pipeline import PEER_VOXEL_RATIO

    report: dict = {"data": args.data, "trials": args.trials, "seed": args.seed, "voxel_size": args.voxel_size,
                    "peer_voxel_size": PEER_VOXEL_RATIO * args.voxel_size,
                    "success": {"rre_deg": SUCCESS[0], "rte_m": SUCCESS[1]}, "methods": {}}
    for method in args.methods:
        for refine in ("none", "icp"):
            rows = []
            for k, M in enumerate(motions(args.trials, args.seed, args.max_shift)):
                moved = apply_transform(M, source)
                T_gt = T_ts @ invert_transform(M)
                try:
                    T, dt = register_pair(method, moved, target, args.voxel_size, refine, args.seed + k)
                except YohoError as exc:  # a missing extra
                    print(f"{method}: skipped ({exc})")
                    break
                rre, rte = transform_errors(T, T_gt)
                rows.append({"trial": k, "RRE_deg": rre, "RTE_m": rte, "seconds": dt,
                             "success": bool(rre <= SUCCESS[0] and rte <= SUCCESS[1])})
            if not rows:
                continue
            ok = [r for r in rows if r["success"]]
            s = {"success_rate": len(ok) / len(rows), "median_RRE_deg": median(r["RRE_deg"] for r in rows),
                 "median_RTE_m": median(r["RTE_m"] for r in rows), "median_seconds": median(r["seconds"] for r in rows),
                 "trials": rows}
            report["methods"][f"{method}/{refine}"] = s
            print(f"{method:12s} refine {refine:4s}: {len(ok)} of {len(rows)} within {SUCCESS[0]:.0f} deg and "
                  f"{SUCCESS[1]} m; median errors {s['median_RRE_deg']:.2f} deg, {s['median_RTE_m']:.3f} m; "
                  f"{s['median_seconds']:.1f} s a pair", flush=True)
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
