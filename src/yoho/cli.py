"""The ``yoho`` command line: register, merge, benchmark, train, demo."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

from yoho import __version__
from yoho.errors import InputError, YohoError

EXAMPLES = """examples:
  yoho demo                                    register the built-in synthetic example pair
  yoho register scan_a.ply scan_b.ply --out T.txt --json
  yoho merge scan_*.ply --out merged.ply
  yoho benchmark --data ../shared/data/3dmatch_test_predator --benchmark 3DMatch --method yoho-o
  yoho train --data ../shared/data --out weights.npz --quick
"""


def _add_benchmark(sub) -> None:
    from yoho.cli_register import add_parallel_options, add_refine_option, positive_float, positive_int

    p = sub.add_parser(
        "benchmark", help="run a method on a 3DMatch-style benchmark",
        description="Score a method with the 3DMatch protocol (FMR, IR, RR) per scene; "
                    "scenes are found by listing DATA. Layouts: DATA/fragments/<scene>/cloud_bin_K.npz "
                    "+ DATA/benchmarks/<bench>/<scene>/gt.log, or DATA/<scene>/cloud_bin_K.ply + "
                    "DATA/<scene>-evaluation/gt.log.")
    p.add_argument("--data", required=True, help="dataset root folder")
    p.add_argument("--benchmark", default="3DMatch", help="3DMatch or 3DLoMatch")
    from yoho.methods import available_methods

    p.add_argument("--method", default="yoho-o", choices=available_methods(),
                   help="yoho-o, yoho-c, ransac; the peers fpfh-ransac (baselines extra) and kiss-matcher "
                        "(kiss extra); default yoho-o")
    p.add_argument("--voxel-size", type=positive_float, default=None,
                   help="the method's voxel size in metres (default: its own, 0.025 for yoho methods, "
                        "0.05 for fpfh-ransac and kiss-matcher)")
    p.add_argument("--keypoints", type=positive_int, default=5000, help="keypoints per fragment (yoho methods)")
    p.add_argument("--iters", type=positive_int, default=None,
                   help="RANSAC iterations (default: 1000 for yoho methods, 50000 for fpfh-ransac)")
    p.add_argument("--max-pairs", type=positive_int, default=None, help="first K pairs of each scene only")
    p.add_argument("--scenes", nargs="*", default=None, help="only these scene names")
    p.add_argument("--rotated", action="store_true", help="rotate every fragment randomly (seeded)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--weights", default=None, help="weights .npz (default: the shipped ones)")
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


def _cmd_benchmark(args) -> int:
    from yoho.benchmark import DEFAULT_CACHE, format_table, run_benchmark
    from yoho.methods import make_method

    if args.out:  # before any work: a long run must not end in a failed write
        from yoho.io import check_writable

        try:
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"--out {args.out}: cannot create its folder ({exc})") from None
        check_writable(args.out, "--out")
    method = make_method(args.method, iters=args.iters, num_keypoints=args.keypoints,
                         weights=args.weights, voxel_size=args.voxel_size)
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
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(results, indent=1) + "\n")
        print(f"wrote {args.out}", file=sys.stderr if args.json else sys.stdout)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="yoho", description="Point-cloud registration with rotation-equivariant descriptors.",
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"yoho {__version__}")
    parser.add_argument("--config", default=None,
                        help="TOML file of option defaults, one [section] per command (see yoho dump-config)")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_benchmark(sub)
    try:
        from yoho import cli_register

        cli_register.add_commands(sub)
    except ImportError:  # pragma: no cover
        pass
    sub.add_parser("dump-config", help="print the effective configuration (defaults, --config file) as TOML")
    return parser


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {name: p for name, p in action.choices.items() if name != "dump-config"}


def main(argv: list[str] | None = None) -> int:
    from yoho import config

    parser = build_parser()
    commands = _subparsers(parser)
    warnings.simplefilter("default")
    warnings.formatwarning = lambda msg, *a, **k: f"warning: {msg}\n"
    try:
        pre, _ = parser.parse_known_args(argv)
        if pre.config:  # the file sets defaults; the command line still overrides them
            for section, values in config.load(pre.config, commands).items():
                commands[section].set_defaults(**values)
                for action in config.options(commands[section]).values():
                    if action.dest in values:
                        action.required = False  # given by the file
        args = parser.parse_args(argv)
        if args.command == "dump-config":
            print(config.dump(commands), end="")
            return 0
        handler = {"benchmark": _cmd_benchmark}.get(args.command) or getattr(args, "handler", None)
        return int(handler(args) or 0)
    except YohoError as exc:
        print(f"yoho: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("yoho: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
