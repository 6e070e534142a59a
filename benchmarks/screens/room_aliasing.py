"""Issue 41's screen of perceptual aliasing: do the confident wrong registrations join places that do not overlap?

For every registration the merge kept (``benchmarks/multiview.py --pairs-dir``, the
registrations ``benchmarks/merge_cached.py`` solves) of confidence ``CONFIDENT`` or more, right
or wrong by ``merge_eval.WRONG`` against the recorded poses, it measures how much of scan b lies
within ``FIT_M`` of scan a under the registration and under the recorded poses (``overlap``: a
share of scan b's points, every ``STRIDE``-th one). A wrong registration that overlays most of
its scans where the recorded poses say they do not overlap at all has matched two different
places that look alike (congruent corners of a box room): no test of the pair itself can tell
it from a right one. A wrong registration of scans that do overlap under the truth is a
turned or slid view of one place.

Registrations of consecutive scans (``|a - b| == 1``, the order the fragments were captured in)
are counted apart: an odometry-like prior is only worth building if they are right where the
others are not, and if consecutive scans overlap under the recorded poses
(``consecutive_in_truth``: every consecutive pair, registered or not).

    python benchmarks/screens/room_aliasing.py --data ~/.cache/yoho/scenes-rough-2026-12-17 \\
        --pairs-dir ~/.cache/yoho/mv_rooms_2026-12-25d --data ../shared/data/3dmatch_test_predator \\
        --pairs-dir ~/.cache/yoho/mv_dev_2026-12-25d --out benchmarks/screens/results/room_aliasing_2026-12-25.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: common.py, merge_cached.py
from merge_cached import add_kept_options, screened_scenes, split_rows, write_groups  # noqa: E402
from merge_eval import is_wrong  # noqa: E402
from yoho.geometry import apply_transform, invert_transform  # noqa: E402

CONFIDENT = 0.8  # yoho.posegraph.SINGLE_EDGE_WEIGHT: a registration that may place a scan alone
FIT_M = 0.05  # metres: scan b's points this close to scan a overlap it (2 registration voxels)
STRIDE = 10  # every STRIDE-th point of scan b is tested
NO_OVERLAP = 0.05  # under the truth, at most this share of scan b overlaps scan a: different places
ALIKE = 0.5  # under the registration, at least this share overlaps: the places look alike


def overlap(a: NDArray, b: NDArray, T_a_b: NDArray, tree: cKDTree | None = None) -> float:
    """The share of scan b's (N, 3) points (every STRIDE-th) within FIT_M of scan a's (M, 3)
    once b is mapped by ``T_a_b`` (4, 4) into a's frame."""
    d, _ = (tree or cKDTree(a)).query(apply_transform(T_a_b, b[::STRIDE]), distance_upper_bound=FIT_M)
    return float(np.mean(np.isfinite(d)))


def summary(rows: list[dict]) -> dict:
    """Counts of one set of registrations: wrong, and of the wrong ones those that join two
    places that do not overlap under the truth but look alike under the registration."""
    wrong = [r for r in rows if r["wrong"]]
    aliased = [r for r in wrong if r["overlap_truth"] <= NO_OVERLAP and r["overlap_registered"] >= ALIKE]
    return {"n": len(rows), "wrong": len(wrong),
            "wrong_without_overlap_in_truth": sum(r["overlap_truth"] <= NO_OVERLAP for r in wrong),
            "aliased": len(aliased),
            "overlap_registered_median_of_wrong": float(np.median([r["overlap_registered"] for r in wrong]))
            if wrong else None}


def consecutive_in_truth(s: dict) -> dict:
    """How much every two consecutive scans of scene ``s`` overlap under the recorded poses,
    registered or not: whether the scans' order is a capture trajectory that an odometry-like
    prior could lean on (quantiles of :func:`overlap`, and how many pairs overlap at most
    ``NO_OVERLAP``)."""
    ov = np.array([overlap(s["clouds"][k], s["clouds"][k + 1], invert_transform(s["truth"][k]) @ s["truth"][k + 1])
                   for k in range(len(s["clouds"]) - 1)])
    return {"pairs": len(ov), "min": float(ov.min()), "q10": float(np.quantile(ov, 0.1)),
            "median": float(np.median(ov)), "at_most_no_overlap": int(np.sum(ov <= NO_OVERLAP))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_kept_options(ap)
    ap.add_argument("--consecutive-only", action="store_true",
                    help="measure only consecutive scans' overlap under the recorded poses (about a minute), "
                         "not the kept registrations'")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    scenes = screened_scenes(ap, args)
    out: dict = {"data": args.data, "confident": CONFIDENT, "fit_m": FIT_M, "no_overlap": NO_OVERLAP,
                 "alike": ALIKE, "scenes": {}}
    groups: dict[str, list[dict]] = {}
    for s in scenes:
        trees: dict[int, cKDTree] = {}
        rows = []
        for p, (rre, rte) in zip(s["pairs"], s["errors"]):
            if p.confidence < CONFIDENT or p.a == p.b or args.consecutive_only:
                continue
            tree = trees.setdefault(p.a, cKDTree(s["clouds"][p.a]))
            T_truth = invert_transform(s["truth"][p.a]) @ s["truth"][p.b]
            rows.append({"a": s["ids"][p.a], "b": s["ids"][p.b], "consecutive": abs(p.a - p.b) == 1,
                         "confidence": p.confidence, "wrong": is_wrong(rre, rte), "RRE_deg": rre, "RTE_m": rte,
                         "overlap_registered": overlap(s["clouds"][p.a], s["clouds"][p.b], p.T_a_b, tree),
                         "overlap_truth": overlap(s["clouds"][p.a], s["clouds"][p.b], T_truth, tree)})
        scene = {**split_rows(rows, s["root"], {"consecutive": lambda r: r["consecutive"],
                                                "others": lambda r: not r["consecutive"]}, summary, groups),
                 "consecutive_in_truth": consecutive_in_truth(s), "pairs": rows}
        out["scenes"][s["name"]] = scene
        print(f"{s['name'][:40]:40s} consecutive {scene['consecutive']}  others {scene['others']}  "
              f"consecutive in truth {scene['consecutive_in_truth']}", flush=True)
    write_groups(out, groups, summary, t0, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
