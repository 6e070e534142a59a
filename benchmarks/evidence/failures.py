"""Failure analysis: the worst yoho-o pairs with a picture and a likely cause, and how the
calibrated confidence separates the ICP-refined pairs."""

from __future__ import annotations

import numpy as np
from fit_confidence import plot_reliability

from evidence.harness import BENCHMARKS, ROOT, Suite, fmt, main_run, view
from yoho.confidence import (
    ConfidenceModel,
    Evidence,
    assess,
    precision_recall,
    reliability,
)
from yoho.datasets import load_benchmark
from yoho.icp import (
    DEGENERATE_CONDITIONING,
    alignment_fitness,
    overlap_conditioning,
    prepare_icp_cloud,
)
from yoho.pipeline import REFERENCE_VOXEL
from yoho.plots import plot_registration


def run(suite: Suite) -> dict:
    """The five worst yoho-o pairs per benchmark (largest RMSE), with a picture and a cause, and
    how the calibrated confidence separates the ICP-refined pairs."""
    figures = suite.figures
    out: dict = {"worst": {}}
    for old in figures.glob("worst_*.png"):  # a previous run's pictures
        old.unlink()
    for bench_name in BENCHMARKS:
        bench = load_benchmark(suite.reg_root, bench_name)
        scenes = {s.name: s for s in bench.scenes}
        recs = [view(r, "none") for r in main_run(suite, "yoho-o", 1000, bench_name)["records"]]
        recs = sorted((r for r in recs if "rmse" in r), key=lambda r: -r["rmse"])[: suite.args.worst]
        rows = []
        for r in recs:
            scene = scenes[r["scene"]]
            pair = next(p for p in scene.pairs if (p.i, p.j) == (r["i"], r["j"]))
            src, tgt = bench.load_fragment(scene, r["j"]), bench.load_fragment(scene, r["i"])
            T_est = np.array(r["T_target_source"]) if "T_target_source" in r else None
            cause = likely_cause(src, tgt, pair.T_target_source, r)
            png = figures / f"worst_{bench_name}_{r['scene'][:20]}_{r['i']}_{r['j']}.png"
            if T_est is not None:
                plot_registration(png, src, tgt, T_est, title=f"{bench_name} {r['scene']} {r['j']}->{r['i']}: {cause}")
            rows.append({"scene": r["scene"], "i": r["i"], "j": r["j"], "rmse": r["rmse"], "RRE_deg": r["RRE_deg"],
                         "RTE_m": r["RTE_m"], "IR": r["IR"], "cause": cause,
                         "figure": str(png.relative_to(ROOT.parent)) if T_est is not None else None})
        out["worst"][bench_name] = rows
    # The confidence of every ICP-refined yoho-o pair against RR success.
    model = ConfidenceModel.load()
    probs, labels = [], []
    for bench_name in BENCHMARKS:
        for r in main_run(suite, "yoho-o", 1000, bench_name)["records"]:
            if "success" in r and r.get("icp_fitness") is not None and "evidence" in r:
                verdict = assess(Evidence(**r["evidence"]), REFERENCE_VOXEL, model=model)
                probs.append(verdict.confidence)
                labels.append(int(r["success"]))
    p, y = np.array(probs), np.array(labels)
    precision, recall = precision_recall(p, y) if len(p) else (None, None)
    fitted_on = (model.info.get("fitted_on_scenes") if model else None) or []
    scored_on = sorted({r["scene"] for b in BENCHMARKS for r in main_run(suite, "yoho-o", 1000, b)["records"]})
    out["confidence"] = {"n_pairs": len(p), "n_success": int(y.sum()) if len(y) else 0,
                         "precision_at_0.5": precision, "recall_at_0.5": recall,
                         "reliability": reliability(p, y) if len(p) else [],
                         "model_fitted_on_scenes": fitted_on,
                         "in_sample_scenes": sorted(set(fitted_on) & set(scored_on))}
    if len(p):
        plot_reliability(figures / "suite_confidence_reliability.png", p, y, title="suite")
    return out


def likely_cause(src: np.ndarray, tgt: np.ndarray, T_gt: np.ndarray, r: dict) -> str:
    """A one-line likely cause of a failed pair, from measurable properties of the pair."""
    a, b = prepare_icp_cloud(src, REFERENCE_VOXEL), prepare_icp_cloud(tgt, REFERENCE_VOXEL)
    overlap = alignment_fitness(a, b, T_gt)[0]
    cond = overlap_conditioning(a, b, T_gt)
    if r["RRE_deg"] < 15 and r["RTE_m"] < 0.3:
        return f"near miss (RRE {r['RRE_deg']:.1f} deg, RTE {r['RTE_m']:.2f} m): imprecise final estimate"
    if overlap < 0.3:
        return f"low overlap ({overlap:.0%} of the source within 2 voxels at the truth; IR {r['IR']:.1%})"
    if cond < DEGENERATE_CONDITIONING:
        return f"planar overlap (conditioning {cond:.3f} at the truth; overlap {overlap:.0%})"
    if r["IR"] < 0.02:
        return f"descriptor failure (IR {r['IR']:.1%} with {overlap:.0%} overlap)"
    if "T_target_source" in r:
        wrong_fit = alignment_fitness(a, b, np.array(r["T_target_source"]))[0]
        if wrong_fit >= 0.5 * overlap:
            return f"symmetric or repeated structure: the wrong pose fits {wrong_fit:.0%} (truth {overlap:.0%})"
    return f"few correct matches (IR {r['IR']:.1%}, overlap {overlap:.0%}): RANSAC picked a wrong consensus"


def render(part: dict, meta: dict) -> list[str]:
    L = ["### Failure analysis: the worst yoho-o 1k pairs (largest RMSE, origin, first seed)", ""]
    for bench, rows in part["worst"].items():
        L += [f"{bench}:", "", "| pair | RMSE m | RRE deg | IR | likely cause | picture |", "|---|---|---|---|---|---|"]
        for r in rows:
            L.append(f"| {r['scene'][:24]} {r['j']}->{r['i']} | {fmt(r['rmse'], 2)} | {fmt(r['RRE_deg'], 1)} | "
                     f"{fmt(r['IR'])} | {r['cause']} | `{r['figure']}` |")
        L.append("")
    c = part["confidence"]
    L += [f"Calibrated confidence (>= 0.5) of the ICP-refined yoho-o pairs against RR success: precision "
          f"{fmt(c['precision_at_0.5'])}, recall {fmt(c['recall_at_0.5'])} over {c['n_pairs']} pairs "
          f"({c['n_success']} successes); model fitted on {', '.join(c['model_fitted_on_scenes']) or '-'}"
          + (f" (in sample for {', '.join(c['in_sample_scenes'])})" if c["in_sample_scenes"] else "")
          + f". Figure: `{meta['figures_dir']}/suite_confidence_reliability.png`.", ""]
    return L
