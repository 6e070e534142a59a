"""The benchmark harness: run a registration method over a 3DMatch-style benchmark.

It extracts (and caches) features per fragment, registers every GT pair, and scores the
3DMatch protocol (see :mod:`yoho.metrics`): per-scene FMR / IR / RR, their mean over scenes,
the figures pooled over all pairs, and timings. The JSON schema is documented in the README.
"""

from __future__ import annotations

import hashlib
import json
import resource
import tempfile
import time
import warnings
import zlib
from collections import OrderedDict
from pathlib import Path
from statistics import median
from typing import Callable

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from yoho import __version__
from yoho.datasets import BenchmarkScene, RegistrationBenchmark, load_benchmark
from yoho.confidence import Evidence, alignment_evidence, assess
from yoho.icp import IcpCloud, alignment_fitness, check_refine, prepare_icp_cloud, refine_icp
from yoho.methods import PairOutcome, RegistrationMethod
from yoho.parallel import Runner, one_thread, open_spilled, runner, spill_arrays
from yoho.metrics import (
    counts_for_registration_recall,
    feature_match_recall,
    information_is_scorable,
    inlier_ratio,
    rre_rte,
    transformation_rmse_sq,
    RMSE_THRESHOLD_M,
)

DEFAULT_CACHE = Path.home() / ".cache" / "yoho" / "features"


def _pair_seed(seed: int, scene: str, i: int, j: int) -> int:
    return int(np.random.SeedSequence([seed, zlib.crc32(scene.encode()), i, j]).generate_state(1)[0] >> 1)


class FeatureCache:
    """Per-fragment feature files keyed by method config, rotation and fragment identity."""

    def __init__(self, folder: Path | None, method: RegistrationMethod, extra_key: dict):
        self.folder = folder
        # Methods that share features (yoho-o / yoho-c / ransac) share cache entries.
        config = method.feature_config() if hasattr(method, "feature_config") else method.config()
        key = json.dumps({"config": config, **extra_key, "version": __version__},
                         sort_keys=True, default=str)
        self.tag = hashlib.sha1(key.encode()).hexdigest()[:16]

    def _path(self, scene: str, k: int, source: Path) -> Path | None:
        if self.folder is None:
            return None
        st = source.stat()
        ident = hashlib.sha1(f"{source.resolve()}:{st.st_size}:{st.st_mtime_ns}".encode()).hexdigest()[:10]
        return self.folder / self.tag / scene / f"{k}_{ident}.npz"

    def load(self, scene: str, k: int, source: Path):
        p = self._path(scene, k, source)
        if p is not None and p.exists():
            with np.load(p) as data:
                arrays = {name: data[name] for name in data.files}
            seconds = float(arrays.pop("__seconds"))
            return arrays, seconds
        return None

    def save(self, scene: str, k: int, source: Path, arrays: dict, seconds: float) -> None:
        p = self._path(scene, k, source)
        if p is None:
            return
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(".tmp.npz")
        np.savez(tmp, __seconds=np.float64(seconds), **arrays)
        tmp.replace(p)


def benchmark_cache(folder: Path | None, method: RegistrationMethod, bench: RegistrationBenchmark,
                    seed: int) -> FeatureCache:
    """The feature cache :func:`run_benchmark` reads and writes for ``bench`` at ``seed``."""
    return FeatureCache(folder, method, {"rotation_seed": bench.rotation_seed, "seed": seed})


class _SceneFeatures:
    """Features of one scene's fragments, computed (or read from the cache) up front.

    With a cache folder, at most ``memory_budget_bytes`` of them stay in memory (least recently
    used first out) and the rest are re-read from the cache on demand: a large scene's group
    features (N x 60 x n0 per fragment) would not all fit in a few GB. Without a cache all stay.
    """

    def __init__(self, bench: RegistrationBenchmark, scene: BenchmarkScene, ids: list[int],
                 method: RegistrationMethod, cache: FeatureCache, seed: int, progress: bool,
                 memory_budget_bytes: int, run: Runner):
        self.scene, self.cache, self.budget = scene, cache, memory_budget_bytes
        self._held: OrderedDict[int, dict] = OrderedDict()
        seconds: dict[int, float] = {}
        misses = []
        for k in ids:
            hit = cache.load(scene.name, k, scene.fragment_path(k))
            if hit is None:
                misses.append(k)
            else:
                self._hold(k, hit[0])
                seconds[k] = hit[1]
        bar = tqdm(total=len(ids), initial=len(ids) - len(misses), desc=f"{scene.name[:28]:28s} features",
                   unit=" fragments", disable=not progress, leave=False)
        step = max(2, 2 * run.workers) if run.parallel else 1  # bounds what is in flight at once
        for s in range(0, len(misses), step):
            chunk = misses[s:s + step]
            jobs = [(method, bench.load_fragment(scene, k), _pair_seed(seed, scene.name, k, 1 << 30))
                    for k in chunk]
            for k, (arrays, dt) in zip(chunk, run.map(_extract_task, jobs)):
                cache.save(scene.name, k, scene.fragment_path(k), arrays, dt)
                self._hold(k, arrays)
                seconds[k] = dt
            bar.update(len(chunk))
        bar.close()
        self.seconds = [seconds[k] for k in ids]

    def _hold(self, k: int, arrays: dict) -> None:
        self._held[k] = arrays
        self._held.move_to_end(k)
        if self.cache.folder is None:
            return
        while len(self._held) > 1 and sum(
                a.nbytes for f in self._held.values() for a in f.values()) > self.budget:
            self._held.popitem(last=False)

    def __getitem__(self, k: int) -> dict:
        if k in self._held:
            self._held.move_to_end(k)
            return self._held[k]
        arrays, _ = self.cache.load(self.scene.name, k, self.scene.fragment_path(k))
        self._hold(k, arrays)
        return arrays


SAMPLE_STREAM = (1 << 30) + 1  # the seed stream of the keypoint subsets (features use 1 << 30)
PairHook = Callable[[dict, dict, PairOutcome, NDArray], dict]


def _subsample(features: dict, k: int, seed: int) -> dict:
    """A seeded random subset of ``k`` keypoints (all when there are fewer): every per-keypoint
    array (first axis as long as 'keypoints'; not the fragment's 'cloud') is cut alike, the
    others are kept."""
    n = len(features["keypoints"])
    if n <= k:
        return features
    pick = np.sort(np.random.default_rng(seed).choice(n, size=k, replace=False))
    return {name: (a[pick] if name not in ("timing", "cloud") and a.ndim and len(a) == n else a)
            for name, a in features.items()}


def _extract_task(method: RegistrationMethod, points: NDArray, seed: int) -> tuple[dict, float]:
    """One fragment's features and the seconds they took (a task of :class:`yoho.parallel.Runner`)."""
    t0 = time.perf_counter()
    arrays = method.extract(points, seed=seed)
    return arrays, time.perf_counter() - t0


def _register_task(method: RegistrationMethod, source: dict, target: dict, sample: tuple | None,
                   seed: int) -> tuple[PairOutcome, float]:
    """One pair's outcome and the seconds it took; ``source``/``target`` may name spilled arrays
    (:func:`yoho.parallel.open_spilled`), ``sample`` = (k, source seed, target seed) subsamples."""
    source, target = open_spilled(source), open_spilled(target)
    if sample:
        source, target = _subsample(source, sample[0], sample[1]), _subsample(target, sample[0], sample[2])
    t0 = time.perf_counter()
    outcome = method.register(source, target, seed=seed)
    return outcome, time.perf_counter() - t0


def _mean(values) -> float:
    """Mean of the finite values (NaN when there are none), without numpy's empty-slice warning."""
    arr = np.asarray([v for v in values if v is not None], dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if len(arr) else float("nan")


def _summary(ir: list[float], success: list[bool], rre: list[float], rte: list[float]) -> dict:
    return {
        "n_pairs": len(ir),
        "n_rr_pairs": len(success),
        "FMR": feature_match_recall(np.array(ir)),
        "IR": _mean(ir),
        "RR": _mean(success),
        "RRE_deg": _mean(rre),
        "RTE_m": _mean(rte),
    }


def _confidence(outcome: PairOutcome, evidence: dict, fitness: float, rmse: float | None,
                voxel_size: float) -> dict:
    """The pair's calibrated confidence (as ``register`` reports it) and the evidence behind it."""
    ev = Evidence(outcome.num_inliers, len(outcome.correspondences), fitness, rmse, **evidence)
    verdict = assess(ev, voxel_size, matching=outcome.info.get("matching", "mutual"),
                     second=outcome.info.get("second", False))
    return {"confidence": verdict.confidence, "confident": verdict.confident, "evidence": ev.to_dict()}


def _pose_scores(T_est: np.ndarray, T_gt: np.ndarray, info, pair) -> dict:
    """The estimate (4 x 4, as a list), its RRE / RTE and, for pairs that count for RR, its RMSE
    and success."""
    rre, rte = rre_rte(T_est, T_gt)
    out = {"RRE_deg": rre, "RTE_m": rte, "T_target_source": np.asarray(T_est).round(9).tolist()}
    if counts_for_registration_recall(pair.i, pair.j) and info is not None:
        if not information_is_scorable(info):
            out["unscorable"] = True  # left out of RR, counted, and warned about
            return out
        rmse_sq = transformation_rmse_sq(T_est, T_gt, info)
        out.update(rmse=float(np.sqrt(max(rmse_sq, 0.0))), success=bool(rmse_sq <= RMSE_THRESHOLD_M ** 2))
    return out


def score_records(records: list[dict], scene_names: list[str]) -> dict:
    """{"mean", "pooled", "scenes"} from per-pair records (RRE/RTE over successful pairs)."""
    def summary(rows):
        ok = [r for r in rows if r.get("success")]
        return {**_summary([r["IR"] for r in rows], [r["success"] for r in rows if "success" in r],
                           [r["RRE_deg"] for r in ok], [r["RTE_m"] for r in ok]),
                "n_unscorable": sum(bool(r.get("unscorable")) for r in rows)}

    per_scene = {name: summary([r for r in records if r["scene"] == name]) for name in scene_names}
    keys = ("FMR", "IR", "RR", "RRE_deg", "RTE_m")
    return {"mean": {k: _mean([s[k] for s in per_scene.values()]) for k in keys},
            "pooled": summary(records), "scenes": per_scene}


def run_benchmark(data_root: str | Path, benchmark: str, method: RegistrationMethod, *,
                  max_pairs: int | None = None, rotated: bool = False, seed: int = 0,
                  cache_dir: Path | None = DEFAULT_CACHE, scenes: list[str] | None = None,
                  progress: bool = True, feature_memory_mb: float = 1500.0, refine: str = "none",
                  icp_voxel: float = 0.025, sample_keypoints: int | None = None,
                  pair_hook: PairHook | None = None, workers: int = 1,
                  scheduler: str | None = None) -> dict:
    """Run ``method`` on every scene of ``benchmark`` found under ``data_root``.

    Args:
        max_pairs: keep only the first K GT pairs of each scene (None: all).
        rotated: apply a seeded random rotation to every fragment (the "Rotated" variant).
        seed: seeds the rotations and every pair's RANSAC.
        cache_dir: feature cache folder, or None for no cache (the features then spill to a
            temporary folder, deleted at the end, under the same memory budget).
        scenes: restrict to these scene names (default: every scene found).
        feature_memory_mb: with a cache, hold at most this much of a scene's features in
            memory and re-read the rest from the cache when a pair needs them.
        refine: "none" (the paper's protocol) or "icp": refine every estimate with
            :func:`yoho.icp.refine_icp` on the fragments voxelised at ``icp_voxel`` (the same
            for every method, so comparisons stay fair). Its time is reported separately, and
            the scores of the unrefined estimates of the same run go under "unrefined".
        sample_keypoints: register on a seeded random subset of this many of each fragment's
            keypoints (the paper's "#Samples"; None: all of them), drawn from the same features.
        pair_hook: called as ``hook(source, target, outcome, T_gt)`` after every pair; the dict
            it returns is added to the pair's record (e.g. per-hypothesis statistics).
        workers, scheduler: extract features and register pairs on ``workers`` local processes
            or on the Dask cluster at ``scheduler`` (:mod:`yoho.parallel`). Every task runs BLAS
            on one thread, so the results equal the sequential run's bit for bit; per-fragment
            and per-pair times are each task's own, ``timing.wall_s`` is the whole run's.
    Returns:
        The results dictionary (see the README for its schema). Fractions lie in [0, 1].
    """
    check_refine(refine)
    bench = load_benchmark(data_root, benchmark, rotation_seed=seed if rotated else None)
    chosen = [s for s in bench.scenes if scenes is None or s.name in scenes]
    # Without a cache the features still spill to a temporary folder, so that at most
    # feature_memory_mb of them stay in memory (a scene's group features can pass 4 GB).
    spill_dir = tempfile.TemporaryDirectory(prefix="yoho-features-") if cache_dir is None else None
    cache = benchmark_cache(Path(spill_dir.name) if spill_dir else cache_dir, method, bench, seed)
    pairs_out: list[dict] = []
    feature_seconds: list[float] = []
    pair_seconds: list[float] = []
    icp_seconds: list[float] = []
    t_start = time.perf_counter()
    with runner(workers, scheduler) as run:
        for scene in chosen:
            pairs = scene.pairs[:max_pairs] if max_pairs else scene.pairs
            ids = sorted({p.i for p in pairs} | {p.j for p in pairs})
            feats = _SceneFeatures(bench, scene, ids, method, cache, seed, progress,
                                   int(feature_memory_mb * 1e6), run)
            feature_seconds += feats.seconds
            with tempfile.TemporaryDirectory(prefix="yoho-bench-") as spill:
                outcomes = _register_pairs(run, method, scene, pairs, feats, ids, Path(spill), seed,
                                           sample_keypoints, progress)
                icp_clouds: dict[int, IcpCloud] = {}
                for pair, (outcome, dt) in zip(pairs, outcomes):
                    pair_seconds.append(dt)
                    T_gt, info = bench.pair_ground_truth(pair)
                    src, tgt = feats[pair.j], feats[pair.i]
                    if sample_keypoints:
                        src = _subsample(src, sample_keypoints, _pair_seed(seed, scene.name, pair.j, SAMPLE_STREAM))
                        tgt = _subsample(tgt, sample_keypoints, _pair_seed(seed, scene.name, pair.i, SAMPLE_STREAM))
                    corr = outcome.correspondences
                    ir = inlier_ratio(src["keypoints"][corr[:, 0]], tgt["keypoints"][corr[:, 1]], T_gt)
                    record = {"scene": scene.name, "i": pair.i, "j": pair.j, "IR": ir,
                              "n_correspondences": int(len(corr)), "n_inliers": outcome.num_inliers,
                              **_pose_scores(outcome.T_target_source, T_gt, info, pair)}
                    if pair_hook is not None:
                        record.update(pair_hook(src, tgt, outcome, T_gt))
                    evidence = outcome.info.get("evidence")
                    if refine == "icp" or evidence is not None:
                        for k in (pair.i, pair.j):  # prepared once per fragment, outside the timing
                            if k not in icp_clouds:
                                icp_clouds[k] = prepare_icp_cloud(bench.load_fragment(scene, k), icp_voxel)
                    if evidence is not None and refine != "icp":  # the confidence as register gives it
                        geometry = alignment_evidence(icp_clouds[pair.j], icp_clouds[pair.i], outcome.T_target_source,
                                                      None, np.zeros(3), np.zeros(3))
                        record.update(_confidence(outcome, {**evidence, **geometry}, *alignment_fitness(
                            icp_clouds[pair.j], icp_clouds[pair.i], outcome.T_target_source), icp_voxel))
                    if refine == "icp":
                        t0 = time.perf_counter()
                        icp = one_thread(refine_icp, icp_clouds[pair.j], icp_clouds[pair.i], outcome.T_target_source)
                        icp_seconds.append(time.perf_counter() - t0)
                        # The record scores the refined estimate; the RANSAC one stays beside it.
                        record = {**record, "unrefined": _pose_scores(outcome.T_target_source, T_gt, info, pair),
                                  **_pose_scores(icp.T_target_source, T_gt, info, pair),
                                  "icp_fitness": icp.fitness, "icp_rmse": icp.rmse}
                        if evidence is not None:
                            geometry = alignment_evidence(icp_clouds[pair.j], icp_clouds[pair.i], icp.T_target_source,
                                                          outcome.T_target_source, np.zeros(3), np.zeros(3))
                            record.update(_confidence(outcome, {**evidence, **geometry}, icp.fitness, icp.rmse,
                                                      icp_voxel))
                    pairs_out.append(record)
    if spill_dir is not None:
        spill_dir.cleanup()
    scored = score_records(pairs_out, [s.name for s in chosen])
    unscorable = [f"{r['scene']} {r['i']}-{r['j']}" for r in pairs_out if r.get("unscorable")]
    if unscorable:
        warnings.warn(f"{bench.name}: {len(unscorable)} pair(s) with a ground-truth information block that cannot "
                      f"be scored (e.g. all zeros): {', '.join(unscorable)}; left out of RR and counted as "
                      "n_unscorable_pairs")
    if refine == "icp":
        unrefined = [{**p, **p["unrefined"]} for p in pairs_out]
        scored["unrefined"] = score_records(unrefined, [s.name for s in chosen])
    return {
        "benchmark": bench.name,
        "method": method.name,
        "n_unscorable_pairs": len(unscorable),
        **scored,
        "timing": {
            "feature_s_per_fragment_median": median(feature_seconds) if feature_seconds else None,
            "registration_s_per_pair_median": median(pair_seconds) if pair_seconds else None,
            "registration_s_per_pair_mean": float(np.mean(pair_seconds)) if pair_seconds else None,
            "icp_s_per_pair_median": median(icp_seconds) if icp_seconds else None,
            "icp_s_per_pair_mean": float(np.mean(icp_seconds)) if icp_seconds else None,
            "feature_s_total": float(np.sum(feature_seconds)),
            "registration_s_total": float(np.sum(pair_seconds)),
            "icp_s_total": float(np.sum(icp_seconds)),
            "n_fragments": len(feature_seconds),
            "wall_s": time.perf_counter() - t_start,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        },
        "config": {**method.config(), "data_root": str(data_root), "rotated": rotated,
                   "workers": workers, "scheduler": scheduler,
                   "seed": seed, "max_pairs": max_pairs, "refine": refine,
                   "sample_keypoints": sample_keypoints,
                   "icp_voxel": icp_voxel if refine == "icp" else None},
        "version": __version__,
        "pairs": pairs_out,
    }


def _register_pairs(run: Runner, method: RegistrationMethod, scene: BenchmarkScene, pairs: list,
                    feats: _SceneFeatures, ids: list[int], spill: Path, seed: int,
                    sample_keypoints: int | None, progress: bool) -> list[tuple[PairOutcome, float]]:
    """Every pair's (outcome, seconds), run by ``run``. Local processes read the fragments'
    group features from memory-mapped files under ``spill``; a Dask cluster is sent them."""
    if run.parallel:
        handles = {}
        for k in ids:
            arrays = feats[k]
            handles[k] = (run.share({n: np.asarray(a) for n, a in arrays.items()}) if run.scheduler
                          else spill_arrays(arrays, spill / str(k), by_path=True))
    else:
        handles = None
    out = []
    bar = tqdm(total=len(pairs), desc=f"{scene.name[:28]:28s} pairs", unit=" pairs",
               disable=not progress, leave=False)
    step = max(4, 4 * run.workers) if run.parallel else 1
    for s in range(0, len(pairs), step):
        jobs = []
        for pair in pairs[s:s + step]:
            src, tgt = (handles[pair.j], handles[pair.i]) if handles else (feats[pair.j], feats[pair.i])
            sample = ((sample_keypoints, _pair_seed(seed, scene.name, pair.j, SAMPLE_STREAM),
                       _pair_seed(seed, scene.name, pair.i, SAMPLE_STREAM)) if sample_keypoints else None)
            jobs.append((method, src, tgt, sample, _pair_seed(seed, scene.name, pair.i, pair.j)))
        out += run.map(_register_task, jobs)
        bar.update(len(jobs))
    bar.close()
    return out


def format_table(results: dict) -> str:
    """A plain-text table: one row per scene, then the mean and the pooled rows."""
    head = f"{'scene':52s} {'pairs':>5s} {'FMR':>6s} {'IR':>6s} {'RR':>6s} {'RRE°':>6s} {'RTE m':>6s}"
    lines = [f"{results['method']} on {results['benchmark']}"
             + (" (rotated)" if results["config"].get("rotated") else "")
             + (" (refine icp)" if results["config"].get("refine") == "icp" else ""), head, "-" * len(head)]

    def row(name, s, n):
        return (f"{name:52s} {n:>5} {s['FMR']:6.3f} {s['IR']:6.3f} {s['RR']:6.3f} "
                f"{s['RRE_deg']:6.2f} {s['RTE_m']:6.3f}")

    for name, s in results["scenes"].items():
        lines.append(row(name[:52], s, s["n_pairs"]))
    lines.append("-" * len(head))
    lines.append(row("mean over scenes", results["mean"], ""))
    lines.append(row("pooled over pairs", results["pooled"], results["pooled"]["n_pairs"]))
    t = results["timing"]
    lines.append(f"features {t['feature_s_per_fragment_median']:.3f} s/fragment (median), "
                 f"registration {t['registration_s_per_pair_median']:.3f} s/pair (median), "
                 + (f"ICP {t['icp_s_per_pair_median']:.3f} s/pair (median), "
                    if t.get("icp_s_per_pair_median") is not None else "")
                 + f"peak RSS {t['peak_rss_mb']:.0f} MB")
    return "\n".join(lines)
