"""Feature time per fragment at 5000 keypoints, in one process, alternating on the same kitchen
fragments (default 6):

* ``chunked``: the shipped weights as ``yoho`` runs them (backbone + embedder 512 patches a pass);
* ``one-pass``: the same weights, backbone + embedder over all patches at once (before the verification round);
* ``density``: the old density-only encoding (fold 1's before-weights), chunked;
* every ``--candidate NAME=WEIGHTS`` (a candidate encoding, e.g. the two-scale patch), chunked,
  so that each candidate's time stands beside the shipped one's in the same run;
* every ``--second NAME=WEIGHTS``: the shipped weights with this second network on the same
  keypoints, as ``register --second-weights`` runs them (the split printed is the first
  network's; the total is both).

Prints the median per fragment and its split, checks that chunked and one-pass features are
equal, and writes benchmarks/results/feature_time.json.

    python benchmarks/feature_time.py [--data ../shared/data/3dmatch_test_predator] [--fragments 6]
"""
import argparse
import json
import time
from pathlib import Path

import numpy as np

from yoho.datasets import load_benchmark
from yoho.errors import InputError
from yoho.io import check_writable
from yoho.nn import YohoNetworks
from yoho.pipeline import YohoExtractor


class OnePass(YohoNetworks):
    """The networks with the whole batch in one backbone + embedder pass."""

    def describe(self, hist, group_dtype=np.float32, chunk=None):
        return super().describe(hist, group_dtype, chunk=max(len(hist), 1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/3dmatch_test_predator")
    ap.add_argument("--fragments", type=int, default=6)
    ap.add_argument("--candidate", action="append", default=[], help="NAME=WEIGHTS, timed beside the shipped")
    ap.add_argument("--second", action="append", default=[],
                    help="NAME=WEIGHTS, a second network beside the shipped one, timed as a pair")
    ap.add_argument("--out", default="benchmarks/results/feature_time.json")
    args = ap.parse_args()
    try:
        check_writable(args.out, "--out", make_parent=True)
    except InputError as exc:
        ap.error(str(exc))
    bench = load_benchmark(args.data, "3DMatch")
    scene = bench.scenes[0]
    frags = [bench.load_fragment(scene, k) for k in range(args.fragments)]
    shipped = "src/yoho/weights/yoho_pn.npz"
    extractors = {"chunked": YohoExtractor(YohoNetworks.load(shipped)),
                  "one-pass": YohoExtractor(OnePass.load(shipped)),
                  "density": YohoExtractor(YohoNetworks.load("benchmarks/weights/density/yoho_pn_val_mit_lab.npz"))}
    for spec in args.candidate:
        name, path = spec.split("=", 1)
        extractors[name] = YohoExtractor(YohoNetworks.load(path))
    for spec in args.second:
        name, path = spec.split("=", 1)
        extractors[name] = YohoExtractor(YohoNetworks.load(shipped), second=YohoNetworks.load(path))
    for e in extractors.values():  # warm-up: caches, derived kernels
        e.extract(frags[0])
    rows = {name: [] for name in extractors}
    equal = True
    for f in frags:
        out = {}
        for name, e in extractors.items():
            t0 = time.perf_counter()
            out[name] = e.extract(f)
            rows[name].append([time.perf_counter() - t0, *out[name]["timing"]])
        equal &= all(np.array_equal(out["chunked"][k], out["one-pass"][k]) for k in ("descriptors", "f0", "fl"))
    summary = {}
    for name, v in rows.items():
        med = np.median(np.array(v), axis=0)
        summary[name] = {"total_s": med[0], "patches_s": med[1], "binning_s": med[2], "networks_s": med[3]}
        print(f"{name:12s} median {med[0]:.2f} s per fragment (patches {med[1]:.2f}, binning {med[2]:.2f}, "
              f"backbone + embedder {med[3]:.2f})")
    ratio = summary["chunked"]["total_s"] / summary["one-pass"]["total_s"]
    print(f"chunked / one-pass: x{ratio:.2f}; features equal: {equal}")
    result = {"scene": scene.name, "fragments": args.fragments, "keypoints": 5000, "median": summary,
              "chunked_over_one_pass": ratio, "chunked_equals_one_pass": bool(equal),
              "candidates": dict(s.split("=", 1) for s in args.candidate),
              "seconds": dict(s.split("=", 1) for s in args.second)}
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
