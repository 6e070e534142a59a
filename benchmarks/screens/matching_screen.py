"""RR of yoho-o (1k) on one scene's RR pairs when its estimator gets mutual, one-way or union
nearest-neighbour matches, or mutual matches re-ranked by the group features.

``--sets`` picks the match sets: ``mutual`` (today's), ``s2t`` (every source keypoint's nearest
target), ``union`` (both one-way sets), ``group-K`` / ``groupu-K``: each keypoint's K nearest
neighbours by the invariant descriptor (both ways) are re-scored by the aligned group-feature
correlation max_m <f_l(q), P_m f_l(p)> and the mutual best pairs under that score kept
(``group_reranked``: strict, or the looser union test). ``RR_oracle_fit`` is the RR of the
Kabsch fit on each pair's correct matches alone: whether the matches that count as correct
(within 0.1 m) also place the pose within the RR threshold. Each set's
correct-match median, IR and FMR over the RR pairs are given beside its RR.

    python benchmarks/screens/matching_screen.py --data ../shared/data/3dmatch_test_predator --scene SCENE \
        --weights FOLD.npz --out benchmarks/screens/results/matching_screen_FOLD.json

Each of ``--seeds`` (default 0 1 2) draws every fragment's keypoints and seeds RANSAC as
``yoho benchmark --seed`` does, so the mutual set's RR per seed is the benchmark's yoho-o
``--refine none`` figure. The correct-match median, IR, FMR and oracle fit are over all pairs
and seeds. (Until the more-pairs round the keypoints were drawn once and only RANSAC took the seeds, so
the seeds agreed and the RR was one keypoint draw: on mit_lab's 3DMatch pairs three draws
span 0.556-0.689.) A match counts as correct within ``yoho.metrics.INLIER_DISTANCE_M`` (0.1 m) under
the ground truth, the IR's test.
"""
from __future__ import annotations

import argparse
import sys
import json
import time
from pathlib import Path

import numpy as np
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: common.py
from common import write_report  # noqa: E402

from yoho import group as G
from yoho.benchmark import _pair_seed
from yoho.datasets import load_benchmark
from yoho.errors import InputError, YohoError
from yoho.geometry import kabsch
from yoho.io import check_writable
from yoho.methods import make_method
from yoho.metrics import (
    correct_matches,
    counts_for_registration_recall,
    feature_match_recall,
    is_registration_success,
)
from yoho.pipeline import estimate, overlap_verifier

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--data", required=True, help="3DMatch-layout dataset root")
ap.add_argument("--scene", required=True)
ap.add_argument("--weights", required=True)
ap.add_argument("--out", required=True)
ap.add_argument("--sets", nargs="+", default=["mutual", "s2t", "union"],
                help="match sets: mutual, s2t, union, group-K, groupu-K (K >= 1)")
ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                help="benchmark seeds: each draws the keypoints and seeds RANSAC")
args = ap.parse_args()
for name in args.sets:
    kind, _, k = name.partition("-")
    if name not in ("mutual", "s2t", "union") and not (kind in ("group", "groupu") and k.isdigit() and int(k) >= 1):
        ap.error(f"--sets: unknown set {name!r} (mutual, s2t, union, group-K or groupu-K with K >= 1)")
root, scene_name, w, out_path = args.data, args.scene, args.weights, args.out
try:  # the output, before the work
    check_writable(out_path, "--out", make_parent=True)
except InputError as exc:
    ap.error(str(exc))
seeds = args.seeds
if min(seeds) < 0:
    ap.error(f"--seeds: seeds are >= 0 (got {min(seeds)})")
try:
    m = make_method("yoho-o", weights=w, iters=1000)
except YohoError as exc:
    ap.error(str(exc))


def group_reranked(src: dict, tgt: dict, sim: np.ndarray, k: int, union: bool) -> np.ndarray:
    """(C, 2) matches re-ranked by the aligned f_l correlation among each keypoint's ``k`` best
    candidates by ``sim`` (N, M), the descriptor dot products.

    Strict (``union`` False): source s keeps its best-scoring target t among its own k
    candidates when s is also t's best among t's own k; with k = 1 this is the mutual test.
    Union: each keypoint's best among all candidate pairs that hold it (a looser test).
    """
    n_s, n_t = sim.shape
    k = min(k, n_s, n_t)
    rows = np.argpartition(-sim, k - 1, axis=1)[:, :k]  # (N, k) targets of each source
    cols = np.argpartition(-sim, k - 1, axis=0)[:k].T  # (M, k) sources of each target
    from_s = np.stack([np.repeat(np.arange(n_s), k), rows.ravel()], 1)
    from_t = np.stack([cols.ravel(), np.repeat(np.arange(n_t), k)], 1)
    cand, inverse = np.unique(np.concatenate([from_s, from_t]), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    score = np.empty(len(cand))
    for s0 in range(0, len(cand), 4096):
        c = cand[s0:s0 + 4096]
        score[s0:s0 + 4096] = G.coarse_rotation_scores(tgt["fl"][c[:, 1]].astype(np.float32),
                                                       src["fl"][c[:, 0]].astype(np.float32)).max(axis=1)
    if union:
        best_s = np.full(n_s, -np.inf)
        best_t = np.full(n_t, -np.inf)
        np.maximum.at(best_s, cand[:, 0], score)
        np.maximum.at(best_t, cand[:, 1], score)
        pairs = cand[(score >= best_s[cand[:, 0]]) & (score >= best_t[cand[:, 1]])]
        _, first = np.unique(pairs[:, 0], return_index=True)  # exact ties: one target per source
        pairs = pairs[first]
        _, first = np.unique(pairs[:, 1], return_index=True)
        return pairs[np.sort(first)]
    s_score = score[inverse[:n_s * k]].reshape(n_s, k)
    t_score = score[inverse[n_s * k:]].reshape(n_t, k)
    s_best = rows[np.arange(n_s), s_score.argmax(1)]  # each source's target
    t_best = cols[np.arange(n_t), t_score.argmax(1)]  # each target's source
    keep = np.flatnonzero(t_best[s_best] == np.arange(n_s))
    return np.stack([keep, s_best[keep]], 1)

def loop_pairs(b, sc, seed: int, si: int, feats: dict, res, counts, irs, oracle, times) -> None:
    """Score every match set on the RR pairs of scene ``sc`` for benchmark seed ``seed`` (index
    ``si``): RANSAC successes go to ``res[set][si]``, the per-pair figures to the other lists."""
    for p in sc.pairs:
        if not counts_for_registration_recall(p.i, p.j):
            continue
        for k in (p.i, p.j):
            if k not in feats:  # the benchmark's keypoint seed of fragment k
                feats[k] = m.extract(b.load_fragment(sc, k), _pair_seed(seed, sc.name, k, 1 << 30))
        src, tgt = feats[p.j], feats[p.i]
        # Unit descriptors: the nearest is the largest dot product; the mutual set taken from the
        # argmaxes is ``yoho.matching.mutual_nearest_neighbours``'s up to exact ties.
        sim = src["descriptors"].astype(np.float32) @ tgt["descriptors"].astype(np.float32).T
        s2t, t2s = sim.argmax(1), sim.argmax(0)
        n = len(s2t)
        mutual = np.flatnonzero(t2s[s2t] == np.arange(n))
        c_mut = np.stack([mutual, s2t[mutual]], 1)
        c_s2t = np.stack([np.arange(n), s2t], 1)
        extra = np.flatnonzero(s2t[t2s] != np.arange(len(t2s)))  # target rows whose NN source is not mutual
        c_union = np.concatenate([c_s2t, np.stack([t2s[extra], extra], 1)])
        verify = overlap_verifier(src, tgt, m.config_)
        sets = {"mutual": c_mut, "s2t": c_s2t, "union": c_union}
        for name in args.sets:
            corr = sets[name] if name in sets else group_reranked(
                src, tgt, sim, int(name.split("-")[1]), name.startswith("groupu"))
            ok = correct_matches(src["keypoints"][corr[:, 0]], tgt["keypoints"][corr[:, 1]], p.T_target_source)
            counts[name].append(int(ok.sum()))
            irs[name].append(float(ok.mean()) if len(ok) else 0.0)
            # The oracle fit: Kabsch on the correct matches alone (is their least-squares pose right?)
            fit = (kabsch(src["keypoints"][corr[ok, 0]].astype(np.float64), tgt["keypoints"][corr[ok, 1]].astype(np.float64))
                   if ok.sum() >= 3 else np.eye(4))
            oracle[name].append(bool(is_registration_success(fit, p.T_target_source, p.information)))
            t0 = time.perf_counter()
            r, _ = estimate(m.extractor.networks, src, tgt, corr, "yoho-o", m.config_.inlier_threshold, 1000,
                            _pair_seed(seed, sc.name, p.i, p.j), verify)
            times[name].append(time.perf_counter() - t0)
            res[name][si].append(bool(is_registration_success(r.T_target_source, p.T_target_source, p.information)))


benches = {}
for bname in ("3DMatch", "3DLoMatch"):  # both benchmarks and the scene, before the work
    try:
        b = load_benchmark(root, bname)
    except YohoError as exc:
        ap.error(str(exc))
    sc = next((s for s in b.scenes if s.name == scene_name), None)
    if sc is None:
        ap.error(f"no scene {scene_name} in {root} ({bname}); found: {', '.join(s.name for s in b.scenes)}")
    benches[bname] = (b, sc)
# per benchmark and set: RANSAC successes, one list per seed; the other figures over all pairs and seeds
res = {bn: {k: [[] for _ in seeds] for k in args.sets} for bn in benches}
counts, irs, oracle, times = ({bn: {k: [] for k in args.sets} for bn in benches} for _ in range(4))
for si, seed in enumerate(seeds):
    feats = {}  # one seed's features, shared by both benchmarks (they hold the same fragments)
    for bname, (b, sc) in benches.items():
        loop_pairs(b, sc, seed, si, feats, res[bname], counts[bname], irs[bname], oracle[bname], times[bname])
out = {}
for bname in benches:
    out[bname] = {k: {"RR": float(np.mean(v)), "RR_per_seed": [round(float(np.mean(x)), 3) for x in v],
                      "seeds": seeds, "pairs": len(v[0]),
                      "correct_median": float(np.median(counts[bname][k])), "IR": float(np.mean(irs[bname][k])),
                      "FMR": feature_match_recall(irs[bname][k]),
                      "RR_oracle_fit": float(np.mean(oracle[bname][k])),
                      "estimate_s": float(np.median(times[bname][k]))}
                  for k, v in res[bname].items()}
    print(w, bname, json.dumps(out[bname]), flush=True)
write_report(out_path, out)
