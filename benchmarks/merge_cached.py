"""The merge's pose-graph solve on kept registrations, scene by scene: placed, placed wrong, RR.

A quick screen of a change to the solve or the confidence, in seconds a scene: it solves the
registrations that ``benchmarks/multiview.py --pairs-dir DIR`` kept (the component joins are not
registered again, so the figures are those of ``multiview.py``'s "without the component joins"),
and scores the scene as that script does, with whether ``yoho merge`` would warn of the scene
(registrations its poses contradict, or a join held by one registration), and per component
whether its registrations close a loop, and its confident ones (``component_detail``; the scans
placed wrong in the scene, in further components on a confident loop, a doubtful one and none:
``placed_by_component``). Scenes without kept registrations are skipped.

    python benchmarks/merge_cached.py --data ~/.cache/yoho/scenes-rough-2026-12-17 \\
        --data ../shared/data/3dmatch_test_predator --pairs-dir ~/.cache/yoho/mv_generated \\
        --pairs-dir ~/.cache/yoho/mv_dev --out benchmarks/results/merge/cached.json

``--refit-leave-scene-out`` refits the confidence (``yoho.confidence.fit``, the shipped model's
features) for each scene on the kept registrations of every other scene, labelled by the
fragments' recorded poses (right: within 5 degrees and 0.2 m), and solves the scene with it.
Those are the merge's candidate pairs, overlapping or not, so the refitted model's base rate
is not that of the shipped one (fitted on benchmark pairs and chosen negatives).

``--solved-conflict`` also runs the free-space test (``yoho.multiway.free_space_test``) on every
two scans of a component under the solved poses, not only on the pairs that registered: the
screen of a consistency pass over the solved scene. Per scene it counts the scan pairs whose
solved relative placement is right or wrong (``merge_eval.WRONG`` against the recorded poses)
among those that see ``CONFLICT_MIN_SEEN`` points, how many of each put more than each of
``CONFLICT_FRACTIONS`` of those points (and ``CONFLICT_MIN_POINTS`` points) into free space, and,
per scan placed wrong, how many partners it conflicts with (over ``CONFLICT_PARTNER_FRACTION``).
Each pair over ``CONFLICT_PARTNER_FRACTION`` (and ``CONFLICT_MIN_POINTS``) is then refined by ICP
(``yoho.icp.refine_icp``) from its solved relative placement and tested again: ``after_icp_over_T``
counts those pairs still over each fraction T. A right placement a few degrees off should lose
its conflict, a turned one keep it.

Each registration's turned fit (``yoho.multiway.PairRecord.turned_fit``: how well it fits
turned, as kept; ``--ambiguous REPORT``: from ``screens/symmetric_alternative.py``'s report
instead) over ``--ambiguous-ratio`` makes it ambiguous. With ``--ambiguous-rule join`` (the
default; the rule of ``yoho.multiway.merge_scans(turned_fit=True)``, under measurement) an
ambiguous registration vouches for no join (its weight still counts as evidence); with ``cap``
its confidence is capped at ``AMBIGUOUS_CONFIDENCE`` instead (rejected on 2026-12-24); ``off``
ignores the turned fits (the shipped merge, which measures none). ``--uncontested`` solves as
the merge before 2026-12-24 did: the scans another group claims and the groups apart from the
scene that no confident loop checks stay placed (``yoho.posegraph.solve_once`` ``contested``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from common import write_report
from merge_eval import CORRECT, is_wrong, kept_pairs_path, load_kept_pairs, reassess
from multiview import BENCHMARKS, chosen_scenes, scene_parts, scene_weights, score_pairs, wrong_placements
from yoho.cli.merge import single_registration_joins
from yoho.confidence import Evidence, feature_vector, fit, merge_model
from yoho.geometry import invert_transform, transform_errors
from yoho.icp import IcpCloud, prepare_icp_cloud, refine_icp
from yoho.multiway import AMBIGUOUS_TURNED_FIT, MIN_EDGE_INLIERS, free_space_test, place_scans
from yoho.pipeline import REFERENCE_VOXEL
from yoho.posegraph import SINGLE_EDGE_WEIGHT, has_loop


def kept_scenes(ap: argparse.ArgumentParser, data: list[str], pairs_dirs: list[str], scenes: list[str] | None,
                out: str) -> list[dict]:
    """Every scene of each ``data`` root (``scenes``: only these) with registrations kept in
    the matching ``pairs_dirs`` entry: its ``data`` root, benchmarks, fragments, clouds, recorded
    poses and registrations (first two rounds, as multiview.py keeps them)."""
    found = []
    for root, pairs_dir in zip(data, pairs_dirs):
        benches, names = chosen_scenes(ap, argparse.Namespace(data=root, scenes=None, out=out))
        names = [n for n in names if not scenes or n in scenes]  # --scenes may name another root's
        for name in names:
            per_bench, ids = scene_parts(benches, name)
            scene = per_bench["3DMatch"]
            path = kept_pairs_path(Path(pairs_dir), scene.name, ids, scene_weights(name, None, root), 0, "icp")
            if not path.exists():
                continue
            pairs = load_kept_pairs(path)
            truth = [benches["3DMatch"].fragment_pose(scene, k) for k in ids]
            found.append({"name": name, "root": root, "benches": benches, "per_bench": per_bench, "ids": ids,
                          "pairs": pairs,
                          "truth": truth, "clouds": [benches["3DMatch"].load_fragment(scene, k) for k in ids],
                          "errors": [transform_errors(p.T_a_b, invert_transform(truth[p.a]) @ truth[p.b])
                                     for p in pairs]})  # each registration's (degrees, metres) off the truth
    return found


def add_kept_options(ap: argparse.ArgumentParser) -> None:
    """The options of a screen over kept registrations: --data and --pairs-dir (repeatable, in
    pairs), --scenes, --out."""
    ap.add_argument("--data", action="append", required=True, help="a 3DMatch-layout root (repeatable)")
    ap.add_argument("--pairs-dir", action="append", required=True,
                    help="the registrations kept for the --data of the same place")
    ap.add_argument("--scenes", nargs="*", default=None)
    ap.add_argument("--out", required=True)


def screened_scenes(ap: argparse.ArgumentParser, args: argparse.Namespace) -> list[dict]:
    """:func:`kept_scenes` of a screen's options (:func:`add_kept_options`), or the parser's
    one-line error when they do not pair up or name no kept registrations."""
    if len(args.data) != len(args.pairs_dir):
        ap.error("give one --pairs-dir for each --data")
    scenes = kept_scenes(ap, args.data, args.pairs_dir, args.scenes, args.out)
    if not scenes:
        ap.error("no scene has kept registrations under --pairs-dir")
    return scenes


def split_rows(rows: list[dict], root: str, picks: dict[str, Callable[[dict], bool]],
               summary: Callable[[list[dict]], dict], groups: dict[str, list[dict]]) -> dict[str, dict]:
    """A screen's rows of one scene split by ``picks`` (label -> test of a row): the summary of
    each label's rows, which also join ``groups["ROOT label"]`` (ROOT the --data folder's name:
    generated scenes apart from real ones) for :func:`write_groups`."""
    out = {}
    for label, pick in picks.items():
        chosen = [r for r in rows if pick(r)]
        groups.setdefault(f"{Path(root).name} {label}", []).extend(chosen)
        out[label] = summary(chosen)
    return out


def write_groups(out: dict, groups: dict[str, list[dict]], summary: Callable[[list[dict]], dict], t0: float,
                 path: str) -> None:
    """A screen's summary of each group of rows into ``out["groups"]``, printed, with the wall
    time since ``t0`` (perf_counter), written to ``path``."""
    out["groups"] = {g: summary(v) for g, v in sorted(groups.items())}
    for g, v in out["groups"].items():
        print(f"{g:40s} {v}")
    out["wall_s"] = time.perf_counter() - t0
    write_report(path, out)


CONFLICT_MIN_SEEN = 50  # points of either scan in the other's claimed cells, for a pair to count
CONFLICT_FRACTIONS = (0.01, 0.03, 0.05, 0.1)
CONFLICT_MIN_POINTS = 10  # points in free space, for a pair to count as conflicting
CONFLICT_PARTNER_FRACTION = 0.03  # a scan placed wrong conflicts with a partner over this fraction


def solved_conflict(scene: dict, res) -> dict:
    """The free-space test of every two scans of a component of ``res`` under their solved
    poses, split by whether their solved relative placement is right, before and after an ICP
    of the conflicting ones (the module docstring)."""
    test = free_space_test(scene["clouds"], REFERENCE_VOXEL)
    icp_clouds: dict[int, IcpCloud] = {}

    def icp_cloud(k: int) -> IcpCloud:
        if k not in icp_clouds:
            icp_clouds[k] = prepare_icp_cloud(scene["clouds"][k], REFERENCE_VOXEL)
        return icp_clouds[k]

    # (fraction, points in free space, fraction after ICP or -1 when not conflicting)
    found: dict[bool, list[tuple[float, int, float]]] = {False: [], True: []}
    partners = [0] * len(scene["clouds"])
    comp, pose, truth = res.component, res.T_component_scan, scene["truth"]
    for i in range(len(comp)):
        for j in range(i + 1, len(comp)):
            if comp[i] is None or comp[i] != comp[j]:
                continue
            T_i_j = invert_transform(pose[i]) @ pose[j]
            seen, bad = test(i, j, T_i_j)
            if seen < CONFLICT_MIN_SEEN:
                continue
            after = -1.0
            if bad / seen > CONFLICT_PARTNER_FRACTION and bad >= CONFLICT_MIN_POINTS:
                partners[i] += 1
                partners[j] += 1
                T = refine_icp(icp_cloud(j), icp_cloud(i), T_i_j).T_target_source
                seen2, bad2 = test(i, j, T)
                after = bad2 / max(1, seen2) if bad2 >= CONFLICT_MIN_POINTS else 0.0
            found[is_wrong(*transform_errors(T_i_j, invert_transform(truth[i]) @ truth[j]))].append(
                (bad / seen, bad, after))
    out = {}
    for wrong, name in ((False, "right_pairs"), (True, "wrong_pairs")):
        f, bad, after = np.array(found[wrong]).reshape(-1, 3).T
        out[name] = {"n": len(f), **{f"over_{t}": int(np.sum((f > t) & (bad >= CONFLICT_MIN_POINTS)))
                                     for t in CONFLICT_FRACTIONS},
                     **{f"after_icp_over_{t}": int(np.sum(after > t)) for t in CONFLICT_FRACTIONS}}
    out["wrong_scans_conflicting_partners"] = [partners[n] for n, _, _ in wrong_placements(res, truth)]
    return out


def component_rows(res, wrong_scans: set[int], confident: float = SINGLE_EDGE_WEIGHT) -> list[dict]:
    """Per component of ``res`` (the scene first): its scans, how many are placed wrong (of
    ``wrong_scans``), the distinct scan pairs of its agreeing registrations, whether those close
    a loop, and whether those of confidence ``confident`` or more do (``confident_loop``). A
    component held by no loop rests on single registrations, each unchecked."""
    rows = []
    for c in range(len(res.anchors)):
        scans = [n for n, k in enumerate(res.component) if k == c]
        used = [res.pairs[e] for e in res.edges_used if res.component[res.pairs[e].a] == c
                and res.component[res.pairs[e].b] == c]
        pairs = {tuple(sorted((p.a, p.b))) for p in used}
        sure = {tuple(sorted((p.a, p.b))) for p in used if p.confidence >= confident}
        rows.append({"scans": len(scans), "placed_wrong": len(wrong_scans & set(scans)), "scan_pairs": len(pairs),
                     "loop": has_loop(pairs), "confident_loop": has_loop(sure)})
    return rows


def labelled(scene: dict, features: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Feature rows (N, F) and labels (N,) (1: within ``CORRECT`` of the recorded poses) of the
    scene's registrations that have an estimate."""
    kept = [k for k, p in enumerate(scene["pairs"]) if p.num_inliers >= MIN_EDGE_INLIERS]
    x = [feature_vector(Evidence(**scene["pairs"][k].evidence), REFERENCE_VOXEL, features) for k in kept]
    y = [float(scene["errors"][k][0] <= CORRECT[0] and scene["errors"][k][1] <= CORRECT[1]) for k in kept]
    return np.array(x), np.array(y)


AMBIGUOUS_CONFIDENCE = 0.5
"""``--ambiguous``: a flagged registration's confidence is capped here, where its log-odds count
nothing (``yoho.posegraph.log_odds``) and it vouches for no join."""


def turned_fits(ap: argparse.ArgumentParser, path: str) -> dict[str, dict[tuple[int, int], float]]:
    """Per scene, (fragment a, fragment b) -> the registration's turned alternative's fit over
    its own (``screens/symmetric_alternative.py``'s report at ``path``; measured ones only)."""
    try:
        report = json.loads(Path(path).read_text())
        return {name: {(r["a"], r["b"]): float(r["ratio"]) for r in scene["pairs"]
                       if r["ratio"] is not None and np.isfinite(r["ratio"])}
                for name, scene in report["scenes"].items()}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        ap.error(f"--ambiguous {path}: not a symmetric_alternative.py report ({exc})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", action="append", required=True, help="a 3DMatch-layout root (repeatable)")
    ap.add_argument("--pairs-dir", action="append", required=True,
                    help="the registrations kept for the --data of the same place")
    ap.add_argument("--scenes", nargs="*", default=None, help="default: every scene with kept registrations")
    ap.add_argument("--refit-leave-scene-out", action="store_true",
                    help="solve each scene with a confidence refitted on the other scenes' registrations")
    ap.add_argument("--solved-conflict", action="store_true",
                    help="also test the free space of every two scans of a component under the solved poses")
    ap.add_argument("--ambiguous", default=None, metavar="SCREEN_JSON",
                    help="screens/symmetric_alternative.py's report: the registrations' turned fits, instead "
                         "of those kept with them")
    ap.add_argument("--ambiguous-ratio", type=float, default=AMBIGUOUS_TURNED_FIT,
                    help="the turned fit over which a registration is ambiguous (default: merge_scans', "
                         f"{AMBIGUOUS_TURNED_FIT}); with the cap rule the confident counts reported are after the cap")
    ap.add_argument("--ambiguous-rule", choices=("join", "cap", "off"), default="join",
                    help="'join' (merge_scans' turned_fit rule, under measurement): an ambiguous registration "
                         "vouches for no join, its weight still counts; 'cap': its confidence is capped instead "
                         "(rejected 2026-12-24); 'off': turned fits ignored (the shipped merge)")
    ap.add_argument("--uncontested", action="store_true",
                    help="solve as the merge before 2026-12-24: keep the scans another group claims and the groups "
                         "apart from the scene that no confident loop checks (yoho.posegraph.solve_once contested)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    if len(args.data) != len(args.pairs_dir):
        ap.error("give one --pairs-dir for each --data")
    fits = turned_fits(ap, args.ambiguous) if args.ambiguous else {}
    scenes = kept_scenes(ap, args.data, args.pairs_dir, args.scenes, args.out)
    if not scenes:
        ap.error("no scene has kept registrations under --pairs-dir")
    shipped = merge_model()  # the merge's own model (yoho.confidence.MERGE_MODEL_PATHS)
    data = {s["name"]: labelled(s, shipped.features) for s in scenes} if args.refit_leave_scene_out else {}
    out: dict = {"data": args.data, "confidence": "refit, leave scene out" if data else "shipped", "scenes": {}}
    out["ambiguous"] = {"screen": args.ambiguous, "ratio": args.ambiguous_ratio, "rule": args.ambiguous_rule}
    out["contested"] = not args.uncontested
    for s in scenes:
        model = shipped
        if data:
            others = [n for n in data if n != s["name"]]
            model = fit(np.concatenate([data[n][0] for n in others]), np.concatenate([data[n][1] for n in others]),
                        features=shipped.features, info={"fitted_on_scenes": others})
        reassess(s["pairs"], model)
        ratio = fits.get(s["name"], {})
        flagged = 0
        for p in s["pairs"]:
            if args.ambiguous:  # the screen's turned fit instead of the kept one
                p.turned_fit = ratio.get((s["ids"][p.a], s["ids"][p.b]))
            if args.ambiguous_rule == "off":
                p.turned_fit = None
            is_flagged = p.turned_fit is not None and p.turned_fit > args.ambiguous_ratio
            flagged += is_flagged
            if args.ambiguous_rule == "cap":
                p.turned_fit = None
                if is_flagged:
                    p.confidence = min(p.confidence, AMBIGUOUS_CONFIDENCE)
                    p.confident = False
        res = place_scans(s["clouds"], s["pairs"], REFERENCE_VOXEL, ambiguous_turned_fit=args.ambiguous_ratio,
                          contested=not args.uncontested)
        wrong = wrong_placements(res, s["truth"])
        confident = [k for k, p in enumerate(s["pairs"]) if p.confidence >= 0.8 and p.num_inliers >= MIN_EDGE_INLIERS]
        gross = [k for k in confident if is_wrong(*s["errors"][k])]
        row = {"n_fragments": len(s["ids"]), "placed_in_scene": int(np.sum(res.connected)),
               "components": len(res.anchors), "placed_wrong": len(wrong),
               "wrong": [{"scan": s["ids"][n], "RRE_deg": round(r, 1), "RTE_m": round(t, 2)} for n, r, t in wrong],
               "confident_08": len(confident), "confident_08_gross_wrong": len(gross),
               # what `yoho merge` warns of: registrations the poses contradict, joins on one registration
               "contradicted_registrations": len(res.contradicted),
               "single_registration_joins": len(single_registration_joins(res)),
               "component_detail": component_rows(res, {n for n, _, _ in wrong})}
        row["ambiguous"] = flagged
        row["warned"] = bool(row["contradicted_registrations"] or row["single_registration_joins"])
        if args.solved_conflict:
            row["solved_conflict"] = solved_conflict(s, res)
        for b, scene in s["per_bench"].items():
            one = type(s["benches"][b])(s["benches"][b].root, b, [scene])
            row[b] = {k: v for k, v in score_pairs(res, s["ids"], one).items() if k != "pairs"}
        out["scenes"][s["name"]] = row
        print(f"{s['name'][:45]:45s} {row['n_fragments']:3d} fragments, {row['placed_in_scene']:3d} in the scene "
              f"({row['components']} components), {row['placed_wrong']:2d} placed wrong; RR "
              + " / ".join(f"{row[b]['RR']:.3f}" for b in BENCHMARKS if b in row)
              + f"; confident (>= 0.8) {row['confident_08']}, grossly wrong {row['confident_08_gross_wrong']}; "
              + ("warned" if row["warned"] else "no warning"),
              flush=True)
    rows = out["scenes"].values()
    out["placed_wrong"] = int(sum(r["placed_wrong"] for r in rows))
    out["placed_in_scene"] = int(sum(r["placed_in_scene"] for r in rows))
    out["n_fragments"] = int(sum(r["n_fragments"] for r in rows))
    print(f"{len(rows)} scenes: {out['placed_in_scene']} of {out['n_fragments']} scans in their scene, "
          f"{out['placed_wrong']} placed wrong")
    where = {"scene": [0, 0], "further, on a confident loop": [0, 0], "further, on a doubtful loop": [0, 0],
             "further, on no loop": [0, 0]}  # [placed, wrong]
    for r in rows:
        for c, d in enumerate(r["component_detail"]):
            key = ("scene" if c == 0 else "further, on a confident loop" if d["confident_loop"]
                   else "further, on a doubtful loop" if d["loop"] else "further, on no loop")
            where[key][0] += d["scans"]
            where[key][1] += d["placed_wrong"]
    out["placed_by_component"] = {k: {"placed": v[0], "placed_wrong": v[1]} for k, v in where.items()}
    print("placed / placed wrong: " + "; ".join(f"{k} {v[0]} / {v[1]}" for k, v in where.items()))
    broken = [r["warned"] for r in rows if r["placed_wrong"]]
    fine = [r["warned"] for r in rows if not r["placed_wrong"]]
    out["warned"] = {"scenes_with_a_scan_placed_wrong": [int(sum(broken)), len(broken)],
                     "scenes_without": [int(sum(fine)), len(fine)]}
    print(f"warned: {sum(broken)} of the {len(broken)} scenes with a scan placed wrong, {sum(fine)} of the "
          f"{len(fine)} without")
    if args.solved_conflict:
        for name in ("right_pairs", "wrong_pairs"):
            out[name] = {k: int(sum(r["solved_conflict"][name][k] for r in rows))
                         for k in ["n"] + [f"{w}over_{t}" for w in ("", "after_icp_") for t in CONFLICT_FRACTIONS]}
            print(f"{name.replace('_', ' ')} of scans under the solved poses: {out[name]['n']}; over a free-space "
                  "fraction of " + ", ".join(f"{t}: {out[name][f'over_{t}']}" for t in CONFLICT_FRACTIONS)
                  + "; after ICP " + ", ".join(f"{t}: {out[name][f'after_icp_over_{t}']}" for t in CONFLICT_FRACTIONS))
        lonely = sum(p == 0 for r in rows for p in r["solved_conflict"]["wrong_scans_conflicting_partners"])
        out["placed_wrong_without_conflicting_partner"] = int(lonely)
        print(f"scans placed wrong that conflict with no other scan: {lonely} of {out['placed_wrong']}")
    write_report(args.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
