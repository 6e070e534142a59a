"""Cheap screening of a training change: a short `yoho train` schedule on one fold.

Trains with one development scene held out and prints the held-out validation figures
(top-1 matching in groups of 256, coarse-rotation accuracy, residual rotation error) after
each stage. Overrides of TrainConfig are given as JSON, e.g.

    python benchmarks/screens/screen.py --data ../shared/data --val-scene SCENE --epochs 3 0 0 \
        --set '{"patch": {"channels": ["density", "normal_incidence"]}}' --out /tmp/screen.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from yoho.errors import InputError
from yoho.io import check_writable
from yoho.train.trainer import TrainConfig, train


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--val-scene", required=True)
    ap.add_argument("--epochs", type=int, nargs=3, default=[3, 0, 0])
    ap.add_argument("--set", default="{}", help="JSON overrides of TrainConfig fields")
    ap.add_argument("--weights-out", default="/tmp/yoho_screen_weights.npz")
    ap.add_argument("--out", required=True, help="JSON log")
    args = ap.parse_args(argv)
    try:  # the settings and the output folders, before the training
        overrides = json.loads(args.set)
        cfg = TrainConfig(data_root=args.data, out=args.weights_out, val_scene=args.val_scene,
                          epochs=tuple(args.epochs), **overrides)
    except (ValueError, TypeError) as exc:
        ap.error(f"--set {args.set}: {exc}")
    try:
        for flag, path in (("--out", args.out), ("--weights-out", args.weights_out)):
            check_writable(path, flag, make_parent=True)
    except InputError as exc:
        ap.error(str(exc))
    result = train(cfg, lambda m: print(m, flush=True))
    result["overrides"] = overrides
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
