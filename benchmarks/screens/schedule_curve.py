"""The schedule curve of issue 40: the descriptor after k epochs of a stage, scored on a held-out scene.

A training keeps its state after every epoch (``SCENE.resume.pt`` beside the fold model); a copy
taken after epoch k is the model of epoch k (:func:`yoho.train.trainer.export_state`: the stages
not trained yet keep their initial weights). Each state, and each finished model given with
``--weights``, is scored by YOHO-C (no regressor) on every pair of both benchmarks of one scene:
FMR, IR, RR and the median count of correct mutual matches, beside the held-out top-1 its
training logged at that epoch.

    python benchmarks/screens/schedule_curve.py --data ../shared/data/3dmatch_test_predator \\
        --scene 7-scenes-redkitchen --states STATE_AFTER_2 STATE_AFTER_6 \\
        --weights benchmarks/weights/folds/0502bb83c7e6/7-scenes-redkitchen.npz --workers 2 \\
        --out benchmarks/screens/results/schedule_curve_kitchen.json

(STATE_AFTER_K: a copy of the training's SCENE.resume.pt taken as its epoch K ended.)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: common.py
from common import write_report  # noqa: E402
from screens.compare import correct_matches_median  # noqa: E402
from yoho.benchmark import DEFAULT_CACHE, run_benchmark
from yoho.datasets import BENCHMARKS
from yoho.errors import InputError
from yoho.io import check_writable
from yoho.methods import make_method
from yoho.nn import YohoNetworks


def score(weights: Path, args) -> dict:
    """FMR, IR, RR (YOHO-C) and correct matches of one weights file on ``args.scene``."""
    out = {}
    for bench in BENCHMARKS:
        res = run_benchmark(args.data, bench, make_method("yoho-c", weights=str(weights)), scenes=[args.scene],
                            seed=args.seed, cache_dir=Path(args.cache_dir), workers=args.workers, progress=False)
        scene = res["scenes"][args.scene]
        out[bench] = {"FMR": scene["FMR"], "IR": scene["IR"], "RR": scene["RR"],
                      "correct_matches_median": correct_matches_median(res["pairs"]),
                      "n_pairs": len(res["pairs"])}
        print(f"  {bench}: FMR {scene['FMR']:.3f}  IR {scene['IR']:.3f}  RR {scene['RR']:.3f}  "
              f"correct {out[bench]['correct_matches_median']:.0f}", flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="3DMatch-layout root")
    ap.add_argument("--scene", required=True, help="the scene the trainings held out")
    ap.add_argument("--states", nargs="*", default=[], help="training states (resume .pt) after an epoch")
    ap.add_argument("--weights", nargs="*", default=[], help="finished weights (.npz) to score beside them")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--cache-dir", default=str(DEFAULT_CACHE))
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    if not args.states and not args.weights:
        ap.error("give --states or --weights")
    missing = [f for f in [*args.states, *args.weights] if not Path(f).is_file()]
    if missing:
        ap.error(f"not found: {', '.join(missing)}")
    try:  # before any work: the scoring takes minutes a model
        check_writable(args.out, "--out", make_parent=True)
    except InputError as exc:
        ap.error(str(exc))
    from yoho.train.trainer import export_state

    rows = []
    with tempfile.TemporaryDirectory(prefix="yoho-schedule-") as tmp:
        models = [(Path(w), None) for w in args.weights]
        for k, state in enumerate(args.states):
            out = Path(tmp) / f"state{k}.npz"
            models.append((out, {**export_state(state, out), "state": state}))
        for weights, meta in models:
            config = YohoNetworks.load(weights).config
            if meta:  # a state: its last epoch's validation
                last = meta["history"][-1]
                name, stage, epoch = meta["state"], last["stage"], last["epoch"]
                held_out = last["matching_recall_top1"]
                on_training = last["train_pairs_matching_recall_top1"]
            else:  # finished weights: their final validation
                name, stage, epoch = str(weights), "finished", None
                held_out = config["validation"]["matching_recall_top1"]
                on_training = config["validation_on_training_pairs"]["matching_recall_top1"]
            print(f"{name}: after {stage} epoch {epoch}, held-out top-1 {held_out:.3f}", flush=True)
            rows.append({"model": name, "stage": stage, "epoch": epoch,
                         "epochs": config["train_config"]["epochs"],
                         "decay_every": config["train_config"]["decay_every"],
                         "held_out_top1": held_out, "training_pairs_top1": on_training,
                         "scores": score(weights, args)})
    write_report(args.out, {"scene": args.scene, "method": "yoho-c", "seed": args.seed, "rows": rows,
                            "command": " ".join(sys.argv)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
