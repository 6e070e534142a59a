"""Why the merge placed each scan where it did: every join of the pose graph's cluster growth,
judged against the recorded fragment poses.

For each development scene, merge every fragment as ``benchmarks/multiview.py`` does (the same
fold model, the same ``--pairs-dir`` cache, so a cached scene re-solves in seconds to minutes),
then list every join the final solve made (:func:`yoho.posegraph.join_record`) with its evidence:
the two clusters' sizes, the agreeing registrations (each right or wrong by the truth), how many
of them are independent (share no scan), their summed and largest confidence, the weight of the
best other placement, and the free-space conflict. A join is wrong when it places the joined
cluster more than 15 degrees or 0.5 m from where the recorded poses put it; the scans it
brought in are then placed wrong. Also listed: each scan placed wrong and the join that
brought it into its cluster.

    python benchmarks/merge_joins.py --data ../shared/data/3dmatch_test_predator \\
        --pairs-dir /tmp/yoho_merge_pairs --out benchmarks/results/merge/joins_diagnosis.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from common import write_report
from merge_eval import is_wrong, merge_scene
from multiview import add_merge_options, chosen_scenes, scene_parts, scene_weights, wrong_placements
from yoho.datasets import BENCHMARKS
from yoho.geometry import invert_transform, transform_errors


def judge_joins(result, truth: list) -> list[dict]:
    """Every join of ``result`` (a MergeResult) with its error against ``truth`` (per scan, its
    (4, 4) world pose) and each agreeing registration marked right or wrong."""
    out = []
    for j in result.joins:
        a, b = j["root_a"], j["root_b"]
        rre, rte = transform_errors(np.array(j["T_root_a_root_b"]), invert_transform(truth[a]) @ truth[b])
        agreeing = []
        for f in j["agreeing_edges"]:
            p = result.pairs[f]
            e_r, e_t = transform_errors(p.T_a_b, invert_transform(truth[p.a]) @ truth[p.b])
            agreeing.append({"scans": [p.a, p.b], "confidence": round(p.confidence, 4), "wrong": is_wrong(e_r, e_t),
                             "round": p.round})
        out.append({**{k: v for k, v in j.items() if k not in ("T_root_a_root_b", "agreeing_edges")},
                    "agreeing": agreeing,
                    "size_a": len(j["cluster_a"]), "size_b": len(j["cluster_b"]),
                    "RRE_deg": round(float(rre), 2), "RTE_m": round(float(rte), 3), "wrong": is_wrong(rre, rte)})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_merge_options(ap)
    args = ap.parse_args(argv)
    benches, names = chosen_scenes(ap, args)  # the output and the data, before the work
    bench = benches[BENCHMARKS[0]]
    report = {"scenes": {}}
    for name in names:
        per_bench, ids = scene_parts(benches, name)
        scene = per_bench[BENCHMARKS[0]]
        res, ids, _, seconds, _ = merge_scene(bench, scene, 0, scene_weights(name, args.weights, args.data), args.seed,
                                              "irls", Path(args.pairs_dir) if args.pairs_dir else None,
                                              args.workers, ids=ids, matching=args.matching)
        truth = [bench.fragment_pose(scene, k) for k in ids]
        joins = judge_joins(res, truth)
        wrong = wrong_placements(res, truth)
        wrong_scans = [{"scan": n, "fragment": ids[n], "component": res.component[n], "RRE_deg": round(rre, 1),
                        "RTE_m": round(rte, 2),
                        "joins": [k for k, j in enumerate(joins) if n in j["cluster_b"] or n in j["cluster_a"]]}
                       for n, rre, rte in wrong or []]
        report["scenes"][name] = {"placed_wrong": None if wrong is None else len(wrong), "wrong_scans": wrong_scans,
                                  "joins": joins, "wrong_joins": [k for k, j in enumerate(joins) if j["wrong"]],
                                  "n_scans": len(ids), "in_scene": int(sum(res.connected)),
                                  "unplaced": len(res.unplaced), "seconds": round(seconds, 1)}
        print(f"{name}: {len(joins)} joins, wrong {report['scenes'][name]['wrong_joins']}; "
              f"{len(wrong_scans)} scans placed wrong", flush=True)
        for k in report["scenes"][name]["wrong_joins"]:
            j = joins[k]
            print(f"  join {k}: {j['size_a']} + {j['size_b']} scans, {j['RRE_deg']} deg {j['RTE_m']} m; "
                  f"agreeing {[(a['scans'], a['confidence'], 'W' if a['wrong'] else 'R') for a in j['agreeing']]}; "
                  f"independent {j['independent']}, held {j['held']}, against {j['against']}, "
                  f"conflict {j['conflict']}", flush=True)
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
