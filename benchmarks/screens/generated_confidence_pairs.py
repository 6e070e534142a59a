"""Pairs of the generated scenes, registered as the real folds' pairs are, for the confidence.

The generated scenes (``yoho make-scenes``) have exact poses and gt.info blocks, so their pairs
are labelled by the 3DMatch RR test as the real ones are. Of every procedural room and of the
first re-scan of each real scene (two re-scans of one scene are one place), this registers an
evenly strided subset of the pairs (``--pairs-per-scene`` of each benchmark, among those RR
counts) with yoho-o and ICP, each with a shipped-recipe fold model that did not train on it:
a re-scan with the model that held out the real scene it re-scans, a procedural room (which
no shipped-recipe model trained on) with the fold models in turn. It writes:

* ``OUT/subset``: a 3DMatch-layout root of those pairs (its fragments linked to the
  make-scenes folder's), which ``fit_confidence.py --data`` reads;
* ``OUT/<fold scene>.jsonl.gz``: the records of the pairs registered with that fold's model,
  in ``benchmarks/folds.py``'s records format;
* ``OUT/commands.txt``: the fit_confidence.py command that turns them into rows (with their
  negatives) and the confidence_screen.py command that adds those rows to the real folds'.

    python benchmarks/screens/generated_confidence_pairs.py --generated ~/.cache/yoho/scenes-rough-2026-12-17 \\
        --pairs-per-scene 40 --workers 2 --cache-dir /tmp/yoho_cache --out /tmp/generated_confidence
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from evidence.harness import held_out_scene  # noqa: E402
from folds import write_records  # noqa: E402
from suite import shipped_fold_dir  # noqa: E402
from yoho.benchmark import DEFAULT_CACHE, run_benchmark  # noqa: E402
from yoho.datasets import BENCHMARKS, load_benchmark  # noqa: E402
from yoho.errors import InputError  # noqa: E402
from yoho.io import make_folder  # noqa: E402
from yoho.io.logs import LogRecord, write_info, write_log  # noqa: E402
from yoho.metrics import counts_for_registration_recall, information_is_scorable  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def strided(items: list, count: int) -> list:
    """``count`` items evenly spread through ``items`` (all when fewer), in order."""
    if len(items) <= count:
        return list(items)
    return [items[int(k * len(items) / count)] for k in range(count)]


def one_copy_each(homes: dict[str, str]) -> set[str]:
    """The generated scenes kept: every procedural room, and of each real scene's re-scans the
    first copy only. Two re-scans of one scene are the same place, so fit_confidence.py, which
    draws its other-scene negatives among the scenes it reads, must not meet both."""
    first: dict[str, str] = {}
    for scene in sorted(homes):
        if homes[scene]:
            first.setdefault(homes[scene], scene)
    return {s for s, h in homes.items() if not h} | set(first.values())


def write_subset(generated: Path, out: Path, per_scene: int, scenes: set[str]) -> dict[str, int]:
    """``out`` as a 3DMatch-layout root holding, of each of ``scenes`` (generated scenes),
    ``per_scene`` RR pairs of each benchmark (evenly strided), their gt.log and gt.info;
    fragments are links. Returns {scene: pairs kept}. InputError when a scene has no gt.info
    (made before make-scenes wrote it: run make-scenes again on the folder, which adds them)."""
    kept: dict[str, int] = {}
    for bench_name in BENCHMARKS:
        bench = load_benchmark(generated, bench_name)
        for scene in [s for s in bench.scenes if s.name in scenes]:
            pairs = [p for p in scene.pairs if counts_for_registration_recall(p.i, p.j)]
            if pairs and not all(information_is_scorable(p.information) for p in pairs):
                raise InputError(f"{generated}: {bench_name}/{scene.name} has no gt.info (run yoho make-scenes "
                                 "on the folder again, with its settings: it adds them)")
            pairs = strided(pairs, per_scene)
            if not pairs:
                continue
            d = out / "benchmarks" / bench_name / scene.name
            d.mkdir(parents=True, exist_ok=True)
            n = max(scene.fragment_ids()) + 1
            write_log(d / "gt.log", [LogRecord(p.i, p.j, n, p.T_target_source) for p in pairs])
            write_info(d / "gt.info", [LogRecord(p.i, p.j, n, p.information) for p in pairs])
            link = out / "fragments" / scene.name
            if not link.exists():
                link.parent.mkdir(parents=True, exist_ok=True)
                link.symlink_to(scene.fragment_dir.resolve(), target_is_directory=True)
            kept[scene.name] = kept.get(scene.name, 0) + len(pairs)
    return kept


def assign_models(homes: dict[str, str], models: dict[str, str]) -> dict[str, list[str]]:
    """{fold model: the generated scenes it registers}: a re-scan goes to the model that held
    out its home scene, a procedural room (home "") to the models in turn; a re-scan whose
    home has no fold model is left out."""
    names = sorted(models)
    out: dict[str, list[str]] = {models[n]: [] for n in names}
    rooms = 0
    for scene in sorted(homes):
        if homes[scene]:
            if homes[scene] in models:
                out[models[homes[scene]]].append(scene)
        else:
            out[models[names[rooms % len(names)]]].append(scene)
            rooms += 1
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generated", required=True, help="a yoho make-scenes folder")
    ap.add_argument("--pairs-per-scene", type=int, default=40, help="RR pairs of each scene, per benchmark")
    ap.add_argument("--weights-dir", type=Path, default=None,
                    help="fold models, one per held-out real scene (default: the shipped recipe's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--cache-dir", type=Path, default=DEFAULT_CACHE, help="feature cache")
    ap.add_argument("--out", type=Path, required=True, help="folder for the subset, the records and the commands")
    args = ap.parse_args(argv)
    if args.pairs_per_scene < 1 or args.workers < 1:
        ap.error("--pairs-per-scene and --workers must be >= 1")
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from confidence_screen import generated_homes

    try:
        homes = generated_homes(Path(args.generated).expanduser())
    except ValueError as exc:
        ap.error(f"--generated: {exc}")
    folder = args.weights_dir or shipped_fold_dir()
    models = {held_out_scene(str(w)): str(w) for w in sorted(folder.glob("*.npz"))}
    models.pop(None, None)
    if not models:
        ap.error(f"{folder}: no fold models (weights trained with a held-out scene)")
    try:
        make_folder(args.out, "--out")
    except InputError as exc:
        ap.error(str(exc))
    subset = args.out / "subset"
    try:
        kept = write_subset(Path(args.generated).expanduser(), subset, args.pairs_per_scene, one_copy_each(homes))
    except InputError as exc:
        ap.error(str(exc))
    from yoho.methods import make_method

    written = []
    for weights, scenes in assign_models({s: h for s, h in homes.items() if s in kept}, models).items():
        if not scenes:
            continue
        t0 = time.perf_counter()
        records = []
        for bench in BENCHMARKS:
            for scene in [s for s in scenes if (subset / "benchmarks" / bench / s).is_dir()]:
                try:
                    res = run_benchmark(subset, bench, make_method("yoho-o", weights=weights), scenes=[scene],
                                        seed=args.seed, cache_dir=args.cache_dir, progress=False, refine="icp",
                                        workers=args.workers)
                except InputError as exc:  # a fragment the extractor refuses (a flat wall alone): say so, go on
                    print(f"{bench}/{scene}: left out ({exc})", flush=True)
                    continue
                records += [{"method": "yoho-o", "benchmark": bench, "variant": "origin", "seed": args.seed, **r}
                            for r in res["pairs"]]
        path = args.out / f"{held_out_scene(weights)}.jsonl.gz"
        write_records(path, {"weights": weights, "scenes": scenes, "seed": args.seed,
                             "seconds": time.perf_counter() - t0}, records)
        written.append((path, weights))
        rr = [r["success"] for r in records if "success" in r]
        print(f"{Path(weights).name}: {len(scenes)} scenes, {len(records)} pairs, RR {np.mean(rr):.3f} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    rows = args.out / "rows.json.gz"
    fit = (f"python benchmarks/fit_confidence.py --data {subset} --pairs {' '.join(str(p) for p, _ in written)} "
           f"--pair-weights {' '.join(w for _, w in written)} --weights-for {ROOT / 'src/yoho/weights/yoho_pn.npz'} "
           f"--cache-dir {args.cache_dir} --rows {rows} --out {args.out / 'model.json'} "
           f"--report {args.out / 'report.json'} --plot {args.out / 'reliability.png'}")
    screen = (f"python benchmarks/screens/confidence_screen.py "
              f"--rows benchmarks/results/confidence_four_folds/nested/rows.json.gz --generated-rows {rows} "
              f"--generated {args.generated} --out {args.out / 'screen.json'}")
    (args.out / "commands.txt").write_text(fit + "\n" + screen + "\n")
    (args.out / "kept.json").write_text(json.dumps(kept, indent=1) + "\n")
    print(f"next:\n{fit}\n{screen}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
