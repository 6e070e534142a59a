"""Merge accuracy on development scenes, where every fragment's world pose is known.

For each scene: merge its first ``--first`` fragments (or all with ``--first 0``) with
``yoho.multiway.merge_scans`` and compare each fragment of the scene (the largest consistent
component) with the truth relative to the scene's frame (its first scan): the fraction of all
fragments but that one placed within 0.2 m and 5 degrees, the count placed wrongly (beyond
15 degrees or 0.5 m), the absolute trajectory error (RMS translation error over placed
fragments), further components and the time. Beside them, the ceiling that the fragment poses
themselves allow: the same solve on only the registrations that are right by the truth (within
0.2 m and 5 degrees). The poses of some scenes disagree with their fragments' geometry by a
degree or two (the right registrations agree with each other far better than with them), so
along a chain of scans the truth drifts away from any consistent solution.

    python benchmarks/merge_eval.py --data ../shared/data/3dmatch_test_predator \
        --scenes SCENE --first 20 --weights W.npz --out benchmarks/results/merge.json

``--pairs-dir`` keeps each scene's pairwise registrations (the costly part) as JSON, so that a
change of the pose-graph solve can be measured again in seconds; an entry is reused only for
the same fragments, weights (sha1), method, seed and refinement, and its confidences are
recomputed from the evidence it kept with the confidence model installed now (with
``turned_fit``, the turned fit of a confident one kept without it is measured:
``fill_turned_fits``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from common import write_report
from yoho.confidence import Evidence, assess, merge_model
from yoho.datasets import load_benchmark
from yoho.errors import InputError
from yoho.geometry import invert_transform, transform_errors
from yoho.icp import IcpCloud, prepare_icp_cloud, turned_fit
from yoho.io import check_writable
from yoho.multiway import PairRecord, join_components, merge_scans, place_scans
from yoho.nn import DEFAULT_WEIGHTS
from yoho.parallel import runner
from yoho.pipeline import REFERENCE_VOXEL, YohoConfig
from yoho.pointops import from_local_origins, local_origin

CORRECT = (5.0, 0.2)  # degrees, metres
WRONG = (15.0, 0.5)


def _within(T, T_gt, limits) -> bool:
    rre, rte = transform_errors(T, T_gt)
    return bool(rre <= limits[0] and rte <= limits[1])


def is_wrong(rre: float, rte: float) -> bool:
    """A placement off its recorded pose by more than ``WRONG`` (rre degrees, rte metres)."""
    return bool(rre > WRONG[0] or rte > WRONG[1])


def _pairs_key(scene: str, ids: list[int], weights: str | None, seed: int, refine: str,
               second_look: bool = False, second_weights: str | None = None) -> str:
    sha = hashlib.sha1(Path(weights or DEFAULT_WEIGHTS).read_bytes()).hexdigest()[:12]
    key = [scene, ids, sha, "yoho-o", seed, refine, "retry10"]  # merge_scans' retry_k
    key += ["second-look"] if second_look else []  # keys kept before each option stay valid
    key += ["second", hashlib.sha1(Path(second_weights).read_bytes()).hexdigest()[:12]] if second_weights else []
    return hashlib.sha1(json.dumps(key).encode()).hexdigest()[:16]


def kept_pairs_path(pairs_dir: Path, scene: str, ids: list[int], weights: str | None, seed: int, refine: str,
                    second_look: bool = False, second_weights: str | None = None) -> Path:
    """Where the registrations of ``scene``'s fragments ``ids`` are kept under ``pairs_dir``
    (:func:`merge_scene`), keyed by what they depend on (:func:`_pairs_key`)."""
    key = _pairs_key(scene, ids, weights, seed, refine, second_look, second_weights)
    return Path(pairs_dir) / f"{scene}.{key}.json"


def reassess(pairs: list[PairRecord], model=None, matching: str = "mutual") -> None:
    """Set each registration's confidence from the evidence it kept, by ``model`` (default: the
    model the merge installed now judges registrations of ``matching`` by, ``yoho.confidence.merge_model``)."""
    model = model or merge_model(matching)
    for p in pairs:
        if p.evidence:
            verdict = assess(Evidence(**p.evidence), REFERENCE_VOXEL, model, matching=matching)
            p.confidence, p.confident = verdict.confidence, verdict.confident


def load_kept_pairs(path: Path, matching: str = "mutual") -> list[PairRecord]:
    """The kept registrations at ``path`` of the first two rounds (the component joins are made
    again, from today's components), with today's confidence for their ``matching``
    (:func:`reassess`)."""
    pairs = [p for p in (PairRecord.from_dict(d) for d in json.loads(Path(path).read_text())["pairs"]) if p.round < 2]
    reassess(pairs, matching=matching)
    return pairs


def _icp_at_local_origin(cloud: np.ndarray) -> tuple[np.ndarray, IcpCloud]:
    """A scan's local origin (metres) and the scan moved there, prepared for ICP, as
    ``merge_scans`` prepares it."""
    origin = local_origin(cloud, REFERENCE_VOXEL)
    return origin, prepare_icp_cloud(cloud - origin, REFERENCE_VOXEL)


def fill_turned_fits(clouds: list, pairs: list[PairRecord], workers: int = 1) -> int:
    """Measure the turned fit (``yoho.icp.turned_fit``) of every confident registration kept
    without one (kept before the merge measured it), as ``merge_scans`` does (the scans moved
    to their local origins, each prepared once), on ``workers`` processes: how many."""
    todo = [p for p in pairs if p.confident and p.turned_fit is None and p.num_inliers > 0]
    scans = sorted({k for p in todo for k in (p.a, p.b)})
    with runner(workers) as run:
        icp = dict(zip(scans, run.map(_icp_at_local_origin, [(clouds[k],) for k in scans])))
        fits = run.map(turned_fit, [(icp[p.b][1], icp[p.a][1], from_local_origins(p.T_a_b, -icp[p.b][0], -icp[p.a][0]))
                                    for p in todo])  # each registration into the local frames
    for p, fit in zip(todo, fits):
        p.turned_fit = fit
    return len(todo)


def merge_scene(bench, scene, first: int, weights: str | None, seed: int, solver: str,
                pairs_dir: Path | None = None, workers: int = 1, refine: str = "icp", ids: list[int] | None = None,
                join: bool = True, matching: str = "mutual", turned_fit: bool = False, second_look: bool = False,
                second_weights: str | None = None, group_turn_min_scans: int = 0):
    """Merge the scene's first ``first`` fragments (0: all; ``ids``: these), reusing the pairwise
    registrations kept under ``pairs_dir`` (the component joins, ``join``, are made again from
    them: :func:`yoho.multiway.join_components`): (MergeResult, fragment ids, clouds, seconds,
    registered here). ``turned_fit``: measure the confident registrations' turned fits (those
    kept without one too: :func:`fill_turned_fits`) and refuse the joins only ambiguous ones
    vouch for (``yoho.multiway.merge_scans``). ``matching``: the registrations'
    correspondences; other than mutual, they are kept in a sub-folder of ``pairs_dir`` named by
    it. ``second_look``, ``second_weights``: as ``merge_scans`` (their registrations kept under
    their own key). ``group_turn_min_scans``: as ``merge_scans`` (the kept registrations serve it
    as they are: it changes the solve and the joins, not the pairs)."""
    ids = ids if ids is not None else scene.fragment_ids()
    if pairs_dir is not None and matching != "mutual":
        pairs_dir = Path(pairs_dir) / matching
    ids = ids[:first] if first else ids
    clouds = [bench.load_fragment(scene, k) for k in ids]
    cached = (kept_pairs_path(pairs_dir, scene.name, ids, weights, seed, refine, second_look, second_weights)
              if pairs_dir else None)
    t0 = time.perf_counter()
    if cached is not None and cached.exists():
        pairs = load_kept_pairs(cached, matching)
        if turned_fit:
            fill_turned_fits(clouds, pairs, workers)
        res = place_scans(clouds, pairs, REFERENCE_VOXEL, solver, group_turn_min_scans=group_turn_min_scans)
        if join:
            with runner(workers) as run:
                res = join_components(clouds, pairs, res, YohoConfig(REFERENCE_VOXEL, matching=matching), "yoho-o",
                                      weights, refine, seed, solver, run=run, turned_fit=turned_fit,
                                      second_look=second_look, second_weights=second_weights,
                                      group_turn_min_scans=group_turn_min_scans)
        registered = False
    else:
        res = merge_scans(clouds, weights=weights, seed=seed, solver=solver, workers=workers, refine=refine, join=join,
                          matching=matching, turned_fit=turned_fit, second_look=second_look,
                          second_weights=second_weights, group_turn_min_scans=group_turn_min_scans)
        registered = True
        if cached is not None:
            cached.parent.mkdir(parents=True, exist_ok=True)
            cached.write_text(json.dumps({"scene": scene.name, "fragments": ids,
                                          "pairs": [p.to_dict() for p in res.pairs if p.round < 2]}) + "\n")
    return res, ids, clouds, time.perf_counter() - t0, registered


def evaluate_scene(bench, scene, first: int, weights: str | None, seed: int, solver: str,
                   pairs_dir: Path | None = None, workers: int = 1, refine: str = "icp", join: bool = True) -> dict:
    res, ids, clouds, seconds, registered = merge_scene(bench, scene, first, weights, seed, solver, pairs_dir,
                                                        workers, refine, join=join)
    truth = [bench.fragment_pose(scene, k) for k in ids]
    anchor = res.anchors[0] if res.anchors else 0
    right = [p for p in res.pairs
             if _within(p.T_a_b, invert_transform(truth[p.a]) @ truth[p.b], CORRECT)]
    ceiling = place_scans(clouds, right, REFERENCE_VOXEL, solver)
    c_anchor = ceiling.anchors[0] if ceiling.anchors else 0
    ceiling_right = sum(_within(ceiling.T_world_scan[n], invert_transform(truth[c_anchor]) @ truth[n], CORRECT)
                        for n in range(len(ids)) if ceiling.connected[n] and n != c_anchor)
    rows, errs = [], []
    for n, k in enumerate(ids):
        if not res.connected[n]:
            rows.append({"fragment": k, "placed": False, "component": res.component[n],
                         "reason": res.not_in_scene().get(n, "")})
            continue
        T_gt = invert_transform(truth[anchor]) @ truth[n]
        rre, rte = transform_errors(res.T_world_scan[n], T_gt)
        if n != anchor:
            errs.append(rte)
        rows.append({"fragment": k, "placed": True, "RRE_deg": rre, "RTE_m": rte,
                     "support": res.support[n], "weak": res.weak[n],
                     "correct": bool(rre <= CORRECT[0] and rte <= CORRECT[1]),
                     "wrong": is_wrong(rre, rte)})
    further = []
    for c, a in enumerate(res.anchors[1:], start=1):
        members = [n for n in range(len(ids)) if res.component[n] == c]
        ok = []
        for n in members:
            rre, rte = transform_errors(res.T_component_scan[n], invert_transform(truth[a]) @ truth[n])
            ok.append(bool(rre <= CORRECT[0] and rte <= CORRECT[1]))
        further.append({"frame": ids[a], "fragments": [ids[n] for n in members], "correct_within": sum(ok)})
    others = [r for n, r in enumerate(rows) if n != anchor]  # the scene's frame is exact by definition
    return {"scene": scene.name, "n_fragments": len(ids), "seconds": seconds, "registered_here": registered,
            "scene_frame": ids[anchor], "n_pairs_registered": len(res.pairs), "edges_used": len(res.edges_used),
            "edges_rejected": len(res.edges_rejected),
            "placed": sum(r["placed"] for r in others),
            "correct": sum(r.get("correct", False) for r in others),
            "correct_fraction": float(np.mean([r.get("correct", False) for r in others])) if others else float("nan"),
            "wrongly_placed": sum(r.get("wrong", False) for r in others),
            "right_registrations": len(right), "ceiling_correct": int(ceiling_right),
            "between": sum(r["placed"] and not r["correct"] and not r["wrong"] for r in others),
            "weak": sum(r.get("weak", False) for r in others),
            "ATE_m": float(np.sqrt(np.mean(np.square(errs)))) if errs else float("nan"),
            "further_components": further, "fragments": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--scenes", nargs="*", default=None)
    ap.add_argument("--first", type=int, default=20, help="first K fragments (0: all)")
    ap.add_argument("--weights", default=None, help="weights for every scene (default: the shipped ones)")
    ap.add_argument("--scene-weights", nargs="*", default=None,
                    help="SCENE=WEIGHTS pairs: per-scene weights (e.g. each fold's held-out scene)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--solver", default="irls")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--pairs-dir", default=None, help="keep and reuse the pairwise registrations here")
    ap.add_argument("--join", action=argparse.BooleanOptionalAction, default=True,
                    help="join what the solve leaves outside (yoho.multiway.join_components; default on)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    per_scene = dict(s.split("=", 1) for s in (args.scene_weights or []))
    try:  # the output and the data, before the work
        check_writable(args.out, "--out", make_parent=True)
        bench = load_benchmark(args.data, "3DMatch")
    except InputError as exc:
        ap.error(str(exc))
    out = {"first": args.first, "weights": args.weights or "shipped", "scene_weights": per_scene,
           "solver": args.solver, "join": args.join, "scenes": []}
    for scene in bench.scenes:
        if args.scenes and scene.name not in args.scenes:
            continue
        weights = per_scene.get(scene.name, args.weights)
        r = evaluate_scene(bench, scene, args.first, weights, args.seed, args.solver,
                           Path(args.pairs_dir) if args.pairs_dir else None, args.workers, join=args.join)
        r["weights"] = weights or "shipped"
        out["scenes"].append(r)
        n = r["n_fragments"] - 1
        print(f"{scene.name[:40]:40s} {r['n_fragments']:3d} fragments: {r['placed']} of {n} placed, "
              f"{r['correct']} right ({r['correct_fraction']:.2f}), {r['between']} between, "
              f"{r['wrongly_placed']} wrong, {r['weak']} weak, ATE {r['ATE_m']:.3f} m; ceiling {r['ceiling_correct']} "
              f"right from the {r['right_registrations']} right registrations; {r['seconds']:.0f} s "
              f"({r['n_pairs_registered']} pairs, {r['edges_rejected']} edges rejected, "
              f"{len(r['further_components'])} further components)", flush=True)
    if out["scenes"]:
        tot = sum(r["n_fragments"] - 1 for r in out["scenes"])
        out["total"] = {"fragments_besides_frames": tot, "correct": sum(r["correct"] for r in out["scenes"]),
                        "wrong": sum(r["wrongly_placed"] for r in out["scenes"]),
                        "ceiling_correct": sum(r["ceiling_correct"] for r in out["scenes"])}
        t = out["total"]
        print(f"all: {t['correct']} of {tot} right ({t['correct'] / tot:.2f}), {t['wrong']} wrong; "
              f"ceiling {t['ceiling_correct']}")
    write_report(args.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
