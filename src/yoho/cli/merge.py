"""``yoho merge``: many scans into one scene, and the poses.json it writes."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from yoho.cli.options import (add_method_options, add_parallel_options, add_picture_options, add_refine_option,
                               add_voxel_option, check_outputs, json_rows, load_clouds, show)
from yoho.geometry import invert_transform, transform_errors
from yoho.posegraph import CONTRADICTING_WEIGHT


def poses_document(merged, names: list[str]) -> dict:
    """The poses.json of a merge: the scene's poses with each scan's component, support,
    weak flag and rough uncertainty, the further components, the reason for every scan left
    out, every join of the pose graph with its evidence (:func:`join_entry`), the joins undone
    because a verified registration contradicted them, the strongest refused join between every
    two groups of scans left apart, with the reason, the scans where the scene rests on
    a join held by a single registration (:func:`single_registration_joins`), and the confident
    registrations the merged poses grossly contradict (:func:`contradiction_entry`)."""
    scans = {}
    for k, name in enumerate(names):
        c = merged.component[k]
        if c is None:
            continue
        rot, trans = merged.uncertainty[k]
        scans[name] = {"component": c, "T_component_scan": merged.T_component_scan[k].tolist(),
                       "support": merged.support[k], "weakly_supported": merged.weak[k],
                       "uncertainty": {"rotation_deg": round(rot, 3), "translation": round(trans, 4)}}
    anchors = merged.anchors
    return {"frame": (f"{names[anchors[0]]} (the first scan of the largest consistent component) is the world "
                      "frame" if anchors else "no scan could be placed"),
            "T_world_scan": {names[k]: T.tolist() for k, T in enumerate(merged.T_world_scan) if T is not None},
            "scans": scans,
            "components": [{"frame": names[a], "scans": [names[k] for k, c in enumerate(merged.component) if c == i]}
                           for i, a in enumerate(anchors)],
            "unplaced": {names[k]: why for k, why in merged.unplaced.items()},
            "pairs_registered": len(merged.pairs), "edges_used": len(merged.edges_used),
            "edges_rejected": len(merged.edges_rejected),
            # further components and unplaced scans registered onto scene scans (yoho.multiway.join_components)
            "component_joins": {"registered": sum(p.round == 2 for p in merged.pairs),
                                "used": sum(merged.pairs[k].round == 2 for k in merged.edges_used)},
            "joins": [join_entry(merged, j, names) for j in merged.joins],
            "joins_undone": [{**join_entry(merged, j, names),
                              "contradicted_by": [names[j["contradicted_by"][0]], names[j["contradicted_by"][1]],
                                                  j["contradicted_by"][2]]} for j in merged.undone],
            "joins_refused": [{**{key: v for key, v in join_entry(merged, j, names).items() if key != "in_scene"},
                               "reason": j["reason"]} for j in merged.refused],
            "single_registration_joins": [names[k] for k in single_registration_joins(merged)],
            "contradicted_registrations": [contradiction_entry(merged, k, names) for k in merged.contradicted]}


def contradiction_entry(merged, k: int, names: list[str]) -> dict:
    """A confident registration (``merged.pairs[k]``) that the merged poses of its two scans
    grossly contradict, as poses.json gives it: the scans, its confidence, and how far the
    merged placement lies from it (degrees; data units). Either it is wrong, or a scan of it is
    placed wrong."""
    p = merged.pairs[k]
    rot, trans = transform_errors(p.T_a_b, invert_transform(merged.T_component_scan[p.a]) @ merged.T_component_scan[p.b])
    return {"scans": [names[p.a], names[p.b]], "confidence": round(float(p.confidence), 4),
            "off_by_deg": round(float(rot), 2), "off_by": round(float(trans), 4)}


def join_entry(merged, j: dict, names: list[str]) -> dict:
    """One join of the merge's pose graph (:func:`yoho.posegraph.join_record`) as poses.json
    gives it: the two groups of scans, the registrations that agree with it (scan, scan,
    confidence), their evidence and that of the best other placement (log-odds), and the
    fraction of points the join put into space a sensor saw through (null: not tested)."""
    return {"group_a": [names[k] for k in j["cluster_a"]], "group_b": [names[k] for k in j["cluster_b"]],
            "agreeing": [[names[a], names[b], w] for a, b, w in j["agreeing"]],
            "evidence": j["held"], "against": j["against"], "free_space_conflict": j["conflict"],
            "in_scene": merged.component[j["cluster_a"][0]] == 0}


def single_registration_joins(merged) -> list[int]:
    """The scans at which the scene rests on a join of two groups of scans held by one
    registration alone (no second registration and no loop checks it): the first scan of the
    smaller group of each such join in the scene."""
    out = []
    for j in merged.joins:
        a, b = j["cluster_a"], j["cluster_b"]
        if len(a) > 1 and len(b) > 1 and len(j["agreeing"]) == 1 and merged.component[a[0]] == 0:
            out.append(min(a if len(a) < len(b) else b))
    return out


def _cmd_merge(args) -> int:
    from yoho.io import write_ply
    from yoho.multiway import check_merge_method, check_solver, merge_scans

    check_outputs(args, "out", "poses", "plot")
    check_merge_method(args.method)
    check_solver(args.solver)
    clouds, voxel_size = load_clouds(args.scans, args.voxel_size)
    merged = merge_scans(clouds, method=args.method, voxel_size=voxel_size, iters=args.iters,
                         seed=args.seed, weights=args.weights, refine=args.refine, solver=args.solver,
                         free_space=args.free_space, progress=True, workers=args.workers, scheduler=args.scheduler)
    names = [Path(p).name for p in args.scans]
    if len(set(names)) < len(names):
        names = [str(p) for p in args.scans]  # base names collide: key by the path as given
    poses = poses_document(merged, names)
    say = (lambda *a, **k: print(*a, **k, file=sys.stderr)) if args.json else print
    outside = merged.not_in_scene()
    for k, name in enumerate(names):
        if k in outside:
            say(f"{name}: NOT IN THE SCENE: {outside[k]}")
        else:
            say(f"{name}: placed ({merged.support[k]} agreeing registrations"
                + (", weakly supported" if merged.weak[k] else "") + ")")
    if args.json:
        print(json_rows(poses))
    if args.poses:
        Path(args.poses).write_text(json_rows(poses) + "\n")
        say(f"wrote {args.poses}")
    write_ply(args.out, merged.points)
    if args.plot:
        from yoho.plots import plot_merge

        plot_merge(args.plot, clouds, merged.T_world_scan, names)
        say(f"wrote {args.plot}")
    if args.show:
        placed = [k for k, T in enumerate(merged.T_world_scan) if T is not None]
        show([merged.T_world_scan[k] for k in placed], [clouds[k] for k in placed])
    weak = single_registration_joins(merged)
    if weak:
        say(f"warning: the scene rests on {len(weak)} join(s) of two groups of scans held by a single registration "
            f"(at {', '.join(names[k] for k in weak)}); a group there may be turned: check it, or see 'joins' in "
            "--poses")
    contradicted = poses["contradicted_registrations"]
    if contradicted:
        scans = sorted({name for c in contradicted for name in c["scans"]})
        off = [c["off_by_deg"] for c in contradicted]
        say(f"warning: the merged poses contradict {len(contradicted)} registration(s) of confidence "
            f"{CONTRADICTING_WEIGHT} or more (off by "
            f"{min(off):.0f}-{max(off):.0f} degrees, at {', '.join(scans)}); either they are wrong or a scan there "
            "is placed wrong (a group turned): check it, or see 'contradicted_registrations' in --poses")
    placed = sum(merged.connected)
    say(f"wrote {args.out} ({len(merged.points)} points; {placed} of {len(clouds)} scans in the scene; "
        f"{len(merged.pairs)} pairs registered, {len(merged.edges_used)} agree, "
        f"{len(merged.edges_rejected)} rejected)")
    return 0 if not outside else 3


def add_parser(sub) -> None:
    p = sub.add_parser("merge", help="register many scans into one cloud",
                       description="Extract descriptors once per scan, register candidate pairs "
                                   "(all pairs for up to 40 scans, else each scan's most similar ones), "
                                   "solve a multiview pose graph over every registration, weighted by its "
                                   "confidence, that rejects wrong ones by cycle consistency, and write the "
                                   "largest consistent component as the merged cloud. Exit code 3: some "
                                   "scans are not in it.")
    p.add_argument("scans", nargs="+")
    add_method_options(p)
    add_voxel_option(p)
    p.add_argument("--out", required=True, help="merged .ply")
    p.add_argument("--poses", default=None,
                   help="write poses.json: each input's base name -> its 4x4 T_world_scan (the first "
                        "scan of the largest consistent component is the world frame), each placed "
                        "scan's component, support and uncertainty, and the unplaced scans with the reason")
    p.add_argument("--json", action="store_true", help="print the poses JSON on stdout (messages go to stderr)")
    add_parallel_options(p)
    from yoho.posegraph import SOLVERS

    p.add_argument("--solver", default="irls", choices=SOLVERS,
                   help="refinement of the multiview pose graph: irls (iteratively reweighted least "
                        "squares, numpy) or open3d (Open3D's global optimisation, baselines extra); "
                        "default irls")
    p.add_argument("--free-space", action=argparse.BooleanOptionalAction, default=True,
                   help="refuse a join that puts one scan's surface into the space another scan's sensor saw "
                        "through, taking each scan's sensor at the origin of its file's frame, as for depth "
                        "cameras, 3DMatch fragments and LiDAR sweeps (default on; --no-free-space for scans "
                        "whose frame origin is not where they were taken from)")
    add_picture_options(p)
    add_refine_option(p, "icp")
    p.set_defaults(handler=_cmd_merge)
