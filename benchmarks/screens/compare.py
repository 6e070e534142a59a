"""Compare YOHO (1k iterations) with FPFH + RANSAC (50k) in one run, on the same scenes.

Prints per-benchmark RR / FMR / IR and the speed figures as ratios against fpfh-ransac measured
in this same run, and writes everything to JSON.

    python benchmarks/screens/compare.py --data ../shared/data/3dmatch_test_predator \
        --scenes sun3d-mit_lab_hj-lab_hj_tea_nov_2_2012_scan1_erika --out benchmarks/screens/results/compare.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from statistics import median

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: common.py
from common import write_report  # noqa: E402
from yoho.benchmark import DEFAULT_CACHE, format_table, run_benchmark
from yoho.icp import REFINE_CHOICES
from yoho.methods import make_method

TARGETS = {"feature_s_per_fragment": 2.0, "registration_time_ratio_vs_fpfh": 0.35,
           "icp_s_per_pair": 0.3, "peak_rss_mb": 4096}


def correct_matches_median(pairs: list[dict]) -> float:
    """Median number of correct matches (IR x matches) over the RR pairs: RR follows it."""
    counts = [r["IR"] * r["n_correspondences"] for r in pairs if "success" in r]
    return float(median(counts)) if counts else float("nan")


def _summarise(per_seed: list[dict]) -> dict:
    """Mean over seeds of the scene-mean figures, and the median timings over all seeds' runs."""
    def mean(values):
        return sum(values) / len(values)

    return {"RR": mean([r["mean"]["RR"] for r in per_seed]),
            "RR_per_seed": [r["mean"]["RR"] for r in per_seed],
            "FMR": mean([r["mean"]["FMR"] for r in per_seed]),
            "IR": mean([r["mean"]["IR"] for r in per_seed]),
            "correct_matches_median": mean([r["correct_matches_median"] for r in per_seed]),
            "feature_s_per_fragment": median([r["timing"]["feature_s_per_fragment_median"] for r in per_seed]),
            "registration_s_per_pair": median([r["timing"]["registration_s_per_pair_median"] for r in per_seed]),
            "icp_s_per_pair": (median([r["timing"]["icp_s_per_pair_median"] for r in per_seed])
                               if per_seed[0]["timing"].get("icp_s_per_pair_median") is not None else None)}


def _report(report: dict, key: str, runs: dict[str, list[dict]], args) -> None:
    """Summarise one benchmark variant over seeds, against fpfh-ransac, and print it."""
    summary = {name: _summarise(per_seed) for name, per_seed in runs.items()}
    base = summary["fpfh-ransac"]
    for name in args.methods:
        s = summary[name]
        s["RR_minus_fpfh"] = s["RR"] - base["RR"]
        s["feature_time_ratio_vs_fpfh"] = s["feature_s_per_fragment"] / base["feature_s_per_fragment"]
        s["registration_time_ratio_vs_fpfh"] = (s["registration_s_per_pair"]
                                                / base["registration_s_per_pair"])
    report["runs"][key] = {"summary": summary, "results": runs}
    print(f"\n== {key}: RR (mean over scenes, then over seeds {args.seeds}) and time ratios "
          f"against fpfh-ransac {args.baseline_iters} iterations, same run")
    for name, s in summary.items():
        extra = "" if name == "fpfh-ransac" else (
            f"  dRR {s['RR_minus_fpfh']:+.3f}  feature x{s['feature_time_ratio_vs_fpfh']:.1f}"
            f"  registration x{s['registration_time_ratio_vs_fpfh']:.2f}")
        per_seed = " ".join(f"{v:.3f}" for v in s["RR_per_seed"])
        print(f"  {name:12s} RR {s['RR']:.3f} ({per_seed})  FMR {s['FMR']:.3f}  IR {s['IR']:.3f}  "
              f"correct matches {s['correct_matches_median']:.0f}  "
              f"feat {s['feature_s_per_fragment']:.3f} s  reg {s['registration_s_per_pair']:.3f} s"
              + (f"  icp {s['icp_s_per_pair']:.3f} s" if s["icp_s_per_pair"] is not None else "")
              + extra, flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--scenes", nargs="*", default=None, help="default: every scene found")
    ap.add_argument("--benchmarks", nargs="*", default=["3DMatch", "3DLoMatch"])
    ap.add_argument("--methods", nargs="*", default=["yoho-o", "yoho-c", "yoho-ransac"])
    ap.add_argument("--variants", nargs="*", default=["origin", "rotated"])
    ap.add_argument("--refines", nargs="*", default=["none"], choices=REFINE_CHOICES,
                    help="final alignment(s) to score, for every method alike")
    ap.add_argument("--iters", type=int, default=1000)
    ap.add_argument("--seeds", type=int, nargs="*", default=[0])
    ap.add_argument("--baseline-iters", type=int, default=50_000)
    ap.add_argument("--weights", default=None)
    ap.add_argument("--max-pairs", type=int, default=None)
    ap.add_argument("--out", default="benchmarks/screens/results/compare.json")
    ap.add_argument("--pairs-out", default=None,
                    help="also write every pair's record (one JSON object a line, with method, "
                         "benchmark, variant and seed) here, e.g. for benchmarks/fit_confidence.py")
    ap.add_argument("--cache-dir", default=str(DEFAULT_CACHE),
                    help="feature cache (a fresh folder makes every feature time a fresh one)")
    args = ap.parse_args(argv)

    report: dict = {"runs": {}, "targets": TARGETS, "seeds": args.seeds}
    pairs_file = open(args.pairs_out, "w") if args.pairs_out else None
    # One run per (variant, benchmark, seed, method): with ICP asked for, the same run also
    # scores the unrefined estimates, so "none" and "icp" compare the same RANSAC outcomes.
    refine_run = "icp" if "icp" in args.refines else "none"
    for variant in args.variants:
        for bench in args.benchmarks:
            by_refine: dict[str, dict[str, list[dict]]] = {r: {} for r in args.refines}
            for seed in args.seeds:  # seeds keypoints, rotations (rotated variant) and RANSAC
                for name in ["fpfh-ransac"] + args.methods:
                    iters = args.baseline_iters if name == "fpfh-ransac" else args.iters
                    method = make_method(name, iters=iters, weights=args.weights)
                    res = run_benchmark(args.data, bench, method, rotated=variant == "rotated",
                                        scenes=args.scenes, max_pairs=args.max_pairs, seed=seed,
                                        cache_dir=Path(args.cache_dir), progress=False,
                                        refine=refine_run)
                    print(f"seed {seed}\n{format_table(res)}", flush=True)
                    res["correct_matches_median"] = correct_matches_median(res["pairs"])
                    for record in res.pop("pairs"):
                        if pairs_file:
                            pairs_file.write(json.dumps({"method": name, "benchmark": bench, "variant": variant,
                                                         "seed": seed, **record}) + "\n")
                    for refine in args.refines:
                        view = res if refine == refine_run else {**res, **res["unrefined"]}
                        by_refine[refine].setdefault(name, []).append(view)
            for refine, runs in by_refine.items():
                key = f"{bench}/{variant}" + ("" if refine == "none" else f"/refine-{refine}")
                _report(report, key, runs, args)
    if pairs_file:
        pairs_file.close()
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
