"""The paper's experiments on our data: every table and figure of the evidence from one command.

    make results          # = python benchmarks/suite.py --data ../shared/data   (every fold model: hours on 2 cores)
    make results-quick    # = the same with --quick                             (about 10 minutes)

Which weights score which scenes: every ``--weights`` file is evaluated on the scene its
training held out (``val_scene`` in its training config), so that the 3DMatch figures are
held-out figures; a file trained on every scene (no held-out scene among those found) is
evaluated on all of them and its rows are marked "trained on". The default is the shipped
recipe's fold models of the four-fold yardstick (``benchmarks/folds.py``; under
``benchmarks/weights/folds/HASH``, HASH naming the recipe, one model per held-out scene) plus
the shipped weights for the parts that need no held-out scene (timings, the bunny scans).

Sections (paper tables in brackets), one module each under ``benchmarks/evidence/``: main
[Table 1], keypoints [Table 6], iterations [Fig. 9], runtime [Table 7], ablation [Table 4],
robustness [appendix figure], refinement [Table 3], bunny (beyond the indoor domain), failures
(worst pairs, and the calibrated confidence).
Outputs: raw JSON under ``benchmarks/results/suite/`` (``suite_quick/`` for --quick), figures
under ``benchmarks/figures/`` (the quick run's beside its JSON), and the generated part of
``benchmarks/RESULTS.md`` between its ``suite`` markers (the quick run writes its own file).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from evidence import SECTIONS
from evidence.harness import (
    ROOT,
    Suite,
    find_registration_root,
    held_out_scene,
    make_folds,
    peak_rss_mb,
)
from evidence.report import render, write_report

from yoho import __version__
from yoho.benchmark import DEFAULT_CACHE
from yoho.cli.options import positive_int
from yoho.datasets import load_benchmark
from yoho.errors import InputError
from yoho.nn import YohoNetworks



def shipped_fold_dir() -> Path:
    """The shipped recipe's fold models (TRAINING.md), the default --weights."""
    from folds import SHIPPED

    return recipe_fold_dir(SHIPPED)


def recipe_fold_dir(name: str) -> Path:
    """The folder of the fold models of recipe ``name`` (``benchmarks/recipes.json``), or an
    InputError for an unknown recipe."""
    from folds import WEIGHTS_DIR, load_recipes, recipe_hash, resolve_recipe

    recipes = load_recipes()
    if name not in recipes:
        raise InputError(f"unknown recipe '{name}' (benchmarks/recipes.json)")
    return WEIGHTS_DIR / recipe_hash(resolve_recipe(recipes[name]["set"]))


def pick_scenes(found: list[str], wanted: list[str] | None) -> list[str]:
    """The held-out scenes to score: ``wanted`` (``--scenes``), each of them among ``found``, in
    the data's order; every scene found when ``wanted`` is None."""
    if wanted is None:
        return found
    missing = [s for s in wanted if s not in found]
    if missing:
        raise InputError(f"--scenes: {', '.join(missing)} not in the data (found: {', '.join(found)})")
    return [s for s in found if s in wanted]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="folder holding the datasets (e.g. ../shared/data)")
    ap.add_argument("--weights", nargs="+", default=None,
                    help="weights scored on the scene their training held out (default: the fold runs "
                         "under benchmarks/weights)")
    ap.add_argument("--scenes", nargs="+", default=None,
                    help="the held-out scenes to score with the default fold models (default: every scene "
                         "found; the main section's time grows with their pairs)")
    ap.add_argument("--shipped", default=None, help="weights for the bunny part (default: the shipped ones)")
    ap.add_argument("--quick", action="store_true", help="a subset in about 10 minutes")
    ap.add_argument("--sections", nargs="+", default=list(SECTIONS), choices=list(SECTIONS))
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="default 0 1 2 (quick: 0)")
    ap.add_argument("--rotated-seeds", type=int, default=1, help="how many of the seeds the rotated variant runs")
    ap.add_argument("--max-pairs", type=int, default=None, help="first K pairs of each scene (quick: 6)")
    ap.add_argument("--cache-dir", default=str(DEFAULT_CACHE))
    ap.add_argument("--workers", type=positive_int, default=2,
                    help="local processes for features and pairs (one BLAS thread each; results "
                         "equal the sequential run's, per-fragment and per-pair times are single-core)")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    quick = args.quick
    args.seeds = args.seeds or ([0] if quick else [0, 1, 2])
    args.max_pairs = args.max_pairs or (6 if quick else None)
    args.samples = [1000, 250] if quick else [5000, 2500, 1000, 500, 250]
    args.robust_pairs, args.robust_keypoints = (1, 128) if quick else (3, 256)
    args.bunny_pairs = 3 if quick else 100
    args.worst = 2 if quick else 5
    data = Path(args.data)
    if not data.is_dir():
        ap.error(f"{data}: no such folder (the datasets' root, e.g. ../shared/data)")
    try:
        reg_root = find_registration_root(data)
    except InputError as exc:
        ap.error(str(exc))
    if args.scenes and args.weights:
        ap.error("--scenes picks among the default fold models; with --weights, give only the weights to score")
    try:
        scenes = pick_scenes([s.name for s in load_benchmark(reg_root, "3DMatch").scenes], args.scenes)
    except InputError as exc:
        ap.error(str(exc))
    fold_dir = shipped_fold_dir() if not args.weights else None
    weights = args.weights or sorted(str(p.relative_to(ROOT.parent)) for p in fold_dir.glob("*.npz")
                                     if held_out_scene(str(p)) in scenes)
    if not weights:
        ap.error(f"no --weights given and no fold weights under {fold_dir}")
    folds = make_folds(weights, scenes)
    if quick:
        folds = folds[:1]
    results_dir = ROOT / "results" / ("suite_quick" if quick else "suite")
    figures = results_dir / "figures" if quick else ROOT / "figures"
    for d in (results_dir, figures):
        d.mkdir(parents=True, exist_ok=True)
    suite = Suite(args, folds, reg_root, data, figures)
    suite.log(f"folds: {[(f.weights, f.scene) for f in folds]}; 3DMatch root {reg_root}")
    res: dict = {}
    for name, module in SECTIONS.items():
        if name in args.sections:
            t0 = time.perf_counter()
            res[name] = module.run(suite)
            (results_dir / f"{name}.json").write_text(json.dumps(res[name], indent=1, default=str) + "\n")
            suite.log(f"section {name} done in {time.perf_counter() - t0:.0f} s")
    res["meta"] = {"command": "python benchmarks/suite.py " + " ".join(argv if argv is not None else sys.argv[1:]),
                   "version": __version__, "date": time.strftime("%Y-%m-%d"), "quick": quick,
                   "wall_s": time.perf_counter() - t_start, "seeds": args.seeds, "rotated_seeds": args.rotated_seeds,
                   "max_pairs": args.max_pairs, "samples": args.samples, "workers": args.workers,
                   "folds": [{"weights": f.weights, "scene": f.scene,
                              "sha1": YohoNetworks.load(f.weights).config["sha1"]} for f in folds],
                   "results_dir": str(results_dir.relative_to(ROOT.parent)),
                   "figures_dir": str(figures.relative_to(ROOT.parent)),
                   "peak_rss_mb": peak_rss_mb(args.workers)}
    (results_dir / "meta.json").write_text(json.dumps(res["meta"], indent=1) + "\n")
    (results_dir / "log.txt").write_text("\n".join(suite.log_lines) + "\n")
    text = render(res, SECTIONS)
    report = results_dir / "RESULTS_quick.md" if quick else ROOT / "RESULTS.md"
    write_report(report, text, standalone=quick)
    print(text)
    print(f"wrote {report}, {results_dir}/, figures in {figures}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
