"""Issue 41's screen of the symmetric alternative: does a turned placement fit as well?

For every confident registration the merge kept (``benchmarks/multiview.py --pairs-dir``, the
registrations ``benchmarks/merge_cached.py`` solves), scan b is turned about each principal axis
of its overlap with scan a (through the overlap's centre) by 90, 180 and 270 degrees
(``yoho.icp.turned_placements``), each turned placement refined by ICP (``yoho.icp.refine_icp``),
and its fit (the fraction of scan b within ``FIT_VOXELS`` of scan a,
``yoho.icp.alignment_fitness``) compared with the kept one's. An alternative counts only where
ICP leaves it more than ``yoho.icp.TURNED_DISTINCT_DEG`` from the kept placement (the ratio of
``yoho.icp.turned_fit``, but 0 where too little overlaps to turn, where that gives None).
A registration whose best distinct alternative fits nearly as well is ambiguous: a symmetric
room fits turned. The screen reports, for right and wrong registrations (``merge_eval.WRONG``
against the recorded poses) of each ``--data`` root (the generated rooms, the real scenes), the
distribution of that ratio (best alternative's fit over the kept one's) and how many of each lie
over each of ``RATIOS``: a rule on it is worth building only if it flags wrong registrations and leaves the
real scenes' right ones.

    python benchmarks/screens/symmetric_alternative.py --data ~/.cache/yoho/scenes-rough-2026-12-17 \\
        --data ../shared/data/3dmatch_test_predator --pairs-dir ~/.cache/yoho/mv_generated \\
        --pairs-dir ~/.cache/yoho/mv_dev --workers 2 \\
        --out benchmarks/screens/results/symmetric_alternative_2026-12-24.json
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: common.py, merge_cached.py
from merge_cached import add_kept_options, screened_scenes, split_rows, write_groups  # noqa: E402
from merge_eval import is_wrong  # noqa: E402
from yoho.geometry import transform_errors  # noqa: E402
from yoho.icp import (TURNED_ANGLES_DEG, TURNED_DISTINCT_DEG, IcpCloud, alignment_fitness,  # noqa: E402
                      prepare_icp_cloud, refine_icp, turned_placements)
from yoho.multiway import MIN_EDGE_INLIERS  # noqa: E402
from yoho.pipeline import REFERENCE_VOXEL  # noqa: E402

CONFIDENT = 0.67
"""The shipped confidence model's threshold: the registrations ``yoho merge`` leans on."""

FIT_VOXELS = 1.0
RATIOS = (0.8, 0.9, 0.95, 1.0)


_CLOUDS: list[IcpCloud] = []
"""The scene's scans prepared for ICP, set before a scene's pool forks (its workers inherit them)."""


def screen_pair(job: tuple[int, int, NDArray]) -> dict:
    """One registration (scan a, scan b, T_a_b): the kept placement's fit and its best distinct
    alternative's."""
    i, j, T_a_b = job
    a, b = _CLOUDS[i], _CLOUDS[j]
    kept, _ = alignment_fitness(b, a, T_a_b, FIT_VOXELS)
    best, best_deg = 0.0, None
    for start in turned_placements(b, a, T_a_b):
        T = refine_icp(b, a, start).T_target_source
        deg, _ = transform_errors(T, T_a_b)
        if deg <= TURNED_DISTINCT_DEG:
            continue
        fit, _ = alignment_fitness(b, a, T, FIT_VOXELS)
        if fit > best:
            best, best_deg = fit, deg
    return {"kept_fit": kept, "alternative_fit": best, "alternative_deg": best_deg,
            "ratio": best / kept if kept > 0 else float("nan")}


def summary(rows: list[dict]) -> dict:
    """Of registrations' rows: how many have a ratio, its 10th, 50th and 90th percentiles, and
    how many lie over each of ``RATIOS``."""
    r = np.array([x["ratio"] for x in rows], float)
    r = r[np.isfinite(r)]
    if not len(r):
        return {"n": 0}
    return {"n": int(len(r)), "ratio_p10_p50_p90": np.percentile(r, [10, 50, 90]).round(3).tolist(),
            **{f"over_{t}": int(np.sum(r > t)) for t in RATIOS}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_kept_options(ap)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    scenes = screened_scenes(ap, args)
    out: dict = {"data": args.data, "confident": CONFIDENT, "angles_deg": TURNED_ANGLES_DEG,
                 "distinct_deg": TURNED_DISTINCT_DEG,
                 "fit_voxels": FIT_VOXELS, "scenes": {}}
    groups: dict[str, list[dict]] = {}
    for s in scenes:
        keep = [k for k, p in enumerate(s["pairs"]) if p.confidence >= CONFIDENT
                and p.num_inliers >= MIN_EDGE_INLIERS]
        _CLOUDS[:] = [prepare_icp_cloud(c, REFERENCE_VOXEL) for c in s["clouds"]]
        jobs = [(s["pairs"][k].a, s["pairs"][k].b, s["pairs"][k].T_a_b) for k in keep]
        with ProcessPoolExecutor(max_workers=args.workers, mp_context=get_context("fork")) as pool:
            results = list(pool.map(screen_pair, jobs, chunksize=4))
        rows = []
        for k, r in zip(keep, results):
            rre, rte = s["errors"][k]
            rows.append({"a": s["ids"][s["pairs"][k].a], "b": s["ids"][s["pairs"][k].b],
                         "wrong": is_wrong(rre, rte), "RRE_deg": rre, "RTE_m": rte,
                         "confidence": s["pairs"][k].confidence, **r})
        out["scenes"][s["name"]] = {**split_rows(rows, s["root"], {"right": lambda x: not x["wrong"],
                                                                   "wrong": lambda x: x["wrong"]}, summary, groups),
                                    "pairs": rows}
        print(f"{s['name'][:40]:40s} right {out['scenes'][s['name']]['right']}  "
              f"wrong {out['scenes'][s['name']]['wrong']}", flush=True)
    write_groups(out, groups, summary, t0, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
