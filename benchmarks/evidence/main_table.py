"""Main table (paper Table 1): FMR / IR / RR of every method, origin and rotated, mean over scenes."""

from __future__ import annotations

import numpy as np

from evidence.harness import BENCHMARKS, MAIN_ROWS, Suite, fmt, main_run, row_label


def run(suite: Suite) -> dict:
    args = suite.args
    table = {}
    for variant in ("origin", "rotated"):
        seeds = args.seeds if variant == "origin" else args.seeds[:args.rotated_seeds]
        for bench in BENCHMARKS:
            for name, iters in MAIN_ROWS:
                per_seed = []
                for seed in seeds:
                    result = (main_run(suite, name, iters, bench, seed) if variant == "origin"
                              else suite.run(name, iters, bench, variant, seed))
                    per_seed.append(Suite.scores(result))
                table[f"{name} {iters}|{bench}|{variant}"] = {
                    "FMR": float(np.mean([s["FMR"] for s in per_seed])),
                    "IR": float(np.mean([s["IR"] for s in per_seed])),
                    "RR": float(np.mean([s["RR"] for s in per_seed])),
                    "RR_per_seed": [s["RR"] for s in per_seed], "seeds": seeds}
    return table


def render(part: dict, meta: dict) -> list[str]:
    L = ["### Main table (paper Table 1): FMR / IR / RR, mean over scenes", "",
         "| method | 3DMatch origin | 3DMatch rotated | 3DLoMatch origin | 3DLoMatch rotated |", "|---|---|---|---|---|"]
    for name, iters in MAIN_ROWS:
        cells = []
        for bench in BENCHMARKS:
            for variant in ("origin", "rotated"):
                c = part.get(f"{name} {iters}|{bench}|{variant}")
                cells.append(f"{fmt(c['FMR'])} / {fmt(c['IR'])} / **{fmt(c['RR'])}**" if c else "-")
        L.append(f"| {row_label(name, iters)} | " + " | ".join(cells) + " |")
    return L + [""]
