"""Fit the calibrated confidence (yoho.confidence) and report how well it separates.

One command refits it after the descriptor weights change:

    python benchmarks/fit_confidence.py --data ../shared/data/3dmatch_test_predator \
        --pairs fold_a.pairs.jsonl fold_b.pairs.jsonl --weights-for src/yoho/weights/yoho_pn.npz \
        --out src/yoho/weights/confidence.json

Examples:
* every RR pair of the ``--pairs`` files (written by ``benchmarks/folds.py``, by
  ``benchmarks/screens/compare.py --pairs-out`` with ``--refines icp``, or by ``yoho benchmark --refine
  icp --out``, on scenes the descriptor weights
  did not train on), labelled by the 3DMatch RR test, with the given ``--method`` (default
  yoho-o), each with the evidence the harness records (:class:`yoho.confidence.Evidence`);
* negatives that a user meets: fragments of *different* scenes, and fragments of one scene that
  do not overlap at all (by their world poses), registered here with the weights that scored
  each file (recorded in the pairs' config, passed as ``--pair-weights`` in the same order).

Held-out report: the model is fitted on all scenes but one and scored on that one, for every
scene in turn (3DMatch and 3DLoMatch pairs together); then the shipped model is fitted on all.
Its threshold (``ConfidenceModel.threshold``, what ``confident`` means) is the lowest at which
the held-out precision reaches ``--target-precision`` (0.95).
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from pathlib import Path

import numpy as np

from yoho.confidence import (FEATURES, GEOMETRIC_FIELDS, Evidence, alignment_evidence, feature_vector, fit,
                             precision_recall, reliability, shipped_model)
from yoho.datasets import load_benchmark
from yoho.errors import InputError
from yoho.geometry import apply_transform, invert_transform
from yoho.icp import prepare_icp_cloud, refine_icp
from yoho.io import check_writable
from yoho.matching import MATCHINGS
from yoho.methods import make_method

VOXEL = 0.025
BASE_FEATURES = ("log_inliers", "inlier_ratio", "icp_fitness", "icp_rmse_voxels")


def _records(path: str) -> list[dict]:
    """Per-pair records of a ``screens/compare.py --pairs-out`` file (.jsonl), a ``benchmarks/folds.py``
    records file (.jsonl.gz, its header line left out) or a ``yoho benchmark --out`` file
    (.json, its "pairs")."""
    if path.endswith(".jsonl.gz"):
        with gzip.open(path, "rt") as fh:
            return [json.loads(line) for line in fh.read().splitlines()[1:]]
    if path.endswith(".jsonl"):
        return [json.loads(line) for line in Path(path).read_text().splitlines()]
    res = json.loads(Path(path).read_text())
    return [{"method": res["method"], "benchmark": res["benchmark"], **r} for r in res["pairs"]]


def _matching_of(path: str) -> str:
    """The matching a ``benchmarks/folds.py`` records file was registered with (its header)."""
    with gzip.open(path, "rt") as fh:
        return json.loads(fh.readline()).get("matching", "mutual")


def _rows_from_pairs(path: str, method: str, data: str) -> list[dict]:
    """The RR pairs of one pairs file as rows; evidence recorded before some geometric field
    existed gets the missing ones here from the fragments, the final estimate and the RANSAC
    one, as ``yoho benchmark`` computes them (:func:`yoho.confidence.alignment_evidence`)."""
    rows = []
    bench = None
    clouds: dict = {}
    for r in _records(path):
        if r["method"] != method or "success" not in r or r.get("icp_fitness") is None or "evidence" not in r:
            continue
        evidence = dict(r["evidence"])
        if not GEOMETRIC_FIELDS <= evidence.keys():
            if bench is None:
                bench = load_benchmark(data, "3DMatch")
                scenes = {sc.name: sc for sc in bench.scenes}
            for k in (r["i"], r["j"]):
                if (r["scene"], k) not in clouds:
                    clouds[(r["scene"], k)] = prepare_icp_cloud(bench.load_fragment(scenes[r["scene"]], k), VOXEL)
            coarse = r.get("unrefined", {}).get("T_target_source")
            geometry = alignment_evidence(clouds[(r["scene"], r["j"])], clouds[(r["scene"], r["i"])],
                                          np.array(r["T_target_source"]),
                                          None if coarse is None else np.array(coarse), np.zeros(3), np.zeros(3))
            evidence.update({k: v for k, v in geometry.items() if k not in evidence})  # recorded values stay
        rows.append({"scene": r["scene"], "kind": r["benchmark"], "label": int(r["success"]),
                     "rre_deg": r.get("RRE_deg"), "x": feature_vector(Evidence(**evidence), VOXEL, FEATURES).tolist()})
    return rows


def _negatives(data: str, weights: str, scene_name: str, used: dict[str, set[int]], n: int, seed: int,
               method_name: str, cache_dir: str | None, matching: str = "mutual",
               second_weights: str | None = None) -> list[dict]:
    """``n`` non-overlapping same-scene pairs and ``n`` pairs with a fragment of another scene,
    registered with ``weights`` (and ``second_weights``' matches beside its own); all labelled
    0 and attributed to ``scene_name``. Fragments are drawn from those the pairs files used
    (``used``: scene -> ids), whose features the benchmark cache holds (same key and seeds as
    ``yoho benchmark``)."""
    from yoho.benchmark import FeatureCache, _pair_seed

    bench = load_benchmark(data, "3DMatch")
    scenes = {s.name: s for s in bench.scenes}
    scene = scenes[scene_name]
    others = [scenes[s] for s in sorted(used) if s != scene_name and s in scenes] or \
        [s for s in bench.scenes if s.name != scene_name]
    rng = np.random.default_rng(seed)
    method = make_method(method_name, weights=weights, matching=matching, second_weights=second_weights)
    cache = FeatureCache(Path(cache_dir) if cache_dir else None, method, {"rotation_seed": None, "seed": 0})
    ids = sorted(used[scene_name])
    poses = {k: bench.fragment_pose(scene, k) for k in ids}
    cloud_cache: dict = {}

    def load(sc, k):
        if (sc.name, k) not in cloud_cache:
            pts = bench.load_fragment(sc, k)
            hit = cache.load(sc.name, k, sc.fragment_path(k))
            feats = hit[0] if hit else method.extract(pts, seed=_pair_seed(0, sc.name, k, 1 << 30))
            cloud_cache[(sc.name, k)] = (feats, prepare_icp_cloud(pts, VOXEL), pts)
        return cloud_cache[(sc.name, k)]

    jobs = []
    tries = 0
    while sum(1 for j in jobs if j[0] == "no overlap") < n and tries < 50 * n:
        tries += 1
        i, j = rng.choice(ids, size=2, replace=False)
        pi, pj = load(scene, i)[2], load(scene, j)[2]
        moved = apply_transform(invert_transform(poses[i]) @ poses[j], pj[:: max(1, len(pj) // 1500)])
        from scipy.spatial import cKDTree

        d, _ = cKDTree(pi).query(moved)
        if np.mean(d < 0.1) == 0.0:
            jobs.append(("no overlap", (scene, i), (scene, j)))
    for _ in range(n):
        other = others[rng.integers(len(others))]
        pool = sorted(used.get(other.name, set())) or sorted({p.i for p in other.pairs})
        k_other = int(rng.choice(pool))
        jobs.append(("other scene", (scene, int(rng.choice(ids))), (other, k_other)))
    rows = []
    for kind, (sa, ka), (sb, kb) in jobs:
        fa, ca, _ = load(sa, ka)
        fb, cb, _ = load(sb, kb)
        out = method.register(fb, fa, seed=int(rng.integers(1 << 30)))
        icp = refine_icp(cb, ca, out.T_target_source)
        geometry = alignment_evidence(cb, ca, icp.T_target_source, out.T_target_source, np.zeros(3), np.zeros(3))
        ev = Evidence(out.num_inliers, len(out.correspondences), icp.fitness, icp.rmse, **out.info["evidence"],
                      **geometry)
        rows.append({"scene": scene_name, "kind": kind, "label": 0, "rre_deg": None,
                     "x": feature_vector(ev, VOXEL, FEATURES).tolist()})
    return rows


def build_rows(args) -> list[dict]:
    """The labelled rows of every ``--pairs`` file, with its scene's negatives (once a scene)."""
    rows, used = [], {}
    for path in args.pairs:
        for r in _records(path):
            used.setdefault(r["scene"], set()).update((r["i"], r["j"]))
    negatives_for: set[str] = set()
    seconds = args.pair_second_weights or [None] * len(args.pairs)
    for path, weights, second in zip(args.pairs, args.pair_weights, seconds):
        own = _rows_from_pairs(path, args.method, args.data)
        rows += own
        for scene in sorted({r["scene"] for r in own} - negatives_for):  # once per scene
            negatives_for.add(scene)
            rows += _negatives(args.data, weights, scene, used, args.negatives, args.seed, args.method,
                               args.cache_dir, args.matching, second)
    return rows


def _rows_key(args) -> dict:
    """What the rows depend on (the pairs files by content)."""
    from hashlib import sha1

    return {"pairs": [sha1(Path(p).read_bytes()).hexdigest()[:12] for p in args.pairs],
            "pair_weights": [sha1(Path(w).read_bytes()).hexdigest()[:12] for w in args.pair_weights],
            **({"pair_second_weights": [sha1(Path(w).read_bytes()).hexdigest()[:12] for w in args.pair_second_weights]}
               if args.pair_second_weights else {}),
            "method": args.method, "matching": args.matching, "negatives": args.negatives, "seed": args.seed, "features": list(FEATURES)}


def load_rows(path: str, args) -> list[dict] | None:
    """The cached rows at ``path``, or None when there are none or they were made from other inputs."""
    if not Path(path).exists():
        return None
    with gzip.open(path, "rt") as fh:
        data = json.load(fh)
    return data["rows"] if data.get("key") == _rows_key(args) else None


def save_rows(path: str, args, rows: list[dict]) -> None:
    with gzip.open(path, "wt") as fh:
        json.dump({"key": _rows_key(args), "rows": rows}, fh)


def leave_scene_out(x: np.ndarray, y: np.ndarray, scene_of: np.ndarray, features: tuple[str, ...],
                    l2: float = 1e-2, home: np.ndarray | None = None) -> np.ndarray:
    """Held-out probabilities (N,) of feature rows ``x`` (N, F): each scene's rows predicted by
    the model fitted on the other scenes (NaN where those lack either label).

    ``home`` (N,): the real scene each row stays out with (default: its own scene). Rows whose
    home is not their own scene only train: a generated scene's rows (a re-scan's home is the
    real scene it re-scans, so it stays out of that scene's fold; a procedural room's is "",
    so it trains every fold). Only rows at home are held out and predicted."""
    home = scene_of if home is None else home
    p = np.full(len(y), np.nan)
    for s in sorted(set(scene_of[home == scene_of].tolist())):
        m = scene_of == s
        rest = home != s
        if len(np.unique(y[rest])) == 2:
            p[m] = fit(x[rest], y[rest], l2=l2, features=features).predict(x[m])
    return p


def threshold_reaching(p: np.ndarray, y: np.ndarray, target: float) -> float | None:
    """The lowest threshold on the 0.01 grid (0.30-0.98) at which the precision of ``p`` reaches ``target``."""
    ok = np.isfinite(p)
    for t in np.round(np.arange(0.3, 0.99, 0.01), 2):
        if precision_recall(p[ok], y[ok], t)[0] >= target:
            return float(t)
    return None


def nested_threshold(x: np.ndarray, y: np.ndarray, scene_of: np.ndarray, features: tuple[str, ...],
                     target: float, l2: float = 1e-2, trains: np.ndarray | None = None,
                     home: np.ndarray | None = None) -> tuple[dict, np.ndarray]:
    """The held-out precision and recall when the threshold, too, is chosen as the shipped
    model's is, without the held-out scene: for each scene, the threshold at which the other
    scenes' own leave-one-out predictions reach ``target``, applied to this scene's held-out
    predictions. The honest figure of what a user on a new scene gets.

    ``trains`` (N,) bool: the rows a model may be fitted on (default: all); precision and recall
    are over these. ``home`` (N,): as :func:`leave_scene_out` takes it (rows away from home,
    the generated scenes', only train, and stay out of their home scene's folds). Returns that
    summary (pooled and by scene, with each scene's threshold) and ``called`` (N,) bool: every
    row of a scene that got a model, called confident or not."""
    trains = np.ones(len(y), dtype=bool) if trains is None else trains
    home = scene_of if home is None else home
    at_home = home == scene_of
    called = np.zeros(len(y), dtype=bool)
    scored = np.zeros(len(y), dtype=bool)
    per_scene = {}
    for s in sorted(set(scene_of[at_home].tolist())):
        m = scene_of == s
        rest = trains & (home != s)
        if len(np.unique(y[rest])) < 2 or len(set(scene_of[rest & at_home])) < 2:
            continue
        inner = leave_scene_out(x[rest], y[rest], scene_of[rest], features, l2, home[rest])
        t = threshold_reaching(inner, y[rest], target)
        t = 0.5 if t is None else t
        called[m] = fit(x[rest], y[rest], l2=l2, features=features).predict(x[m]) >= t
        scored[m & trains] = True
        pr, rc = precision_recall(called[m & trains].astype(float), y[m & trains], 0.5)
        per_scene[s] = {"threshold": t, "precision": pr, "recall": rc}
    pr, rc = precision_recall(called[scored].astype(float), y[scored], 0.5)
    return {"precision": pr, "recall": rc, "by_scene": per_scene}, called


def plot_reliability(path: Path, p: np.ndarray, y: np.ndarray, title: str = "held out") -> None:
    from yoho.plots import pyplot

    plt = pyplot()
    bins = reliability(p, y)
    fig, ax = plt.subplots(1, 2, figsize=(9, 4))
    ax[0].plot([0, 1], [0, 1], "k--", lw=1)
    ax[0].plot([b["predicted"] for b in bins], [b["observed"] for b in bins], "o-")
    for b in bins:
        ax[0].annotate(str(b["n"]), (b["predicted"], b["observed"]), fontsize=7)
    ax[0].set(xlabel="predicted confidence", ylabel="observed success rate", title=f"reliability ({title})")
    ax[1].hist([p[y == 1], p[y == 0]], bins=20, range=(0, 1), label=["RR success", "failure / no overlap"])
    ax[1].axvline(0.5, color="k", lw=1)
    ax[1].set(xlabel="confidence", ylabel="pairs", title=f"{title} pairs")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="3DMatch-layout dataset root")
    ap.add_argument("--pairs", nargs="+", required=True,
                    help="screens/compare.py --pairs-out (.jsonl) or yoho benchmark --refine icp --out (.json) files")
    ap.add_argument("--pair-weights", nargs="+", required=True,
                    help="the weights that scored each --pairs file (for the negatives)")
    ap.add_argument("--pair-second-weights", nargs="+", default=None,
                    help="the second network that matched beside each --pair-weights (folds.py --second-recipe; "
                         "the model goes to yoho.confidence.SECOND_MODEL_PATH)")
    ap.add_argument("--weights-for", required=True, help="the shipped weights this model goes with")
    ap.add_argument("--method", default="yoho-o")
    ap.add_argument("--matching", choices=MATCHINGS, default="mutual",
                    help="the matching the pairs were registered with and the negatives are (the model "
                         "goes to yoho.confidence.MODEL_PATHS[MATCHING])")
    ap.add_argument("--negatives", type=int, default=30, help="of each kind, per scene")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--target-precision", type=float, default=0.95,
                    help="the model's threshold is the lowest at which the held-out precision reaches this "
                         "(0.5 when none does)")
    ap.add_argument("--cache-dir", default=None, help="the benchmark feature cache the pairs files used")
    ap.add_argument("--out", required=True, help="model JSON")
    ap.add_argument("--report", default="benchmarks/results/confidence.json")
    ap.add_argument("--plot", default="benchmarks/figures/confidence_reliability.png")
    ap.add_argument("--fold-models", default=None,
                    help="also write, for every scene, the model fitted without it (FOLDER/SCENE.json, its "
                         "threshold the nested one): what a change judged on that scene may use honestly")
    ap.add_argument("--rows", default=None,
                    help="cache of the labelled feature rows (.json.gz): read when it was made from the same "
                         "pairs files and options, written otherwise (the slow part: evidence and negatives)")
    args = ap.parse_args(argv)
    if len(args.pairs) != len(args.pair_weights):
        ap.error("give one --pair-weights per --pairs file")
    if args.pair_second_weights is not None and len(args.pair_second_weights) != len(args.pairs):
        ap.error("give one --pair-second-weights per --pairs file")
    missing = [f for f in [*args.pairs, *args.pair_weights, *(args.pair_second_weights or []), args.weights_for]
               if not Path(f).is_file()]
    if missing:
        ap.error(f"not found: {missing[0]}")
    other = [f for f in args.pairs if f.endswith(".jsonl.gz") and _matching_of(f) != args.matching]
    if other:
        ap.error(f"{other[0]}: registered with {_matching_of(other[0])} matching, not --matching {args.matching}")
    try:  # the outputs and the data, before the work
        for flag, path in (("--out", args.out), ("--report", args.report), ("--plot", args.plot),
                           ("--rows", args.rows), ("--fold-models", args.fold_models and str(Path(args.fold_models) / "x"))):
            if path:
                check_writable(path, flag, make_parent=True)
        load_benchmark(args.data, "3DMatch")
    except InputError as exc:
        ap.error(str(exc))

    rows = load_rows(args.rows, args) if args.rows else None
    if rows is None:
        rows = build_rows(args)
        if args.rows:
            save_rows(args.rows, args, rows)
    scenes = sorted({r["scene"] for r in rows})
    x = np.array([r["x"] for r in rows])
    y = np.array([r["label"] for r in rows])
    scene_of = np.array([r["scene"] for r in rows])

    def held_out(columns: list[int]) -> np.ndarray:
        return leave_scene_out(x[:, columns], y, scene_of, tuple(FEATURES[c] for c in columns))

    held_p = held_out(list(range(len(FEATURES))))
    nested, _ = nested_threshold(x, y, scene_of, FEATURES, args.target_precision)
    ok = np.isfinite(held_p)
    precision, recall = precision_recall(held_p[ok], y[ok])
    # the same protocol with the first four features only (the model before the evidence grew)
    base_p = held_out([FEATURES.index(f) for f in BASE_FEATURES])
    base_precision, base_recall = precision_recall(base_p[ok], y[ok])
    # and with the shipped model's features (what this fit would replace)
    shipped = shipped_model(args.matching, second=args.pair_second_weights is not None)
    shipped_features = list(shipped.features) if shipped is not None else list(BASE_FEATURES)
    shipped_p = held_out([FEATURES.index(f) for f in shipped_features])
    shipped_sweep = {float(t): precision_recall(shipped_p[ok], y[ok], t) for t in (0.5, 0.6, 0.7, 0.8, 0.9)}
    # the threshold at which the held-out precision reaches the target, and its recall there
    sweep = []
    for t in np.round(np.arange(0.3, 0.96, 0.05), 2):
        pr, rc = precision_recall(held_p[ok], y[ok], t)
        sweep.append({"threshold": float(t), "precision": pr, "recall": rc})
    # the model's own threshold: the lowest at which the held-out precision reaches the target
    reaching = threshold_reaching(held_p, y, args.target_precision)
    threshold = 0.5 if reaching is None else reaching
    at_threshold = precision_recall(held_p[ok], y[ok], threshold)
    kinds = sorted({r["kind"] for r in rows})
    kind_of = np.array([r["kind"] for r in rows])
    by_kind = {k: {"n": int(np.sum(kind_of == k)),
                   "called_confident": float(np.mean(held_p[kind_of == k] >= 0.5)),
                   "called_confident_at_threshold": float(np.mean(held_p[kind_of == k] >= threshold))}
               for k in kinds}
    by_scene = {}
    for sc in scenes:
        m = (scene_of == sc) & ok
        pr, rc = precision_recall(held_p[m], y[m])
        by_scene[sc] = {"n": int(m.sum()), "n_positive": int(y[m].sum()), "precision": pr, "recall": rc}
    report = {"held_out_scenes": scenes, "by_scene": by_scene, "n_pairs": int(ok.sum()), "n_positive": int(y[ok].sum()),
              "precision_at_0.5": precision, "recall_at_0.5": recall, "by_kind": by_kind,
              "features": list(FEATURES), "base_features": list(BASE_FEATURES),
              "base_precision_at_0.5": base_precision, "base_recall_at_0.5": base_recall,
              "shipped_features": shipped_features,
              "shipped_features_precision_recall": {str(t): v for t, v in shipped_sweep.items()},
              "threshold_sweep": sweep, "threshold": threshold,
              "threshold_reaches_target_precision": reaching is not None,
              "precision_at_threshold": at_threshold[0], "recall_at_threshold": at_threshold[1],
              "nested": nested,
              "reliability": reliability(held_p[ok], y[ok]), "target": "precision >= 0.95 at recall >= 0.8"}
    from hashlib import sha1

    model = fit(x, y, info={"weights_sha1": sha1(Path(args.weights_for).read_bytes()).hexdigest()[:12],
                            "matching": args.matching, "two_networks": args.pair_second_weights is not None,
                            "fitted_on_scenes": scenes, "n_pairs": len(rows),
                            "held_out_precision": precision, "held_out_recall": recall,
                            "command": " ".join(sys.argv)})
    model.threshold = threshold
    model.save(args.out)
    if args.fold_models:
        for sc, nest in nested["by_scene"].items():
            rest = scene_of != sc
            held = fit(x[rest], y[rest], info={**model.info, "fitted_on_scenes": [s for s in scenes if s != sc],
                                               "held_out_scene": sc, "n_pairs": int(rest.sum())})
            held.threshold = nest["threshold"]
            held.save(Path(args.fold_models) / f"{sc}.json")
    Path(args.report).write_text(json.dumps(report, indent=1) + "\n")
    plot_reliability(Path(args.plot), held_p[ok], y[ok])
    print(json.dumps({k: v for k, v in report.items() if k not in ("reliability", "threshold_sweep")}, indent=1))
    for row in sweep:
        print(f"threshold {row['threshold']:.2f}: held-out precision {row['precision']:.3f}, recall {row['recall']:.3f}")
    print(f"wrote {args.out}, {args.report}, {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
