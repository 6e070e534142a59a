"""Multiview registration scored as SGHR scores it: merge every fragment of a scene, then score
every gt.log pair of both benchmarks on the relative pose the merged poses imply.

For each scene, all its fragments (those either benchmark names) are merged with
``yoho.multiway.merge_scans``; a pair (i, j) is then estimated as T_i_j = inv(T_c_i) T_c_j from
the two scans' poses in their component c, and scored by the official RR test (RMSE under
gt.info <= 0.2 m, pairs with j - i > 1). A pair with an unplaced scan, or with its scans in two
components, fails. Reported per scene and as the mean over scenes: RR of both benchmarks, the
pairs lost to an unplaced or split scan, the fraction of scans placed (in the scene, and in
any component), the scans placed wrong (more than 15 degrees or 0.5 m from their recorded
pose relative to their component's first scan), the strongest refused join between every two
groups left apart, each judged right or wrong by the recorded poses (``joins_refused``: what
the merge's rules cost and saved), the rotation and translation error ECDF of the RR pairs, time
and peak memory,
and the same for the first round of registrations alone (the merge before scans left outside
get more candidates: ``first_round``) and for all pairwise registrations without the component
joins (``before_joins``: :func:`yoho.multiway.join_components`);
with ``--pair-icp`` also the RR after re-registering every placed pair by ICP started at its
merged pose (how many pairs the merge turns right that way).

Which weights merge which scene: ``--weights`` for all; by default each development scene is
merged by the shipped recipe's fold model that held it out (``benchmarks/folds.py``), and a scene
no fold model held out by the shipped weights (a held-out benchmark scene, which they never saw).
A ``yoho make-scenes`` folder is a 3DMatch-layout root too: a re-scan of a development scene is
merged by the fold model that held out that scene (which saw neither it nor its re-scans), and a
procedural room by the shipped weights, which trained on it (so a room's figures test the
merge's rules on exact poses and symmetric rooms, not features on an unseen scene).

    python benchmarks/multiview.py --data ../shared/data/3dmatch_test_predator --workers 2 \
        --pairs-dir /tmp/yoho_merge_pairs --out benchmarks/results/multiview.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from common import write_report
from evidence.harness import held_out_scene, peak_rss_mb
from merge_eval import is_wrong, merge_scene
from yoho.multiway import GROUP_TURN_MIN_SCANS, place_scans
from yoho.datasets import BENCHMARKS, load_benchmark
from yoho.errors import InputError
from yoho.geometry import invert_transform, transform_errors
from yoho.icp import prepare_icp_cloud
from yoho.io import check_writable
from yoho.matching import MATCHINGS
from yoho.pipeline import REFERENCE_VOXEL
from yoho.nn import second_weights_path
from yoho.metrics import counts_for_registration_recall, information_is_scorable, is_registration_success

ROTATION_STEPS_DEG = (1.0, 2.0, 5.0, 10.0, 15.0, 30.0)
TRANSLATION_STEPS_M = (0.05, 0.1, 0.2, 0.5, 1.0)


def implied_pose(result, n_i: int, n_j: int) -> np.ndarray | None:
    """T_i_j (maps scan j into scan i, 4 x 4) from the merged poses of scans n_i and n_j (indices
    into the merged list), or None when either is unplaced or they lie in different components."""
    c_i, c_j = result.component[n_i], result.component[n_j]
    if c_i is None or c_j is None or c_i != c_j:
        return None
    return invert_transform(result.T_component_scan[n_i]) @ result.T_component_scan[n_j]


def score_pairs(result, ids: list[int], bench, icp_cloud=None) -> dict:
    """The RR of one benchmark's pairs of a scene from the merged poses, with the pairs lost to
    an unplaced or split scan and each RR pair's errors. With ``icp_cloud`` (fragment id ->
    :class:`yoho.icp.IcpCloud`), every pair the merge placed is also re-registered by ICP
    started at its merged pose: "RR_icp", and the pairs that this turns right and wrong."""
    from yoho.icp import refine_icp

    index = {k: n for n, k in enumerate(ids)}
    rows = []
    for scene in bench.scenes:
        for pair in scene.pairs:
            if not counts_for_registration_recall(pair.i, pair.j):
                continue
            T_gt, info = bench.pair_ground_truth(pair)
            if not information_is_scorable(info):
                continue
            T = implied_pose(result, index[pair.i], index[pair.j])
            if T is None:
                placed = result.component[index[pair.i]] is not None and result.component[index[pair.j]] is not None
                rows.append({"i": pair.i, "j": pair.j, "success": False, "lost": "split" if placed else "unplaced"})
                continue
            rre, rte = transform_errors(T, T_gt)
            row = {"i": pair.i, "j": pair.j, "success": is_registration_success(T, T_gt, info),
                   "RRE_deg": rre, "RTE_m": rte}
            if icp_cloud is not None:
                T_icp = refine_icp(icp_cloud(pair.j), icp_cloud(pair.i), T).T_target_source
                row["success_icp"] = is_registration_success(T_icp, T_gt, info)
            rows.append(row)
    n = len(rows)
    errs = [r for r in rows if "RRE_deg" in r]
    return {"n_rr_pairs": n, "RR": float(np.mean([r["success"] for r in rows])) if n else float("nan"),
            "lost_unplaced": sum(r.get("lost") == "unplaced" for r in rows),
            "lost_split": sum(r.get("lost") == "split" for r in rows),
            # the fraction of all RR pairs within each step (a lost pair is within none)
            "rotation_ecdf": {str(t): sum(r["RRE_deg"] <= t for r in errs) / n if n else None
                              for t in ROTATION_STEPS_DEG},
            "translation_ecdf": {str(t): sum(r["RTE_m"] <= t for r in errs) / n if n else None
                                 for t in TRANSLATION_STEPS_M},
            "pairs": rows,
            **({"RR_icp": float(np.mean([r.get("success_icp", False) for r in rows])) if n else float("nan"),
                "icp_turned_right": sum(r.get("success_icp", False) and not r["success"] for r in rows),
                "icp_turned_wrong": sum(r["success"] and not r.get("success_icp", False) for r in rows
                                        if "success_icp" in r)} if icp_cloud is not None else {})}


def wrong_placements(result, truth: list) -> list[tuple[int, float, float]] | None:
    """The placed scans that lie more than ``merge_eval.WRONG`` (15 degrees or 0.5 m) from their
    recorded pose (``truth``: per merged scan, its (4, 4) world pose or None), each relative to
    its component's first scan, as (scan, rotation error in degrees, translation error in
    metres); None when a placed scan has no recorded pose."""
    wrong = []
    for n, c in enumerate(result.component):
        if c is None:
            continue
        anchor = result.anchors[c]
        if truth[n] is None or truth[anchor] is None:
            return None
        rre, rte = transform_errors(result.T_component_scan[n], invert_transform(truth[anchor]) @ truth[n])
        if is_wrong(rre, rte):
            wrong.append((n, float(rre), float(rte)))
    return wrong


def refusal_row(r: dict, ids: list[int], truth: dict) -> dict:
    """A refused join of the merge (``MergeResult.refused``) by fragment ids, with its reason and
    evidence, and how far its proposed placement lies from the recorded poses: ``wrong`` as
    :func:`merge_eval.is_wrong` judges a placement (None without a recorded pose). Refusals
    that would have been right are what stricter rules cost; wrong ones are what they saved."""
    a, b = ids[r["root_a"]], ids[r["root_b"]]
    row = {"group_a": [ids[k] for k in r["cluster_a"]], "group_b": [ids[k] for k in r["cluster_b"]],
           "reason": r["reason"], "strongest": r["strongest"], "evidence": r["held"], "against": r["against"],
           "free_space_conflict": r["conflict"],
           **{k: r[k] for k in ("turned_fit", "turned_conflict") if k in r}}  # the group turn test's
    if truth.get(a) is None or truth.get(b) is None:
        return {**row, "wrong": None}
    rre, rte = transform_errors(np.array(r["T_root_a_root_b"]), invert_transform(truth[a]) @ truth[b])
    return {**row, "RRE_deg": float(rre), "RTE_m": float(rte), "wrong": is_wrong(rre, rte)}


def placed_wrong(result, truth: list) -> int | None:
    """How many placed scans :func:`wrong_placements` finds (None without a recorded pose)."""
    wrong = wrong_placements(result, truth)
    return None if wrong is None else len(wrong)


def add_merge_options(ap: argparse.ArgumentParser) -> None:
    """The options of a script that merges every development scene as this one does."""
    ap.add_argument("--data", required=True, help="a 3DMatch-layout root")
    ap.add_argument("--scenes", nargs="*", default=None, help="default: every scene found")
    ap.add_argument("--weights", default=None, help="one weights file for every scene (default: see above)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--pairs-dir", default=None, help="keep and reuse the pairwise registrations here")
    ap.add_argument("--matching", choices=MATCHINGS, default="mutual",
                    help="the pairwise registrations' correspondences (the merge ships with mutual; others "
                         "are kept under PAIRS_DIR/MATCHING)")
    ap.add_argument("--out", required=True)


def chosen_scenes(ap: argparse.ArgumentParser, args) -> tuple[dict, list[str]]:
    """The benchmarks under ``--data`` (name -> loaded) and the scenes to merge (``--scenes``, or
    all), the output checked first: a one-line error, before the work, for a bad one of them."""
    try:
        check_writable(args.out, "--out", make_parent=True)
        benches = {b: load_benchmark(args.data, b) for b in BENCHMARKS}
    except InputError as exc:
        ap.error(str(exc))
    names = [s.name for s in benches["3DMatch"].scenes if not args.scenes or s.name in args.scenes]
    if args.scenes and set(args.scenes) - set(names):
        ap.error(f"--scenes: {', '.join(sorted(set(args.scenes) - set(names)))} not found under {args.data}")
    return benches, names


def scene_parts(benches: dict, name: str) -> tuple[dict, list[int]]:
    """Scene ``name`` in each benchmark that has it (benchmark -> scene), and the ids of every
    fragment either names."""
    per_bench = {b: next(s for s in benches[b].scenes if s.name == name) for b in BENCHMARKS
                 if any(s.name == name for s in benches[b].scenes)}
    return per_bench, sorted(set().union(*(set(s.fragment_ids()) for s in per_bench.values())))


def source_scene(data: str, scene: str) -> str:
    """The development scene that a ``yoho make-scenes`` scene re-scans (its ``scene.json``,
    ``source_scene``), else ``scene`` itself (a real scene, or a procedural room)."""
    card = Path(data) / "fragments" / scene / "scene.json"
    if card.is_file():
        return json.loads(card.read_text()).get("source_scene") or scene
    return scene


def scene_weights(scene: str, weights: str | None, data: str | None = None, folder: Path | None = None
                  ) -> str | None:
    """``weights`` if given; else the fold model under ``folder`` (default: the shipped
    recipe's) that held ``scene`` out (for a re-scan under a ``yoho make-scenes`` folder
    ``data``, the one that held out the scene it re-scans: that training saw neither); else None
    (the shipped weights)."""
    if weights:
        return weights
    from suite import shipped_fold_dir

    held = source_scene(data, scene) if data else scene
    for w in sorted((folder or shipped_fold_dir()).glob("*.npz")):
        if held_out_scene(str(w)) == held:
            return str(w)
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_merge_options(ap)
    ap.add_argument("--solver", default="irls")
    ap.add_argument("--pair-icp", action="store_true",
                    help="also re-register every placed pair by ICP from its merged pose (RR_icp)")
    ap.add_argument("--turned-fit", action="store_true",
                    help="issue 41's join rule under measurement: a join only registrations that fit about as "
                         "well turned vouch for is refused (yoho.multiway.merge_scans turned_fit)")
    ap.add_argument("--group-turned-fit", dest="group_turn_min_scans", type=int, nargs="?",
                    const=GROUP_TURN_MIN_SCANS, default=0, metavar="N",
                    help="issue 41's group rule under measurement: a join of a group of N or more "
                         f"scans (default {GROUP_TURN_MIN_SCANS}) with one of two or more whose merged clouds fit about as well turned is "
                         "refused (yoho.multiway.merge_scans group_turn_min_scans)")
    ap.add_argument("--second-look", action="store_true",
                    help="a registration that is not confident is judged again at refits far from it, as register "
                         "does (merge_scans second_look; measured 2026-12-25, not the merge's: RESULTS.md)")
    ap.add_argument("--second-recipe", default=None, metavar="RECIPE",
                    help="a second network in every registration (merge_scans second_weights): the fold model of "
                         "this recipe that held the scene out (benchmarks/folds.py); a scene that no fold holds out "
                         "(a procedural room: the shipped weights describe it) takes the shipped second network")
    args = ap.parse_args(argv)
    if args.group_turn_min_scans < 0:
        ap.error(f"--group-turned-fit takes a count of scans >= 1, got {args.group_turn_min_scans}")
    benches, names = chosen_scenes(ap, args)  # the output and the data, before the work
    second_weights_of = {}
    if args.second_recipe is not None:
        from suite import recipe_fold_dir

        try:
            folder = recipe_fold_dir(args.second_recipe)
        except InputError as exc:
            ap.error(str(exc))
        # a scene that no fold holds out (a procedural room) takes the shipped pair of networks
        second_weights_of = {name: scene_weights(name, None, args.data, folder)
                             or (None if scene_weights(name, args.weights, args.data) else "shipped") for name in names}
        if missing := [name for name, w in second_weights_of.items() if w is None]:
            ap.error(f"--second-recipe {args.second_recipe}: no fold model under {folder} held out "
                     f"{', '.join(missing)}")
        try:
            if "shipped" in second_weights_of.values():
                second_weights_path("shipped")
        except InputError as exc:
            ap.error(f"--second-recipe {args.second_recipe}: {', '.join(n for n, w in second_weights_of.items() if w == 'shipped')}: {exc}")
    out: dict = {"data": args.data, "seed": args.seed, "solver": args.solver, "matching": args.matching,
                 "turned_fit": args.turned_fit, "group_turn_min_scans": args.group_turn_min_scans,
                 "second_look": args.second_look,
                 "second_recipe": args.second_recipe, "scenes": {}}
    t_all = time.perf_counter()
    for name in names:
        per_bench, ids = scene_parts(benches, name)
        weights = scene_weights(name, args.weights, args.data)
        res, ids, clouds_in, seconds, registered = merge_scene(
            benches["3DMatch"], per_bench["3DMatch"], 0, weights, args.seed, args.solver,
            Path(args.pairs_dir) if args.pairs_dir else None, args.workers, ids=ids, matching=args.matching,
            turned_fit=args.turned_fit, second_look=args.second_look, second_weights=second_weights_of.get(name),
            group_turn_min_scans=args.group_turn_min_scans)
        # the same solve on the first round's registrations alone: the merge before the retry
        first = place_scans(clouds_in, [p for p in res.pairs if p.round == 0], REFERENCE_VOXEL, args.solver,
                            group_turn_min_scans=args.group_turn_min_scans)
        before = place_scans(clouds_in, [p for p in res.pairs if p.round < 2], REFERENCE_VOXEL, args.solver,
                             group_turn_min_scans=args.group_turn_min_scans)
        joins = [p for p in res.pairs if p.round == 2]
        row = {"weights": weights or "shipped", "weights_held_out_this_scene": held_out_scene(weights)
               == source_scene(args.data, name) if weights else False,
               **({"second_weights": second_weights_of[name]} if second_weights_of else {}), "n_fragments": len(ids),
               "placed_in_scene": float(np.mean(res.connected)),
               "placed_anywhere": float(np.mean([c is not None for c in res.component])),
               "components": len(res.anchors), "seconds": seconds, "registered_here": registered,
               "peak_rss_mb": peak_rss_mb(args.workers)}
        clouds: dict = {}

        def icp_cloud(k, scene=per_bench["3DMatch"]):
            if k not in clouds:
                clouds[k] = prepare_icp_cloud(benches["3DMatch"].load_fragment(scene, k), REFERENCE_VOXEL)
            return clouds[k]

        row["first_round"] = {"placed_in_scene": float(np.mean(first.connected)), "components": len(first.anchors),
                              "n_pairs": sum(p.round == 0 for p in res.pairs)}
        row["before_joins"] = {"placed_in_scene": float(np.mean(before.connected)), "components": len(before.anchors)}
        truth = {k: benches["3DMatch"].fragment_pose(per_bench["3DMatch"], k) for k in ids}
        row["placed_wrong"] = placed_wrong(res, [truth[k] for k in ids])
        row["joins"] = [{"a": ids[p.a], "b": ids[p.b], "T_a_b": p.T_a_b.tolist(), "confidence": p.confidence,
                         "num_inliers": p.num_inliers,
                         "used": any(res.pairs[k] is p for k in res.edges_used),
                         **({} if truth[ids[p.a]] is None or truth[ids[p.b]] is None else  # errors against the
                            dict(zip(("RRE_deg", "RTE_m"), transform_errors(  # fragments' recorded poses
                                p.T_a_b, invert_transform(truth[ids[p.a]]) @ truth[ids[p.b]]))))} for p in joins]
        row["n_pairs_registered"] = len(res.pairs) - len(joins)
        row["joins_refused"] = [refusal_row(r, ids, truth) for r in res.refused]
        for b, scene in per_bench.items():
            one = type(benches[b])(benches[b].root, b, [scene])
            row[b] = score_pairs(res, ids, one, icp_cloud if args.pair_icp else None)
            row["first_round"][b] = {k: v for k, v in score_pairs(first, ids, one).items() if k != "pairs"}
            row["before_joins"][b] = {k: v for k, v in score_pairs(before, ids, one).items() if k != "pairs"}
        out["scenes"][name] = row
        print(f"{name[:40]:40s} {len(ids):3d} fragments, {row['placed_in_scene']:.2f} placed in the scene "
              f"({row['components']} components, {row['placed_wrong']} placed wrong; refused joins: "
              f"{sum(r['wrong'] is False for r in row['joins_refused'])} right, "
              f"{sum(r['wrong'] is True for r in row['joins_refused'])} wrong): "
              f"RR 3DMatch {row['3DMatch']['RR']:.3f} (lost "
              f"{row['3DMatch']['lost_unplaced']} + {row['3DMatch']['lost_split']} of {row['3DMatch']['n_rr_pairs']}), "
              f"3DLoMatch {row.get('3DLoMatch', {}).get('RR', float('nan')):.3f}; {seconds:.0f} s; first round alone "
              f"{row['first_round']['placed_in_scene']:.2f} placed, RR {row['first_round']['3DMatch']['RR']:.3f} / "
              f"{row['first_round'].get('3DLoMatch', {}).get('RR', float('nan')):.3f}; without the "
              f"{len(joins)} component joins RR {row['before_joins']['3DMatch']['RR']:.3f} / "
              f"{row['before_joins'].get('3DLoMatch', {}).get('RR', float('nan')):.3f}"
              + (f"; ICP from the merged poses RR {row['3DMatch']['RR_icp']:.3f} / "
                 f"{row.get('3DLoMatch', {}).get('RR_icp', float('nan')):.3f}" if args.pair_icp else ""), flush=True)
    rows = out["scenes"].values()
    out["mean"] = {f"RR_{b}": float(np.mean([r[b]["RR"] for r in rows if b in r])) for b in BENCHMARKS}
    if args.pair_icp:
        out["mean"].update({f"RR_icp_{b}": float(np.mean([r[b]["RR_icp"] for r in rows if b in r]))
                            for b in BENCHMARKS})
    out["mean"]["placed_in_scene"] = float(np.mean([r["placed_in_scene"] for r in rows]))
    wrong = [r["placed_wrong"] for r in rows]
    out["placed_wrong"] = None if None in wrong else int(sum(wrong))  # a total over the scenes, not a mean
    for part in ("first_round", "before_joins"):
        out["mean"][part] = {f"RR_{b}": float(np.mean([r[part][b]["RR"] for r in rows if b in r])) for b in BENCHMARKS}
    out["wall_s"] = time.perf_counter() - t_all
    print(f"mean over {len(out['scenes'])} scenes: RR 3DMatch {out['mean']['RR_3DMatch']:.3f}, "
          f"3DLoMatch {out['mean']['RR_3DLoMatch']:.3f}; placed {out['mean']['placed_in_scene']:.2f}")
    write_report(args.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
