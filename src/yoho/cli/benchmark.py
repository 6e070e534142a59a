"""``yoho benchmark``: a method over a 3DMatch-style benchmark, scored by the 3DMatch protocol."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from yoho.cli.options import (add_matching_option, add_method_options, add_parallel_options, add_refine_option,
                               add_second_weights_option, positive_float, positive_int)
from yoho.errors import InputError


def _cmd_benchmark(args) -> int:
    from yoho.benchmark import DEFAULT_CACHE, format_table, run_benchmark
    from yoho.methods import make_method
    from yoho.pipeline import check_matching_for, check_second

    if args.out:  # before any work: a long run must not end in a failed write
        from yoho.io import check_writable

        try:
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"--out {args.out}: cannot create its folder ({exc})") from None
        check_writable(args.out, "--out")
    check_matching_for(args.method, args.matching)
    if args.second_weights is not None:
        check_second(args.method, args.matching)
    method = make_method(args.method, iters=args.iters, num_keypoints=args.keypoints,
                         weights=args.weights, voxel_size=args.voxel_size, matching=args.matching,
                         second_weights=args.second_weights)
    cache = None if args.no_cache else Path(args.cache_dir) if args.cache_dir else DEFAULT_CACHE
    results = run_benchmark(args.data, args.benchmark, method, max_pairs=args.max_pairs,
                            rotated=args.rotated, seed=args.seed, cache_dir=cache,
                            scenes=args.scenes, progress=not args.quiet, refine=args.refine,
                            sample_keypoints=args.sample_keypoints, workers=args.workers,
                            scheduler=args.scheduler)
    if args.json:
        print(json.dumps({k: v for k, v in results.items() if k != "pairs"}, indent=1))
    else:
        print(format_table(results))
    if args.out:  # its folder was made before the run
        Path(args.out).write_text(json.dumps(results, indent=1) + "\n")
        print(f"wrote {args.out}", file=sys.stderr if args.json else sys.stdout)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser(
        "benchmark", help="run a method on a 3DMatch-style benchmark",
        description="Score a method with the 3DMatch protocol (FMR, IR, RR) per scene; "
                    "scenes are found by listing DATA. Layouts: DATA/fragments/<scene>/cloud_bin_K.npz "
                    "+ DATA/benchmarks/<bench>/<scene>/gt.log, or DATA/<scene>/cloud_bin_K.ply + "
                    "DATA/<scene>-evaluation/gt.log.")
    p.add_argument("--data", required=True, help="dataset root folder")
    p.add_argument("--benchmark", default="3DMatch", help="3DMatch or 3DLoMatch")
    add_method_options(p)
    add_second_weights_option(p)
    p.add_argument("--voxel-size", type=positive_float, default=None,
                   help="the method's voxel size in metres (default: its own, 0.025 for yoho methods, "
                        "0.05 for fpfh-ransac and kiss-matcher)")
    p.add_argument("--keypoints", type=positive_int, default=5000, help="keypoints per fragment (yoho methods)")
    add_matching_option(p)
    p.add_argument("--max-pairs", type=positive_int, default=None, help="first K pairs of each scene only")
    p.add_argument("--scenes", nargs="*", default=None, help="only these scene names")
    p.add_argument("--rotated", action="store_true", help="rotate every fragment randomly (seeded)")
    p.add_argument("--cache-dir", default=None, help="feature cache (default ~/.cache/yoho/features)")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the feature cache")
    p.add_argument("--out", default=None, help="write the results JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the results JSON (without per-pair records) "
                                                       "instead of the table")
    p.add_argument("--sample-keypoints", type=positive_int, default=None,
                   help="register on a seeded random subset of K of each fragment's keypoints "
                        "(the paper's #Samples sweep; default: all)")
    add_refine_option(p, "none")  # the paper's protocol: no refinement
    add_parallel_options(p)
    p.set_defaults(handler=_cmd_benchmark)
