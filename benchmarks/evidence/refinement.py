"""RR against the RMSE threshold tau_r (paper Table 3), without and with the ICP refinement."""

from __future__ import annotations

import numpy as np

from evidence.harness import BENCHMARKS, REFINE_ROWS, Suite, fmt, main_run, view

TAUS = [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.5]
"""RMSE thresholds (metres); 0.2 m is the 3DMatch protocol's."""


def run(suite: Suite) -> dict:
    out = {}
    for bench in BENCHMARKS:
        for name, iters in REFINE_ROWS:
            for refine in ("none", "icp"):
                per_seed = []
                for seed in suite.args.seeds:
                    recs = [view(r, refine) for r in main_run(suite, name, iters, bench, seed)["records"]]
                    scenes = sorted({r["scene"] for r in recs})
                    per_tau = []
                    for tau in TAUS:
                        per_scene = [np.mean([r["rmse"] <= tau for r in recs if r["scene"] == s and "rmse" in r])
                                     for s in scenes if any("rmse" in r for r in recs if r["scene"] == s)]
                        per_tau.append(float(np.mean(per_scene)))
                    per_seed.append(per_tau)
                out[f"{name} {iters}|{bench}|{refine}"] = dict(zip(map(str, TAUS), np.mean(per_seed, axis=0).tolist()))
    return out


def render(part: dict, meta: dict) -> list[str]:
    L = ["### RR against the RMSE threshold tau_r (paper Table 3), origin, mean over seeds", "",
         "| method | benchmark | refine | " + " | ".join(f"{t} m" for t in TAUS) + " |", "|---|---|---|" + "---|" * len(TAUS)]
    for bench in BENCHMARKS:
        for name, iters in REFINE_ROWS:
            for refine in ("none", "icp"):
                c = part[f"{name} {iters}|{bench}|{refine}"]
                L.append(f"| {name} | {bench} | {refine} | " + " | ".join(fmt(c[str(t)]) for t in TAUS) + " |")
    return L + [""]
