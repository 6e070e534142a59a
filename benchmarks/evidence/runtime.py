"""Runtime (paper Table 7): per-fragment features, per-pair matching + RANSAC, peak memory."""

from __future__ import annotations

from evidence.harness import BENCHMARKS, MAIN_ROWS, Suite, fmt, main_run, row_label


def run(suite: Suite) -> dict:
    out = {}
    for bench in BENCHMARKS:
        for name, iters in MAIN_ROWS:
            t = main_run(suite, name, iters, bench)["timing"]
            out[f"{name} {iters}|{bench}"] = {
                "t1_s_per_fragment": t["feature_s_total"] / max(1, t["n_fragments"]),
                "t2_s_per_pair": t["registration_s_total"] / max(1, t["n_pairs"]),
                "icp_s_per_pair": (t["icp_s_total"] / t["n_pairs"]) if t["icp_s_total"] else None,
                "T_s": t["feature_s_total"] + t["registration_s_total"],
                "n_fragments": t["n_fragments"], "n_pairs": t["n_pairs"],
                "peak_rss_mb_so_far": t["peak_rss_mb"]}
    return out


def render(part: dict, meta: dict) -> list[str]:
    L = ["### Runtime (paper Table 7), this machine, origin, first seed", "",
         "t1: feature extraction per fragment (as measured when extracted; cached features keep their time), "
         "t2: matching + RANSAC per pair, T: t1 over all fragments + t2 over all pairs. Both are single-core task "
         "times (the suite runs its tasks on `--workers` processes, one BLAS thread each). Peak RSS is the suite "
         "process's so far plus its workers' (an upper bound for each method).", "",
         "| method | benchmark | t1 s | t2 s | ICP s | T s | fragments | pairs | peak RSS MB |",
         "|---|---|---|---|---|---|---|---|---|"]
    for bench in BENCHMARKS:
        for name, iters in MAIN_ROWS:
            c = part.get(f"{name} {iters}|{bench}")
            if c is None:
                continue
            L.append(f"| {row_label(name, iters)} | {bench} | {fmt(c['t1_s_per_fragment'])} | "
                     f"{fmt(c['t2_s_per_pair'])} | {fmt(c['icp_s_per_pair'])} | {fmt(c['T_s'], 0)} | "
                     f"{c['n_fragments']} | {c['n_pairs']} | {fmt(c['peak_rss_mb_so_far'], 0)} |")
    return L + [""]
