"""The four-fold yardstick: a training recipe scored with each development scene held out once.

For a recipe (``TrainConfig`` overrides, named in ``benchmarks/recipes.json`` or given with
``--set``) it trains one model per development scene with that scene held out, or reuses the
fold models already stored under a hash of the resolved recipe, and scores each on its held-out
scene: every pair of both benchmarks, yoho-o at 1000 iterations, keypoints and RANSAC seeded per
seed, ``--refine none`` and ``icp`` from the same RANSAC outcomes. It reports per fold, pooled
over pairs and as the mean over folds:

* FMR and IR over all pairs (mean over seeds);
* RR over the seeds, without and with ICP;
* the median count of correct mutual matches per RR pair;
* the held-out against training-pair validation of every fold model (the gap);
* the paired difference from the baseline recipe (default: the shipped one), pair by pair and
  averaged over seeds, with a bootstrap 95 % interval that resamples pairs within each fold;
* the same intervals widened by the spread between two trainings of one recipe, which the pairs
  do not see (each fold model is one training): measured on the stored fold models of the
  recipes in ``recipes.json`` that differ by their training seed alone (more-pairs and
  more-pairs-seed1, ...), and combined in quadrature (:func:`widen`). The verdict is read from
  these where such twins are stored.

    python benchmarks/folds.py --data ../shared/data --recipe 128x3 --workers 2

Fold models go to ``benchmarks/weights/folds/HASH/SCENE.npz``, per-pair records (one gzipped
JSON line a pair, as ``screens/compare.py --pairs-out`` writes them) to
``benchmarks/results/folds/HASH/SCENE.seedS.jsonl.gz``; both are reused whenever the recipe, the
weights and the seed match, so a recipe costs its four trainings and evaluations once. A fold
training longer than a session runs in parts: ``--time-limit MINUTES`` stops it after an epoch,
its state beside the fold model (``SCENE.resume.pt``), and the same command continues it.

An estimator change (RANSAC, matching; no training) is scored on the same fold models: their
records go to another ``--records-dir`` and the baseline's are read, as stored, from
``--baseline-records-dir``:

    python benchmarks/folds.py --data ../shared/data --recipe triplet-loss-lr5e-4 --workers 2 \
        --records-dir benchmarks/results/folds/estimator-CHANGE --baseline-records-dir benchmarks/results/folds

A second network trained another way is scored beside the same first network, against the
second network it would replace (``--baseline-second-recipe``):

    python benchmarks/folds.py --data ../shared/data --recipe triplet-loss-lr5e-4 --screen --workers 2 \
        --second-recipe two-scale-triplet-lr5e-4-embedder-4-epochs --baseline-second-recipe two-scale-triplet-lr5e-4
"""

from __future__ import annotations

import argparse
import dataclasses
import gzip
import hashlib
import json
import os
import sys
import time
from pathlib import Path
from statistics import median

import numpy as np

from common import write_report
from yoho.benchmark import DEFAULT_CACHE, run_benchmark
from yoho.datasets import BENCHMARKS, load_benchmark
from yoho.errors import InputError
from yoho.matching import MATCHINGS
from yoho.io import make_folder
from yoho.metrics import FMR_INLIER_RATIO, paired_bootstrap
from yoho.train.sources import GENERATED_KINDS

ROOT = Path(__file__).resolve().parent
RECIPES = ROOT / "recipes.json"
SHIPPED = "triplet-loss-lr5e-4"  # the recipe in RECIPES that made src/yoho/weights/yoho_pn.npz (TRAINING.md)
WEIGHTS_DIR = ROOT / "weights" / "folds"
RECORDS_DIR = ROOT / "results" / "folds"
RUN_FIELDS = ("data_root", "out", "val_scene")  # what a fold run sets, not the recipe
FIGURES = ("RR", "RR_icp", "FMR", "IR")  # the paired figures, per pair


# ----------------------------------------------------------------------------- recipes

GENERATED_PREFIX = "scenes:"  # a recipe's generated scenes, by their make-scenes dataset tag


INIT_PREFIX = "sha1:"  # a recipe's start checkpoint, by the sha1 of its file


def init_file(path: str) -> Path:
    """A recipe's start checkpoint: relative paths are relative to the repository."""
    return Path(path) if Path(path).is_absolute() else ROOT.parent / path


def resolve_recipe(overrides: dict, generated_tag: str | None = None, init_sha1: str | None = None) -> dict:
    """The full training recipe: ``TrainConfig`` with ``overrides``, less the per-run fields
    (data, output, held-out scene), as JSON-ready values. A make-scenes folder (``generated``)
    is named by what it holds, ``scenes:TAG`` (:func:`yoho.train.generate.dataset_tag`, or
    ``generated_tag`` when given: the one a trained model recorded), not by its path; a start
    checkpoint (``init``) likewise, ``sha1:HASH`` of its file (or ``init_sha1``, the one a
    trained model recorded). Raises ValueError / TypeError / InputError for a bad override, or
    a missing checkpoint, before any work."""
    from yoho.train.trainer import TrainConfig, file_sha1

    cfg = TrainConfig(data_root="", out="", **overrides)
    recipe = json.loads(json.dumps({k: v for k, v in dataclasses.asdict(cfg).items() if k not in RUN_FIELDS}))
    if recipe["generated"] and not recipe["generated"].startswith(GENERATED_PREFIX):
        from yoho.train.generate import dataset_tag

        recipe["generated"] = GENERATED_PREFIX + (generated_tag or dataset_tag(recipe["generated"]))
    if recipe["init"] and not recipe["init"].startswith(INIT_PREFIX):
        if init_sha1 is None and not init_file(recipe["init"]).is_file():
            raise InputError(f"init checkpoint {recipe['init']} not found")
        recipe["init"] = INIT_PREFIX + (init_sha1 or file_sha1(init_file(recipe["init"])))
    return recipe


def locate_generated(overrides: dict, folder: str | None) -> dict:
    """The overrides a training takes: a recipe's ``generated: "scenes:TAG"`` replaced by
    ``folder`` (``--generated``), which must hold those scenes. InputError, before any work,
    when it is missing or holds other scenes."""
    wanted = overrides.get("generated", "")
    if not wanted.startswith(GENERATED_PREFIX):
        return overrides
    from yoho.train.generate import dataset_tag

    if not folder:
        raise InputError(f"this recipe trains on generated scenes {wanted}: give their folder with --generated DIR "
                         "(yoho make-scenes makes it)")
    found = dataset_tag(folder)
    if GENERATED_PREFIX + found != wanted:
        raise InputError(f"--generated {folder}: holds scenes {GENERATED_PREFIX}{found}, not the recipe's {wanted} "
                         "(other make-scenes settings, seed or counts)")
    return {**overrides, "generated": str(Path(folder).expanduser())}


# Training options that do nothing at these values (their defaults). A recipe's hash leaves
# them out while they are off, so that adding such an option to TrainConfig does not rename
# every stored recipe; tests/test_folds.py checks these are the defaults, and that the
# committed fold models still sit under their recipes' hashes (which a new option missing here
# would break).
INERT = {"keypoint_jitter": 0.0, "batch_pairs": 0, "negative_radius": 0.0, "max_icp_shift": 0.0,
         "generated": "", "generated_pairs_per_scene": 0, "generated_kinds": list(GENERATED_KINDS),
         "use_match": True, "init": "", "descriptor_loss": "paper"}


def recipe_hash(recipe: dict) -> str:
    """12 hex digits naming a resolved recipe (equal recipes, equal hashes; options at their
    inert value do not count)."""
    key = {k: v for k, v in recipe.items() if not (k in INERT and v == INERT[k])}
    return hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]


def stored_recipe(weights: Path) -> dict:
    """The resolved recipe that trained ``weights`` (from the train_config the weights carry),
    fields the trainer has gained since filled with today's defaults."""
    with np.load(weights) as data:
        config = json.loads(str(data["config"]))
    train_config = {k: v for k, v in config["train_config"].items() if k not in RUN_FIELDS}
    if train_config.get("init") and not config.get("init_sha1"):
        raise InputError(f"{weights}: trained from a checkpoint without recording its sha1")
    if train_config.get("generated") and not config.get("generated_tag"):
        raise InputError(f"{weights}: trained on generated scenes without recording their tag")
    return resolve_recipe(train_config, config.get("generated_tag"), config.get("init_sha1"))


def write_recipe_card(folder: Path, name: str, recipe: dict) -> None:
    """``folder/recipe.json`` (name, about, resolved recipe) beside a recipe's fold models, so
    that a folder named by a hash says what it holds; written once."""
    card = folder / "recipe.json"
    if card.exists():
        return
    folder.mkdir(parents=True, exist_ok=True)
    about = load_recipes().get(name, {}).get("about", "")
    card.write_text(json.dumps({"name": name, "about": about, "recipe": recipe}, indent=1) + "\n")


def load_recipes(path: Path = RECIPES) -> dict[str, dict]:
    """{name: {"about": str, "set": overrides}} from the recipes file."""
    return json.loads(path.read_text())


# ----------------------------------------------------------------------------- folds

def fold_scenes(benchmark_root: str | Path) -> list[str]:
    """The development scenes found under a 3DMatch-layout root (each is one fold)."""
    return [s.name for s in load_benchmark(benchmark_root, "3DMatch").scenes]


def fold_weights(recipe: dict, scene: str, folder: Path = WEIGHTS_DIR) -> Path:
    return folder / recipe_hash(recipe) / f"{scene}.npz"


class FoldStopped(Exception):
    """A fold's training stopped at its time limit; its state lies beside the fold model."""


def train_fold(recipe: dict, overrides: dict, scene: str, data_root: str, folder: Path, log,
               allow_training: bool = True, generated: str | None = None,
               time_limit_s: float | None = None) -> tuple[Path, float]:
    """The fold model of ``recipe`` with ``scene`` held out and the seconds its training took
    here: the stored one (0 s) when its own recipe matches, else a new training (its summary
    and log beside it; ``generated``: the folder of the recipe's generated scenes), or an
    InputError when ``allow_training`` is off.

    A training continues from the state of a stopped one beside the fold model
    (``SCENE.resume.pt``). With ``time_limit_s`` it stops after the first epoch that ends past
    that many seconds and raises :class:`FoldStopped` unless it finished."""
    from yoho.train.trainer import TrainConfig, resume_path, train

    out = fold_weights(recipe, scene, folder)
    if out.exists():
        if stored_recipe(out) != recipe:
            raise InputError(f"{out}: trained with another recipe than its folder's hash says")
        return out, 0.0
    if not allow_training:
        raise InputError(f"{out}: no stored fold model (--stored-only)")
    overrides = locate_generated(overrides, generated)
    if overrides.get("init"):  # a recipe's start checkpoint, relative to the repository, from any folder
        overrides = {**overrides, "init": str(init_file(overrides["init"]))}
    t0 = time.perf_counter()
    out.parent.mkdir(parents=True, exist_ok=True)
    cfg = TrainConfig(data_root=data_root, out=str(out), val_scene=scene, **overrides)
    log_path = out.with_suffix(".train.log")
    resuming = resume_path(out).exists()
    with open(log_path, "a" if resuming else "w") as fh:  # a continued training's log goes on
        def both(msg: str) -> None:
            log(f"  [{scene[:24]}] {msg}")
            fh.write(msg + "\n")
            fh.flush()
        result = train(cfg, both, resume=resuming, time_limit_s=time_limit_s)
    if result.get("stopped"):
        raise FoldStopped(f"{scene}: training stopped at the time limit after {time.perf_counter() - t0:.0f} s; "
                          f"the same command continues it (state in {result['resume']})")
    out.with_suffix(".train.json").write_text(json.dumps(result, indent=1) + "\n")
    return out, time.perf_counter() - t0


def _weights_sha1(path: Path) -> str:
    return hashlib.sha1(path.read_bytes()).hexdigest()


def records_path(weights: Path, scene: str, seed: int, folder: Path = RECORDS_DIR,
                 matching: str = "mutual", second: Path | None = None) -> Path:
    """Where one fold's and seed's records are kept: ``SCENE.seedS.jsonl.gz`` for mutual
    matching (the shipped one), ``SCENE.seedS.MATCHING.jsonl.gz`` for another;
    ``.second-HASH`` before the suffix when a second network (of recipe HASH) matched too."""
    tail = (("" if matching == "mutual" else f".{matching}")
            + ("" if second is None else f".second-{second.parent.name}"))
    return folder / weights.parent.name / f"{scene}.seed{seed}{tail}.jsonl.gz"


def read_records(path: Path, weights_sha1: str, matching: str = "mutual", confidence_sha1: str | None = None,
                 second_sha1: str | None = None) -> list[dict] | None:
    """The stored per-pair records of one fold and seed, or None when absent or made by other
    weights, another matching, another confidence model or another second network (its first
    line is a header naming them; no "matching" there is mutual, as every record before the
    option was; no "confidence_sha1" the shipped model; no "second_weights_sha1" none)."""
    if not path.exists():
        return None
    with gzip.open(path, "rt") as fh:
        lines = fh.read().splitlines()
    header = json.loads(lines[0])
    if (header.get("weights_sha1") != weights_sha1 or header.get("matching", "mutual") != matching
            or header.get("confidence_sha1") != confidence_sha1
            or header.get("second_weights_sha1") != second_sha1):
        return None
    return [json.loads(line) for line in lines[1:]]


def write_records(path: Path, header: dict, records: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with gzip.open(tmp, "wt") as fh:
        for row in [header, *records]:
            fh.write(json.dumps(row) + "\n")
    tmp.replace(path)


def evaluate_fold(weights: Path, scene: str, seed: int, benchmark_root: str, cache_dir: Path | None,
                  workers: int, folder: Path = RECORDS_DIR, iters: int = 1000, stored_only: bool = False,
                  matching: str = "mutual", confidence: Path | None = None, second: Path | None = None
                  ) -> tuple[list[dict], float]:
    """Every pair of both benchmarks of ``scene``, registered by yoho-o with ``weights`` and
    ``matching`` (:data:`yoho.matching.MATCHINGS`), with ``second``'s matches beside them when
    given (:class:`yoho.pipeline.YohoMethod` ``second_weights``), judged by the confidence model
    at ``confidence`` (default: the shipped one; :data:`yoho.confidence.MODEL_ENV`):
    (records, seconds; 0 when they were stored). Each record is as ``screens/compare.py --pairs-out``
    writes it: the ICP-refined scores at the top, the RANSAC ones under "unrefined"."""
    from yoho.confidence import MODEL_ENV
    from yoho.methods import make_method

    sha1 = _weights_sha1(weights)
    confidence_sha1 = _weights_sha1(confidence) if confidence is not None else None
    second_sha1 = _weights_sha1(second) if second is not None else None
    path = records_path(weights, scene, seed, folder, matching, second)
    stored = read_records(path, sha1, matching, confidence_sha1, second_sha1)
    if stored is not None:
        return stored, 0.0
    if stored_only:
        raise InputError(f"{path}: no stored records for these weights (--stored-only)")
    t0 = time.perf_counter()
    records = []
    before = os.environ.get(MODEL_ENV)
    if confidence is not None:  # the harness and its worker processes judge with it
        os.environ[MODEL_ENV] = str(confidence)
    try:
        for bench in BENCHMARKS:
            method = make_method("yoho-o", iters=iters, weights=str(weights), matching=matching,
                                 second_weights=None if second is None else str(second))
            res = run_benchmark(benchmark_root, bench, method, scenes=[scene], seed=seed, cache_dir=cache_dir,
                                progress=False, refine="icp", workers=workers)
            records += [{"method": "yoho-o", "benchmark": bench, "variant": "origin", "seed": seed, **r}
                        for r in res["pairs"]]
    finally:
        if before is None:
            os.environ.pop(MODEL_ENV, None)
        else:
            os.environ[MODEL_ENV] = before
    seconds = time.perf_counter() - t0
    write_records(path, {"weights_sha1": sha1, "weights": str(weights), "scene": scene, "seed": seed,
                         "iters": iters, "matching": matching, "seconds": seconds,
                         **({"confidence": str(confidence), "confidence_sha1": confidence_sha1} if confidence else {}),
                         **({"second_weights": str(second), "second_weights_sha1": second_sha1} if second else {})},
                  records)
    return records, seconds


# ----------------------------------------------------------------------------- figures

def per_pair(records: list[dict]) -> dict[tuple, dict]:
    """{(benchmark, scene, i, j): figures averaged over the seeds}: "IR", "FMR" (IR above the
    FMR threshold), "correct" (IR x matches) and, for the pairs RR counts, "RR" (RANSAC) and
    "RR_icp" (after ICP). Also "n_seeds"."""
    acc: dict[tuple, dict[str, list]] = {}
    for r in records:
        key = (r["benchmark"], r["scene"], r["i"], r["j"])
        row = acc.setdefault(key, {})
        row.setdefault("IR", []).append(r["IR"])
        row.setdefault("FMR", []).append(float(r["IR"] > FMR_INLIER_RATIO))
        row.setdefault("correct", []).append(r["IR"] * r["n_correspondences"])
        if "success" in r:
            row.setdefault("RR_icp", []).append(float(r["success"]))
            row.setdefault("RR", []).append(float(r["unrefined"]["success"]))
    return {key: {**{k: float(np.mean(v)) for k, v in row.items()}, "n_seeds": len(row["IR"])}
            for key, row in acc.items()}


def summarise(records: list[dict]) -> dict:
    """The figures of a set of records (one or more folds, every seed): FMR and IR over all
    pairs, RR without and with ICP over the RR pairs (mean over seeds, and per seed), and the
    median correct-match count of the RR pairs (mean over seeds)."""
    seeds = sorted({r["seed"] for r in records})
    out: dict = {"n_pairs": len({(r["benchmark"], r["scene"], r["i"], r["j"]) for r in records}) if records else 0,
                 "seeds": seeds}
    rr_pairs = [r for r in records if "success" in r]
    out["n_rr_pairs"] = len(rr_pairs) // max(1, len(seeds))
    by_seed = {s: [r for r in records if r["seed"] == s] for s in seeds}
    out["FMR"] = float(np.mean([np.mean([r["IR"] > FMR_INLIER_RATIO for r in rs]) for rs in by_seed.values()]))
    out["IR"] = float(np.mean([np.mean([r["IR"] for r in rs]) for rs in by_seed.values()]))
    rr = {s: [r for r in rs if "success" in r] for s, rs in by_seed.items()}
    out["RR_per_seed"] = [float(np.mean([r["unrefined"]["success"] for r in rs])) for rs in rr.values()]
    out["RR_icp_per_seed"] = [float(np.mean([r["success"] for r in rs])) for rs in rr.values()]
    out["RR"] = float(np.mean(out["RR_per_seed"]))
    out["RR_icp"] = float(np.mean(out["RR_icp_per_seed"]))
    out["correct_matches_median"] = float(np.mean(
        [median(r["IR"] * r["n_correspondences"] for r in rs) for rs in rr.values()]))
    return out


def _differences(base: dict[tuple, dict], cand: dict[tuple, dict], benchmarks, fig: str
                 ) -> tuple[list[tuple], np.ndarray]:
    """The pairs of ``benchmarks`` both scored with ``fig`` (sorted) and the candidate's minus
    the baseline's figure on each."""
    keys = sorted(k for k in base.keys() & cand.keys() if k[0] in benchmarks and fig in base[k])
    return keys, np.array([cand[k][fig] - base[k][fig] for k in keys])


def paired(base: dict[tuple, dict], cand: dict[tuple, dict], benchmarks, n_boot: int, seed: int,
           per_scene: bool = False) -> dict:
    """The candidate's minus the baseline's figures over the pairs both scored (per-pair means
    over seeds), for the pairs of ``benchmarks``: {figure: {"diff", "low", "high", "n"}},
    intervals resampling pairs within each scene. ``per_scene``: the mean of the scenes' mean
    differences (each scene weighs the same, as the held-out benchmark's mean over scenes)
    instead of the mean over pairs."""
    out = {}
    for fig in FIGURES:
        keys, d = _differences(base, cand, benchmarks, fig)
        mean, low, high = paired_bootstrap(d, np.array([k[1] for k in keys]), n_boot=n_boot, seed=seed,
                                           per_stratum=per_scene)
        out[fig] = {"diff": mean, "low": low, "high": high, "n": len(keys)}
    return out


def verdict(diff: dict) -> str:
    """The yardstick's rule on the paired differences pooled over both benchmarks: "better"
    when the RR interval (RANSAC, then with ICP) lies above zero, or RR ties and the FMR or IR
    interval lies above zero; "worse" when an RR interval lies below zero; else "tie"."""
    rr = [diff[f] for f in ("RR", "RR_icp")]
    if any(x["high"] < 0 for x in rr):
        return "worse"
    if any(x["low"] > 0 for x in rr) or any(diff[f]["low"] > 0 for f in ("FMR", "IR")):
        return "better"
    return "tie"


def mean_difference(base: dict[tuple, dict], cand: dict[tuple, dict], benchmarks, fig: str) -> float | None:
    """The candidate's minus the baseline's ``fig`` averaged over the pairs of ``benchmarks``
    both scored (None: no such pair)."""
    _, d = _differences(base, cand, benchmarks, fig)
    return float(d.mean()) if len(d) else None


SPREAD_SCOPES = {"3DMatch": ("3DMatch",), "3DLoMatch": ("3DLoMatch",), "both": BENCHMARKS}


def seed_twins(recipes: dict[str, dict]) -> list[tuple[str, str]]:
    """The pairs of named recipes that resolve to the same recipe but for the training seed."""
    resolved = {}
    for name in sorted(recipes):
        try:
            r = resolve_recipe(recipes[name]["set"])
        except (ValueError, TypeError, InputError):  # e.g. a start checkpoint not in this clone
            continue
        resolved[name] = (r.pop("seed"), r)
    names = sorted(resolved)
    return [(a, b) for k, a in enumerate(names) for b in names[k + 1:]
            if resolved[a][0] != resolved[b][0] and resolved[a][1] == resolved[b][1]]


def training_spread(recipes: dict[str, dict], scenes: list[str], weights_dir: Path, records_dir: Path) -> dict | None:
    """The spread between two trainings of one recipe, from what is stored: for every pair of
    seed twins (:func:`seed_twins`) and every fold of ``scenes`` where both have a fold model and
    records of evaluation seed 0, the paired difference over that fold's pairs, per figure and
    scope ("3DMatch", "3DLoMatch", "both"). ``sd``: their root mean square, the standard
    deviation of the difference between two fold models trained alike (its evaluation noise
    on those pairs included). None when no fold has such a pair."""
    samples = []
    for a, b in seed_twins(recipes):
        twins = [resolve_recipe(recipes[name]["set"]) for name in (a, b)]  # once, not per fold
        for scene in scenes:
            figures = []
            for recipe in twins:
                weights = fold_weights(recipe, scene, weights_dir)
                if not weights.exists():
                    break
                stored = read_records(records_path(weights, scene, 0, records_dir), _weights_sha1(weights))
                if stored is None:
                    break
                figures.append(per_pair(stored))
            if len(figures) < 2:
                continue
            diff = {scope: {f: mean_difference(figures[0], figures[1], benches, f) for f in FIGURES}
                    for scope, benches in SPREAD_SCOPES.items()}
            samples.append({"recipes": [a, b], "fold": scene, "diff": diff})
    if not samples:
        return None
    sd = {scope: {f: float(np.sqrt(np.mean([x["diff"][scope][f] ** 2 for x in samples
                                             if x["diff"][scope][f] is not None] or [np.nan])))
                  for f in FIGURES} for scope in SPREAD_SCOPES}
    return {"samples": samples, "sd": sd}


def widen(diffs: dict[str, dict], spread: dict, fold_pairs: dict[str, dict[str, int]]) -> dict[str, dict]:
    """The paired intervals of ``diffs`` (scope -> figure -> diff, low, high) widened by the
    training spread: each side's half-width combined in quadrature with 1.96 times the spread
    of the scope's mean, ``sd`` x sqrt(sum of the folds' squared weights), every fold's model a
    training of its own. Weights: each fold's share of the scope's pairs (``fold_pairs``: fold
    -> benchmark -> pairs), or an equal share for a "mean of scenes" scope."""
    out = {}
    for scope, diff in diffs.items():
        benches = [b for b in BENCHMARKS if scope.startswith(b)] or list(BENCHMARKS)
        base_scope = benches[0] if len(benches) == 1 else "both"
        counts = np.array([sum(p.get(b, 0) for b in benches) for p in fold_pairs.values()], dtype=np.float64)
        counts = counts[counts > 0]
        w = np.full(len(counts), 1.0 / len(counts)) if scope.endswith("mean of scenes") else counts / counts.sum()
        scale = float(np.sqrt(np.sum(w ** 2)))
        out[scope] = {}
        for f, x in diff.items():
            extra = 1.96 * spread["sd"][base_scope][f] * scale
            out[scope][f] = {**x, "low": x["diff"] - float(np.hypot(x["diff"] - x["low"], extra)),
                             "high": x["diff"] + float(np.hypot(x["high"] - x["diff"], extra))}
    return out


def gap(train_json: Path) -> dict | None:
    """Held-out against fresh-training-pair validation of a fold model (top-1, coarse
    rotation, residual degrees); None where the training did not record it."""
    if not train_json.exists():
        return None
    t = json.loads(train_json.read_text())
    return {"held_out": t["validation"], "training_pairs": t.get("validation_on_training_pairs"),
            "train_seconds": t.get("train_seconds")}


# ----------------------------------------------------------------------------- report

def _fmt_cell(s: dict) -> str:
    seeds = " ".join(f"{v:.3f}" for v in s["RR_per_seed"])
    return (f"{s['FMR']:.3f} | {s['IR']:.3f} | {s['RR']:.3f} ({seeds}) | {s['RR_icp']:.3f} | "
            f"{s['correct_matches_median']:.0f}")


def _fmt_diff(x: dict) -> str:
    return f"{100 * x['diff']:+.1f} [{100 * x['low']:+.1f}, {100 * x['high']:+.1f}]"


def render(report: dict) -> str:
    matching = report.get("matching", "mutual")
    lines = [f"recipe {report['name']} ({report['hash']}): {json.dumps(report['set'])}"
             + ("" if matching == "mutual" else f", {matching} matching"),
             "| fold | benchmark | pairs (RR) | FMR | IR | RR none (seeds) | RR icp | correct matches |",
             "|---|---|---|---|---|---|---|---|"]
    for fold, per_bench in [*report["folds"].items(), ("pooled", report["pooled"]),
                            ("mean of folds", report["mean_of_folds"])]:
        for bench, s in per_bench.items():
            n = f"{s['n_pairs']} ({s['n_rr_pairs']})" if "n_pairs" in s else ""
            lines.append(f"| {fold} | {bench} | {n} | {_fmt_cell(s)} |")
    lines.append("\n| fold | held-out top-1 / coarse / residual | training pairs top-1 / coarse / residual |")
    lines.append("|---|---|---|")
    for fold, g in report["gap"].items():
        def v(x):
            return "n/a" if x is None else (f"{x['matching_recall_top1']:.3f} / {x['coarse_rotation_accuracy']:.3f}"
                                            f" / {x['residual_rotation_error_deg']:.1f} deg")
        lines.append(f"| {fold} | {v(g and g['held_out'])} | {v(g and g['training_pairs'])} |")
    if report.get("paired"):
        p = report["paired"]
        against = p.get("baseline_matching", "mutual")
        lines.append(f"\npaired against {p['baseline']} ({p['baseline_hash']})"
                     + ("" if against == "mutual" else f" with {against} matching")
                     + ", points, 95 % interval over pairs:")
        lines.append("| pairs of | RR none | RR icp | FMR | IR |")
        lines.append("|---|---|---|---|---|")
        for scope, diff in p["diffs"].items():
            lines.append(f"| {scope} | " + " | ".join(_fmt_diff(diff[f]) for f in FIGURES) + " |")
        if p.get("diffs_with_spread"):
            sd = p["training_spread"]["sd"]["both"]
            lines.append(f"\nwith the spread between two trainings of one recipe ({len(p['training_spread']['samples'])} "
                         "stored pairs of seed twins; sd of a fold-model difference, both benchmarks: "
                         + ", ".join(f"{f} {100 * sd[f]:.1f}" for f in FIGURES) + " points):")
            lines.append("| pairs of | RR none | RR icp | FMR | IR |")
            lines.append("|---|---|---|---|---|")
            for scope, diff in p["diffs_with_spread"].items():
                lines.append(f"| {scope} | " + " | ".join(_fmt_diff(diff[f]) for f in FIGURES) + " |")
            lines.append(f"verdict over pairs alone: {p['verdict_over_pairs']}")
        lines.append(f"verdict (both benchmarks pooled{', with the training spread' if p.get('diffs_with_spread') else ''}): "
                     f"{p['verdict']}")
    lines.append(f"time: training {report['time']['train_s']:.0f} s, evaluation "
                 f"{report['time']['evaluate_s']:.0f} s (0 where stored results were reused)")
    return "\n".join(lines)


def score_recipe(name: str, overrides: dict, args, scenes: list[str], log, matching: str = "mutual"
                 ) -> tuple[dict, dict[tuple, dict]]:
    """Train or reuse the recipe's folds, evaluate or reuse them with ``matching``; (report,
    per-pair figures)."""
    recipe = resolve_recipe(overrides)
    if not args.stored_only:  # a report of what is stored writes nothing beside the models
        write_recipe_card(args.weights_dir / recipe_hash(recipe), name, recipe)
    folds, records_all, gaps = {}, [], {}
    t_train = t_eval = 0.0
    for scene in scenes:
        weights, second, dt = fold_models(overrides, args, scene, log)
        t_train += dt
        recs = []
        for seed in args.seeds:
            r, dt = evaluate_fold(weights, scene, seed, args.benchmark_data, args.cache_dir, args.workers,
                                  args.records_dir, stored_only=args.stored_only, matching=matching,
                                  confidence=args.confidence_folds / f"{scene}.json" if args.confidence_folds else None,
                                  second=second)
            recs += r
            t_eval += dt
            log(f"{name}: {scene} seed {seed} ({dt:.0f} s)")
        folds[scene] = {b: summarise([r for r in recs if r["benchmark"] == b]) for b in BENCHMARKS}
        gaps[scene] = gap(weights.with_suffix(".train.json"))
        records_all += recs
    pooled = {b: summarise([r for r in records_all if r["benchmark"] == b]) for b in BENCHMARKS}
    mean_of_folds = {b: {k: float(np.mean([folds[s][b][k] for s in scenes])) for k in
                         ("FMR", "IR", "RR", "RR_icp", "correct_matches_median")} for b in BENCHMARKS}
    for b in BENCHMARKS:
        mean_of_folds[b]["RR_per_seed"] = list(np.mean([folds[s][b]["RR_per_seed"] for s in scenes], axis=0))
    report = {"name": name, "set": overrides, "hash": recipe_hash(recipe), "recipe": recipe,
              "matching": matching, "second_recipe": args.second_set, "seeds": args.seeds, "folds": folds,
              "pooled": pooled, "mean_of_folds": mean_of_folds, "gap": gaps,
              "time": {"train_s": t_train, "evaluate_s": t_eval}}
    return report, per_pair(records_all)


def fold_models(overrides: dict, args, scene: str, log) -> tuple[Path, Path | None, float]:
    """The recipe's fold model with ``scene`` held out, the second recipe's (None without
    ``--second-recipe``) and the seconds their trainings took here (:func:`train_fold`: trained
    where missing, unless ``--stored-only``; ``--time-limit`` a part)."""
    limit = None if args.time_limit is None else 60 * args.time_limit
    weights, seconds = train_fold(resolve_recipe(overrides), overrides, scene, args.data, args.weights_dir, log,
                                  not args.stored_only, args.generated, limit)
    second = None
    if args.second_set is not None:  # the second recipe's model of the same fold
        second, dt = train_fold(resolve_recipe(args.second_set), args.second_set, scene, args.data,
                                args.weights_dir, log, not args.stored_only, args.generated, limit)
        seconds += dt
    return weights, second, seconds


def train_only(name: str, overrides: dict, args, scenes: list[str], log) -> int:
    """Train each fold model of ``scenes`` that is missing (the second recipe's too), print
    where it lies, and register nothing; 0, also when a training stopped at its time limit."""
    sets = [(name, overrides)] + ([(args.second_recipe, args.second_set)] if args.second_set is not None else [])
    for recipe_name, recipe_set in sets:
        recipe = resolve_recipe(recipe_set)
        write_recipe_card(args.weights_dir / recipe_hash(recipe), recipe_name, recipe)
    try:
        for scene in scenes:
            weights, second, dt = fold_models(overrides, args, scene, log)
            models = str(weights) + ("" if second is None else f", {second}")
            log(f"{scene}: {models} ({'stored' if dt == 0 else f'trained in {dt:.0f} s'})")
    except FoldStopped as exc:
        print(f"folds.py: {exc}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="folder holding the datasets (e.g. ../shared/data)")
    ap.add_argument("--benchmark-data", default=None,
                    help="the 3DMatch-layout root scored (default: DATA/3dmatch_test_predator)")
    who = ap.add_mutually_exclusive_group(required=True)
    who.add_argument("--recipe", help=f"a recipe named in {RECIPES.name}")
    who.add_argument("--set", help="JSON overrides of TrainConfig: an unnamed recipe")
    ap.add_argument("--baseline", default=SHIPPED,
                    help=f"recipe compared against (a name; default: the shipped one, {SHIPPED}; 'none': no comparison)")
    ap.add_argument("--folds", nargs="*", default=None, help="held-out scenes (default: every development scene)")
    ap.add_argument("--screen", action="store_true",
                    help="the cheap screen: only the fold with the most pairs, seed 0 (judge by its RR "
                         "difference; it ranked four recipes as the four folds do: TRAINING.md)")
    ap.add_argument("--generated", default=None,
                    help="the yoho make-scenes folder of a recipe that trains on generated scenes (named in the "
                         "recipe by their tag, scenes:TAG)")
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2])
    ap.add_argument("--matching", choices=MATCHINGS, default="mutual",
                    help="the recipe's putative correspondences: with the baseline's own recipe (and "
                         "--baseline-matching), the same fold models compared by their matching alone")
    ap.add_argument("--baseline-matching", choices=MATCHINGS, default="mutual",
                    help="the baseline's putative correspondences (default mutual, the shipped matching)")
    ap.add_argument("--stored-only", action="store_true",
                    help="train and register nothing: report the stored fold models and records only")
    ap.add_argument("--train-only", action="store_true",
                    help="train the missing fold models (of --second-recipe too) and stop: register nothing, "
                         "write no report")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--bootstrap", type=int, default=10_000, help="bootstrap draws")
    ap.add_argument("--cache-dir", type=Path, default=DEFAULT_CACHE, help="feature cache")
    ap.add_argument("--weights-dir", type=Path, default=WEIGHTS_DIR)
    ap.add_argument("--records-dir", type=Path, default=RECORDS_DIR)
    ap.add_argument("--baseline-records-dir", type=Path, default=None,
                    help="read the baseline's records from this folder, as stored there (never recomputed): "
                         "with --records-dir elsewhere, the same fold models scored by today's estimator "
                         "against the estimator that stored them")
    ap.add_argument("--confidence-folds", type=Path, default=None,
                    help="judge each fold's pairs with FOLDER/SCENE.json, the confidence fitted without that scene "
                         "(benchmarks/fit_confidence.py --fold-models; default: the shipped model); the baseline's "
                         "stored records are read as they are")
    ap.add_argument("--second-recipe", default=None,
                    help="a recipe whose fold model of each fold matches beside the recipe's own (both networks' "
                         "mutual matches, yoho.pipeline.YohoMethod second_weights; trained where missing); the "
                         "baseline registers with its own network alone")
    ap.add_argument("--baseline-second-recipe", default=None,
                    help="the baseline's second network: a recipe whose fold model matches beside the baseline's "
                         "own (default: none, the baseline's network alone); e.g. a second network against the same "
                         "second network trained another way")
    ap.add_argument("--baseline-confidence-folds", type=Path, default=None,
                    help="with --baseline-records-dir: the baseline's records were judged by FOLDER/SCENE.json "
                         "(default: by the shipped model)")
    ap.add_argument("--out", default=None, help="JSON report (default: RECORDS_DIR/NAME.json)")
    ap.add_argument("--time-limit", type=float, default=None, metavar="MINUTES",
                    help="a fold training stops after the first epoch that ends past this many minutes, its state "
                         "beside the fold model; the same command continues it (and writes no report until every "
                         "fold is trained)")
    args = ap.parse_args(argv)
    if args.time_limit is not None and not args.time_limit > 0:
        ap.error(f"--time-limit must be > 0 minutes, got {args.time_limit}")
    if any(s < 0 for s in args.seeds) or not args.seeds:
        ap.error("--seeds: one or more seeds, each >= 0")
    if args.train_only and args.stored_only:
        ap.error("--train-only and --stored-only exclude each other")
    if args.workers < 1 or args.bootstrap < 100:
        ap.error("--workers must be >= 1 and --bootstrap >= 100")
    args.benchmark_data = args.benchmark_data or str(Path(args.data) / "3dmatch_test_predator")
    try:
        recipes = load_recipes()
        if args.recipe is not None and args.recipe not in recipes:
            ap.error(f"--recipe {args.recipe}: not one of {', '.join(recipes)}")
        if args.baseline != "none" and args.baseline not in recipes:
            ap.error(f"--baseline {args.baseline}: not one of {', '.join(recipes)} (or none)")
        name = args.recipe or "set-" + recipe_hash(resolve_recipe(json.loads(args.set)))
        overrides = recipes[args.recipe]["set"] if args.recipe else json.loads(args.set)
        resolve_recipe(overrides)
        if args.second_recipe is not None:
            if args.second_recipe not in recipes:
                ap.error(f"--second-recipe {args.second_recipe}: not one of {', '.join(recipes)}")
            if args.matching != "mutual":
                ap.error("--second-recipe takes mutual matching")
        args.second_set = recipes[args.second_recipe]["set"] if args.second_recipe else None
        if args.baseline_second_recipe is not None:
            if args.baseline_second_recipe not in recipes:
                ap.error(f"--baseline-second-recipe {args.baseline_second_recipe}: not one of {', '.join(recipes)}")
            if args.baseline == "none":
                ap.error("--baseline-second-recipe needs a --baseline")
        args.baseline_second_set = (recipes[args.baseline_second_recipe]["set"] if args.baseline_second_recipe
                                    else None)
        if args.generated and args.second_set is not None:
            locate_generated(args.second_set, args.generated)
        if args.generated:  # a wrong folder is an error now, not after the first fold
            locate_generated(overrides, args.generated)
        scenes = fold_scenes(args.benchmark_data)
    except (ValueError, TypeError) as exc:
        ap.error(f"the recipe: {exc}")
    except InputError as exc:
        ap.error(str(exc))
    if args.screen:
        if args.folds is not None:
            ap.error("--screen picks its own fold; leave out --folds")
        counts = {s: sum(len(sc.pairs) for b in BENCHMARKS for sc in load_benchmark(args.benchmark_data, b).scenes
                         if sc.name == s) for s in scenes}
        args.folds, args.seeds = [max(scenes, key=lambda s: (counts[s], s))], [0]
    if args.folds is not None:
        unknown = sorted(set(args.folds) - set(scenes))
        if unknown:
            ap.error(f"--folds: {', '.join(unknown)} not among the scenes of {args.benchmark_data}")
        scenes = [s for s in scenes if s in args.folds]
    if args.baseline_confidence_folds is not None and args.baseline_records_dir is None:
        ap.error("--baseline-confidence-folds names how stored baseline records were judged: "
                 "give --baseline-records-dir too")
    for opt, folder in (("--confidence-folds", args.confidence_folds),
                        ("--baseline-confidence-folds", args.baseline_confidence_folds)):
        missing = [s for s in scenes if folder is not None and not (folder / f"{s}.json").is_file()]
        if missing:
            ap.error(f"{opt}: no {folder / (missing[0] + '.json')} "
                     "(benchmarks/fit_confidence.py --fold-models writes them)")
    tail = (("" if args.matching == "mutual" else f".{args.matching}")
            + ("" if args.second_recipe is None else f".second-{args.second_recipe}")
            + ("" if args.baseline_matching == "mutual" else f".against-{args.baseline_matching}")
            + ("" if args.baseline_second_recipe is None else f".against-second-{args.baseline_second_recipe}")
            + (".screen" if args.screen else ""))
    out = Path(args.out) if args.out else args.records_dir / f"{name}{tail}.json"
    try:
        for folder, what in ((args.records_dir, "--records-dir"), (args.weights_dir, "--weights-dir"),
                             (out.parent, "--out's folder")):
            make_folder(folder, what)
    except InputError as exc:
        ap.error(str(exc))

    def log(msg: str) -> None:
        print(msg, flush=True)

    t0 = time.perf_counter()
    if args.train_only:
        return train_only(name, overrides, args, scenes, log)
    try:
        report, pairs = score_recipe(name, overrides, args, scenes, log, args.matching)
    except InputError as exc:
        ap.error(str(exc))
    except FoldStopped as exc:
        print(f"folds.py: {exc}; no report written")
        return 0
    if args.baseline != "none":
        base_set = recipes[args.baseline]["set"]
        same_models = resolve_recipe(base_set) == report["recipe"]
        base_args = args
        if args.baseline_records_dir is not None:
            base_args = argparse.Namespace(**{**vars(args), "records_dir": args.baseline_records_dir,
                                              "stored_only": True, "second_set": args.baseline_second_set,
                                              "confidence_folds": args.baseline_confidence_folds})
        elif args.second_set != args.baseline_second_set:  # the baseline's network alone, or with its own second
            base_args = argparse.Namespace(**{**vars(args), "second_set": args.baseline_second_set})
        if same_models and args.matching == args.baseline_matching and base_args is args:
            report["paired"] = None
        else:
            try:
                base_report, base_pairs = score_recipe(args.baseline, base_set, base_args, scenes, log,
                                                       args.baseline_matching)
            except InputError as exc:
                ap.error(str(exc))
            except FoldStopped as exc:
                print(f"folds.py: the baseline's {exc}; no report written")
                return 0
            report["baseline_report"] = base_report
            diffs = {b: paired(base_pairs, pairs, (b,), args.bootstrap, 0) for b in BENCHMARKS}
            diffs["both"] = paired(base_pairs, pairs, BENCHMARKS, args.bootstrap, 0)
            for b in BENCHMARKS:  # each scene weighing the same, as the held-out benchmark's mean
                diffs[f"{b}, mean of scenes"] = paired(base_pairs, pairs, (b,), args.bootstrap, 0, per_scene=True)
            report["paired"] = {"baseline": args.baseline + ("" if args.baseline_second_recipe is None
                                                             else f" + {args.baseline_second_recipe}"),
                                "baseline_hash": base_report["hash"],
                                "baseline_matching": args.baseline_matching,
                                "baseline_records": str(base_args.records_dir),
                                "diffs": diffs, "verdict": verdict(diffs["both"])}
            # Two recipes, or a second network beside the baseline's own (or another one): widen
            # by the spread of two trainings (the second network is a training of its own). One
            # recipe, two matchings or two confidences: both sides use the very same fold models,
            # so no training spread lies between them. The seed twins' records may lie in the
            # default folder alone.
            spread = None
            if not same_models or args.second_set != args.baseline_second_set:
                spread = (training_spread(recipes, scenes, args.weights_dir, args.records_dir)
                          or training_spread(recipes, scenes, args.weights_dir, RECORDS_DIR))
            if spread is not None:
                fold_pairs = {s: {b: report["folds"][s][b]["n_rr_pairs"] for b in BENCHMARKS} for s in scenes}
                wide = widen(diffs, spread, fold_pairs)
                report["paired"].update({"training_spread": spread, "diffs_with_spread": wide,
                                         "verdict_over_pairs": report["paired"]["verdict"],
                                         "verdict": verdict(wide["both"])})
    report["wall_s"] = time.perf_counter() - t0
    print(render(report))
    write_report(out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
