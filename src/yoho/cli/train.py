"""``yoho train``: the three networks on the real data (the train extra)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from yoho.cli.options import positive_int
from yoho.errors import InputError


def _cmd_train(args) -> int:
    try:
        from yoho.train.trainer import TrainConfig, train
    except ImportError as exc:
        raise InputError(f"training needs the train extra (pip install 'yoho[train]'): {exc}") from exc
    cfg = TrainConfig(data_root=args.data, out=args.out, val_scene=args.val_scene, seed=args.seed,
                      quick=args.quick)
    if args.epochs:
        cfg.epochs = tuple(args.epochs)
    log_file = open(args.log, "w") if args.log else None

    def log(msg: str) -> None:
        print(msg, flush=True, file=sys.stderr if args.json else sys.stdout)
        if log_file:
            log_file.write(msg + "\n")
            log_file.flush()

    result = train(cfg, log)
    if args.json:
        print(json.dumps({k: v for k, v in result.items() if k != "history"}, indent=1))
    if args.log:
        log_file.close()
        Path(args.log).with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("train", help="train the YOHO networks (needs the train extra)",
                       description="Train backbone, embedder and regressor in turn on the real data "
                                   "under DATA (3DMatch-layout fragments, fused RGB-D frames, bunny scans).")
    p.add_argument("--data", required=True, help="folder holding the datasets (e.g. ../shared/data)")
    p.add_argument("--out", required=True, help="output weights .npz")
    p.add_argument("--val-scene", default=None, help="3DMatch scene held out for validation")
    p.add_argument("--epochs", type=positive_int, nargs=3, default=None, help="epochs per stage")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="a tiny run (about a minute), for tests")
    p.add_argument("--log", default=None, help="write the log here (and a .json summary beside it)")
    p.add_argument("--json", action="store_true", help="print the final summary as JSON")
    p.set_defaults(handler=_cmd_train)
