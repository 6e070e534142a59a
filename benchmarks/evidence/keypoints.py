"""Sampled keypoints (paper Table 6): FMR / IR / RR with fewer keypoints per fragment."""

from __future__ import annotations

from evidence.harness import BENCHMARKS, ITERATION_ROWS, LABELS, Suite, fmt, main_run

FULL = 5000
"""Keypoints per yoho fragment: a sample of this many is the main run itself."""


def run(suite: Suite) -> dict:
    out = {}
    for bench in BENCHMARKS:
        for name, iters in ITERATION_ROWS:
            for k in suite.args.samples:
                if k >= FULL and name != "fpfh-ransac":
                    result = main_run(suite, name, iters, bench)
                else:
                    result = suite.run(name, iters, bench, "origin", suite.args.seeds[0], sample=k)
                out[f"{name} {iters}|{bench}|{k}"] = Suite.scores(result)
    return out


def render(part: dict, meta: dict) -> list[str]:
    ks = meta["samples"]
    L = ["### Sampled keypoints (paper Table 6): FMR / IR / RR, origin, first seed", "",
         "| method | benchmark | " + " | ".join(map(str, ks)) + " |", "|---|---|" + "---|" * len(ks)]
    for bench in BENCHMARKS:
        for name, iters in ITERATION_ROWS:
            cells = [part.get(f"{name} {iters}|{bench}|{k}") for k in ks]
            L.append(f"| {LABELS.get(name, name)} | {bench} | " + " | ".join(
                f"{fmt(c['FMR'])} / {fmt(c['IR'])} / {fmt(c['RR'])}" if c else "-" for c in cells) + " |")
    return L + [""]
