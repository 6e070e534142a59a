"""Iterations to the first correct hypothesis (paper Fig. 9), from the main runs' pair hook."""

from __future__ import annotations

import numpy as np

from evidence.harness import (
    BENCHMARKS,
    ITERATION_ROWS,
    MAX_HYPOTHESES,
    Suite,
    fmt,
    main_run,
)
from yoho.plots import pyplot

WITHIN = (1, 10, 100, 1000, 10_000, 50_000)


def run(suite: Suite) -> dict:
    grid = np.unique(np.round(np.geomspace(1, MAX_HYPOTHESES, 60)).astype(int))
    out = {}
    for bench in BENCHMARKS:
        for name, iters in ITERATION_ROWS:
            recs = main_run(suite, name, iters, bench)["records"]
            first = np.array([r["first_correct"] if r.get("first_correct") else np.inf for r in recs])
            out[f"{name}|{bench}"] = {
                "n_pairs": len(first), "never": int(np.isinf(first).sum()),
                "median_first_correct": float(np.median(first)) if len(first) else None,
                "fraction_within": {int(n): float(np.mean(first <= n)) for n in WITHIN},
                "curve": [float(np.mean(first <= n)) for n in grid]}
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, bench in zip(axes, BENCHMARKS):
        for name, _ in ITERATION_ROWS:
            ax.semilogx(grid, out[f"{name}|{bench}"]["curve"], label=name)
        ax.set(title=bench, xlabel="hypotheses drawn", ylim=(0, 1))
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("fraction of pairs with a correct hypothesis")
    axes[0].legend(fontsize=8)
    fig.suptitle("iterations to the first correct hypothesis (RRE < 15 deg, RTE < 0.3 m)", fontsize=10)
    fig.tight_layout()
    fig.savefig(suite.figures / "iterations_to_success.png", dpi=110)
    plt.close(fig)
    return out


def render(part: dict, meta: dict) -> list[str]:
    L = ["### Iterations to the first correct hypothesis (paper Fig. 9): fraction of pairs", "",
         "Hypotheses as each estimator draws them (fpfh: uniform triplets on its mutual matches, "
         "not Open3D's sampler); correct: RRE < 15 deg and RTE < 0.3 m. "
         f"Figure: `{meta['figures_dir']}/iterations_to_success.png`.", "",
         "| method | benchmark | <= 1 | <= 10 | <= 100 | <= 1000 | <= 10k | <= 50k | median |",
         "|---|---|---|---|---|---|---|---|---|"]
    for bench in BENCHMARKS:
        for name, _ in ITERATION_ROWS:
            c = part[f"{name}|{bench}"]
            fw = c["fraction_within"]  # int keys when fresh, str keys when read back from JSON
            L.append(f"| {name} | {bench} | " + " | ".join(fmt(fw[n] if n in fw else fw.get(str(n)), 2) for n in WITHIN)
                     + f" | {fmt(c['median_first_correct'], 0)} |")
    return L + [""]
