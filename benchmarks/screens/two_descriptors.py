"""Two descriptors' matches together: yoho-o on one scene's pairs of both benchmarks when
RANSAC gets the mutual matches of two networks at once (each match's rotation from the network
whose descriptors matched it), against stored records of either network alone.

The two networks read the same keypoints (the keypoints do not depend on the weights; checked on
every fragment): the first network's mutual matches, then the second's that are not among them.
RANSAC, its hypothesis selection and the second look (:func:`yoho.pipeline.judge`, with the first
network's rotations for the evidence) are as shipped; the harness refines by ICP as the yardstick
does. Beside the judged pick, the plain pick (RANSAC's, no second look) is scored too, for RR
without ICP against records made before the second look.

    python benchmarks/screens/two_descriptors.py --data ../shared/data/3dmatch_test_predator \\
        --scene SCENE --weights FOLD_A.npz --second-weights FOLD_B.npz \\
        --confidence benchmarks/results/confidence_free_space/folds/SCENE.json \\
        --baseline NAME=RECORDS.jsonl.gz ... --out benchmarks/screens/results/two_descriptors_SCENE.json

``--baseline`` names stored per-pair records of ``benchmarks/folds.py`` (the same scene and
seed); the report gives each one's figures and the paired difference (95 % bootstrap over
pairs) of the two descriptors against it. A screen, not the yardstick: one scene, one seed, and
the confidence model was fitted on registrations of the first network alone.
"""
from __future__ import annotations

import argparse
import gzip
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: common.py, folds.py
from common import write_report  # noqa: E402
from folds import FIGURES, paired, per_pair, summarise  # noqa: E402

from yoho import pipeline as P  # noqa: E402
from yoho.benchmark import _pose_scores, run_benchmark  # noqa: E402
from yoho.confidence import MODEL_ENV  # noqa: E402
from yoho.datasets import BENCHMARKS, load_benchmark  # noqa: E402
from yoho.errors import InputError  # noqa: E402
from yoho.io import check_writable  # noqa: E402


class TwoDescriptors(P.YohoMethod):
    """yoho-o on the matches of two networks (:class:`yoho.pipeline.YohoMethod` with
    ``second_weights``), keeping RANSAC's plain pick beside the judged one."""

    def __init__(self, weights: str, second_weights: str):
        super().__init__("yoho-o", weights=weights, second_weights=second_weights)

    def _estimate(self, source, target, seed, verify):
        res, info, corr = super()._estimate(source, target, seed, verify)
        info["plain"] = res.T_target_source.tolist()
        return res, info, corr


def read_records(path: Path, scene: str, seed: int) -> list[dict]:
    """The records of ``benchmarks/folds.py`` in ``path`` (its first line a header naming the
    scene, seed and weights), checked to be of ``scene`` and ``seed``: InputError otherwise."""
    try:
        with gzip.open(path, "rt") as fh:
            lines = fh.read().splitlines()
        header = json.loads(lines[0]) if lines else {}
    except (OSError, EOFError, ValueError) as exc:
        raise InputError(f"{path}: not records of benchmarks/folds.py ({exc})") from None
    if not isinstance(header, dict) or "weights_sha1" not in header:
        raise InputError(f"{path}: not records of benchmarks/folds.py (no header naming their weights)")
    if header.get("scene") != scene or header.get("seed") != seed:
        raise InputError(f"{path}: records of scene {header.get('scene')} seed {header.get('seed')}, "
                         f"not of {scene} seed {seed}")
    return [json.loads(line) for line in lines[1:]]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--scene", required=True)
    ap.add_argument("--weights", required=True, help="the first network (its rotations judge the evidence)")
    ap.add_argument("--second-weights", required=True)
    ap.add_argument("--confidence", type=Path, default=None, help="confidence model (default: the shipped one)")
    ap.add_argument("--baseline", action="append", default=[], metavar="NAME=RECORDS.jsonl.gz")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache-dir", type=Path, default=None, help="feature cache (default: none)")
    ap.add_argument("--bootstrap", type=int, default=10_000)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    baselines = {}
    for spec in args.baseline:
        name, sep, path = spec.partition("=")
        if not sep or not Path(path).is_file():
            ap.error(f"--baseline {spec}: give NAME=RECORDS.jsonl.gz of an existing file")
        try:
            baselines[name] = read_records(Path(path), args.scene, args.seed)
        except InputError as exc:
            ap.error(f"--baseline {name}: {exc}")
    for p in (args.weights, args.second_weights, args.confidence):
        if p is not None and not Path(p).is_file():
            ap.error(f"no such file: {p}")
    try:
        check_writable(args.out, "--out", make_parent=True)
        if not any(sc.name == args.scene for b in BENCHMARKS for sc in load_benchmark(args.data, b).scenes):
            ap.error(f"--scene {args.scene}: not a scene of {args.data}")
    except InputError as exc:
        ap.error(str(exc))
    if args.confidence is not None:
        os.environ[MODEL_ENV] = str(args.confidence)
    t0 = time.perf_counter()
    records, plain = [], []
    for bench_name in BENCHMARKS:
        method = TwoDescriptors(args.weights, args.second_weights)
        res = run_benchmark(args.data, bench_name, method, scenes=[args.scene], seed=args.seed,
                            cache_dir=args.cache_dir, progress=False, refine="icp", workers=args.workers,
                            pair_hook=lambda s, t, o, g: {"plain": o.info["plain"],
                                                          "matches_second": o.info["second_matches"]})
        bench = load_benchmark(args.data, bench_name)
        pairs = {(p.i, p.j): p for sc in bench.scenes if sc.name == args.scene for p in sc.pairs}
        for r in res["pairs"]:
            p = pairs[(r["i"], r["j"])]
            T_gt, info = bench.pair_ground_truth(p)
            T_plain = np.array(r.pop("plain"))
            rec = {"method": "yoho-o", "benchmark": bench_name, "variant": "origin", "seed": args.seed, **r}
            records.append(rec)
            if "success" in rec:  # the plain pick, scored as an unrefined estimate
                plain.append({**rec, "unrefined": _pose_scores(T_plain, T_gt, info, p)})
    seconds = time.perf_counter() - t0
    cand, cand_plain = per_pair(records), per_pair(plain)
    report = {"command": " ".join(sys.argv), "scene": args.scene, "seed": args.seed, "weights": args.weights,
              "second_weights": args.second_weights, "confidence": str(args.confidence or "shipped"),
              "seconds": seconds,
              "two_descriptors": {b: summarise([r for r in records if r["benchmark"] == b]) for b in BENCHMARKS},
              "plain_pick_RR": {b: summarise([r for r in plain if r["benchmark"] == b])["RR"] for b in BENCHMARKS},
              "matches_second_median": float(np.median([r["matches_second"] for r in records])),
              "baselines": {}}
    for name, recs in baselines.items():
        base = per_pair(recs)
        scopes = {**{b: (b,) for b in BENCHMARKS}, "both": BENCHMARKS}
        report["baselines"][name] = {
            "figures": {b: summarise([r for r in recs if r["benchmark"] == b]) for b in BENCHMARKS},
            "paired": {s: paired(base, cand, bs, args.bootstrap, 0) for s, bs in scopes.items()},
            "paired_plain_RR": {s: paired(base, cand_plain, bs, args.bootstrap, 0)["RR"] for s, bs in scopes.items()}}
    write_report(args.out, report)
    for b in BENCHMARKS:
        f = report["two_descriptors"][b]
        print(f"{b}: FMR {f['FMR']:.3f} IR {f['IR']:.3f} RR none {f['RR']:.3f} (plain pick "
              f"{report['plain_pick_RR'][b]:.3f}) icp {f['RR_icp']:.3f}, correct {f['correct_matches_median']:.0f}")
    for name, b in report["baselines"].items():
        for s, d in b["paired"].items():
            print(f"  minus {name}, {s}: " + ", ".join(f"{k} {100 * d[k]['diff']:+.1f} [{100 * d[k]['low']:+.1f}, "
                                                       f"{100 * d[k]['high']:+.1f}]" for k in FIGURES if k in d)
                  + f"; plain pick RR {100 * b['paired_plain_RR'][s]['diff']:+.1f} "
                    f"[{100 * b['paired_plain_RR'][s]['low']:+.1f}, {100 * b['paired_plain_RR'][s]['high']:+.1f}]")
    print(f"{seconds:.0f} s; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
