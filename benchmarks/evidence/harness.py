"""What every section of the evidence suite shares: the folds, the memoised harness runs, the rows.

A :class:`Suite` runs ``yoho.benchmark.run_benchmark`` over the folds once per setting (method,
iterations, benchmark, variant, seed, refinement, keypoint sample) and keeps every result, so
the sections that read the same run (the main table, the runtime, the iterations, the failures)
cost it once.
"""

from __future__ import annotations

import ast
import resource
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from yoho.benchmark import run_benchmark, score_records
from yoho.datasets import load_benchmark
from yoho.errors import InputError
from yoho.methods import make_method
from yoho.metrics import first_correct_hypothesis
from yoho.nn import YohoNetworks
from yoho.pipeline import coarse_rotations, one_shot_rotations
from yoho.ransac import (
    coarse_verified_hypotheses,
    one_shot_hypotheses,
    triplet_hypotheses,
)

ROOT = Path(__file__).resolve().parents[1]
"""The benchmarks folder."""
BENCHMARKS = ["3DMatch", "3DLoMatch"]
MAIN_ROWS: list[tuple[str, int | None]] = [
    ("fpfh-ransac", 50_000), ("kiss-matcher", None), ("yoho-ransac", 50_000), ("yoho-c", 100), ("yoho-c", 1000),
    ("yoho-o", 100), ("yoho-o", 1000)]
"""(method, iterations) of the main table; None: the method has no iteration budget."""
REFINE_ROWS = [("fpfh-ransac", 50_000), ("yoho-c", 1000), ("yoho-o", 1000)]
"""Main-table rows run with ``--refine icp`` (their unrefined estimate is scored as well)."""
ITERATION_ROWS = [("fpfh-ransac", 50_000), ("yoho-ransac", 50_000), ("yoho-c", 1000), ("yoho-o", 1000)]
"""Rows whose hypotheses the iteration hook counts (and the keypoint table samples)."""
LABELS = {"yoho-ransac": "yoho descriptor + ransac"}
MAX_HYPOTHESES = 50_000


def row_label(name: str, iters: int | None) -> str:
    """A table row's name: "yoho-o 1k", "yoho descriptor + ransac 50k", "kiss-matcher"."""
    label = LABELS.get(name, name)
    if iters is None:
        return label
    return f"{label} {iters // 1000}k" if iters >= 1000 else f"{label} {iters}"


def fmt(v, digits: int = 3) -> str:
    """A table cell: "-" for a missing or non-finite value."""
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{digits}f}"


@dataclass(frozen=True)
class Fold:
    """Weights and the scenes they are scored on (None: every scene found)."""

    weights: str
    scene: str | None

    @property
    def held_out(self) -> bool:
        return self.scene is not None


def held_out_scene(weights: str) -> str | None:
    """The ``val_scene`` of the training that made ``weights`` (None when none was held out)."""
    raw = YohoNetworks.load(weights).config.get("train_config", "")
    try:
        cfg = ast.literal_eval(raw) if isinstance(raw, str) else dict(raw)
    except (ValueError, SyntaxError):
        return None
    return cfg.get("val_scene") if isinstance(cfg, dict) else None


def make_folds(weights: list[str], scenes: list[str]) -> list[Fold]:
    folds = []
    for w in weights:
        scene = held_out_scene(w)
        folds.append(Fold(w, scene if scene in scenes else None))
    return folds


def find_registration_root(data: Path) -> Path:
    """The 3DMatch-layout folder under ``data`` (``data`` itself, or the first child that loads)."""
    for candidate in [data] + (sorted(p for p in data.iterdir() if p.is_dir()) if data.is_dir() else []):
        try:
            load_benchmark(candidate, "3DMatch")
            return candidate
        except InputError:
            continue
    raise InputError(f"{data}: no 3DMatch-layout benchmark found")


def view(record: dict, refine: str) -> dict:
    """A pair record as scored without ICP ("none") or with it (the record itself)."""
    return {**record, **record["unrefined"]} if refine == "none" and "unrefined" in record else record


class Suite:
    """Runs the harness over the folds once per setting and keeps every result for the sections."""

    def __init__(self, args, folds: list[Fold], reg_root: Path, data: Path, figures: Path):
        self.args, self.folds, self.reg_root = args, folds, reg_root
        self.data, self.figures = data, figures
        self.runs: dict[tuple, dict] = {}
        self.log_lines: list[str] = []

    def log(self, msg: str) -> None:
        line = f"[{time.strftime('%H:%M:%S')}] {msg}"
        print(line, flush=True)
        self.log_lines.append(line)

    def run(self, name: str, iters: int, bench: str, variant: str, seed: int, *, refine: str = "none",
            sample: int | None = None, hook: bool = False, folds: list[Fold] | None = None,
            method_factory=None, tag: str | None = None) -> dict:
        """The harness result of one method and setting over the folds (memoised): pair records
        (tagged with their fold's weights and whether those held the scene out) and timings."""
        key = (tag or name, iters, bench, variant, seed, refine, sample, hook)
        if key in self.runs:
            return self.runs[key]
        records, timing = [], {"feature_s_total": 0.0, "registration_s_total": 0.0, "icp_s_total": 0.0,
                               "n_fragments": 0, "n_pairs": 0}
        t0 = time.perf_counter()
        for fold in folds or self.folds:
            if method_factory is not None:
                method = method_factory(fold)
            else:
                method = make_method(name, iters=iters, weights=fold.weights)
            res = run_benchmark(self.reg_root, bench, method, rotated=variant == "rotated", seed=seed,
                                scenes=[fold.scene] if fold.scene else None,
                                max_pairs=self.args.max_pairs, cache_dir=Path(self.args.cache_dir),
                                progress=False, refine=refine, sample_keypoints=sample,
                                pair_hook=iteration_hook(name, method) if hook else None,
                                workers=self.args.workers)
            for r in res["pairs"]:
                records.append({**r, "weights": fold.weights, "held_out": fold.held_out})
            for k in ("feature_s_total", "registration_s_total", "icp_s_total", "n_fragments"):
                timing[k] += res["timing"][k]
            timing["n_pairs"] += len(res["pairs"])
            config = res["config"]
        timing["peak_rss_mb"] = peak_rss_mb(self.args.workers)
        out = {"records": records, "timing": timing, "config": config, "wall_s": time.perf_counter() - t0}
        self.runs[key] = out
        s = self.scores(out)
        self.log(f"{tag or name} {iters} {bench} {variant} seed {seed} refine {refine}"
                 + (f" sample {sample}" if sample else "")
                 + f": FMR {s['FMR']:.3f} IR {s['IR']:.3f} RR {s['RR']:.3f} ({out['wall_s']:.0f} s)")
        return out

    @staticmethod
    def scores(run: dict, refine: str = "none") -> dict:
        """FMR / IR / RR as the mean over scenes of the run's records (seen with ``refine``)."""
        records = [view(r, refine) for r in run["records"]]
        scenes = sorted({r["scene"] for r in records})
        return score_records(records, scenes)["mean"]


def peak_rss_mb(workers: int) -> float:
    """An upper bound on the memory in use so far (MB): the suite process's peak plus ``workers``
    times the largest worker process's peak (workers of finished runs count once they end)."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss if workers > 1 else 0
    return (own + workers * child) / 1024.0


def iteration_hook(name: str, method):
    """A harness pair hook recording how many of the method's hypotheses (drawn as its
    estimator draws them, up to MAX_HYPOTHESES) come before the first correct one."""
    def hook(src, tgt, outcome, T_gt) -> dict:
        corr = outcome.correspondences
        p, q = src["keypoints"][corr[:, 0]], tgt["keypoints"][corr[:, 1]]
        if name in ("fpfh-ransac", "ransac"):
            rot, trans = triplet_hypotheses(p, q, MAX_HYPOTHESES, seed=0)
        elif name == "yoho-c":
            coarse = coarse_rotations(src, tgt, corr) if len(corr) else np.zeros(0, np.int64)
            rot, trans = (coarse_verified_hypotheses(p, q, coarse, MAX_HYPOTHESES, seed=0) if len(corr) >= 3
                          else (np.zeros((0, 3, 3)), np.zeros((0, 3))))
        else:  # yoho-o: one hypothesis per correspondence, taken in a random order
            networks = method.extractor.networks
            rot, trans = one_shot_hypotheses(p, q, lambda pick: one_shot_rotations(networks, src, tgt, corr[pick]),
                                             MAX_HYPOTHESES, seed=0)
            order = np.random.default_rng(0).permutation(len(rot))
            rot, trans = rot[order], trans[order]
        return {"first_correct": first_correct_hypothesis(rot, trans, T_gt) if len(rot) else None,
                "hypotheses": int(len(rot))}
    return hook


def main_run(suite: Suite, name: str, iters: int, bench: str, seed: int | None = None) -> dict:
    """The origin run of the main table (refined where the main table refines it)."""
    seed = suite.args.seeds[0] if seed is None else seed
    refine = "icp" if (name, iters) in REFINE_ROWS else "none"
    return suite.run(name, iters, bench, "origin", seed, refine=refine,
                     hook=(name, iters) in ITERATION_ROWS and seed == suite.args.seeds[0])
