"""``yoho train``: the three networks on the real data (the train extra); ``yoho make-scenes``:
the generated training scenes (re-scans and procedural rooms; the baselines extra)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from yoho.cli.options import positive_float, positive_int
from yoho.errors import InputError
from yoho.train import DESCRIPTOR_LOSSES
from yoho.train.sources import GENERATED_KINDS


def _cmd_train(args) -> int:
    try:
        from yoho.features import PatchConfig
        from yoho.train.trainer import TrainConfig, train
    except ImportError as exc:
        raise InputError(f"training needs the train extra (pip install 'yoho[train]'): {exc}") from exc
    if args.generated and not (Path(args.generated) / "fragments").is_dir():
        raise InputError(f"--generated {args.generated}: not a yoho make-scenes folder (no fragments/)")
    if args.generated_only and not args.generated:
        raise InputError("--generated-only needs --generated (the scenes to pre-train on)")
    if args.generated_pairs_per_scene and not args.generated:
        raise InputError("--generated-pairs-per-scene needs --generated (the scenes it draws from)")
    if args.init and not Path(args.init).is_file():
        raise InputError(f"--init {args.init}: checkpoint not found (the .pt written beside a trained .npz)")
    if args.time_limit is not None and not args.time_limit > 0:
        raise InputError(f"--time-limit must be > 0 minutes, got {args.time_limit}")
    try:
        cfg = TrainConfig(data_root=args.data, out=args.out, val_scene=args.val_scene, seed=args.seed,
                          quick=args.quick, generated=args.generated or "",
                          generated_kinds=tuple(args.generated_kinds), use_match=not args.generated_only,
                          use_rgbd=not args.generated_only, use_bunny=not args.generated_only, init=args.init or "",
                          descriptor_loss=args.descriptor_loss)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if args.epochs:
        cfg.epochs = tuple(args.epochs)
    if args.patches_per_pair:
        cfg.patches_per_pair = args.patches_per_pair
    if args.decay_every:
        if len(args.decay_every) not in (1, 3):
            raise InputError(f"--decay-every takes one value or three (backbone, embedder, regressor), "
                             f"got {len(args.decay_every)}")
        # one value stays a number, so that a recipe of one value keeps its hash
        cfg.decay_every = args.decay_every[0] if len(args.decay_every) == 1 else tuple(args.decay_every)
    if args.lr:
        cfg.lr = tuple(args.lr)
    if args.generated_pairs_per_scene:
        cfg.generated_pairs_per_scene = args.generated_pairs_per_scene
    if args.context_scale:
        cfg.patch = {**cfg.patch, "context_radius": args.context_scale[0], "context_voxel": args.context_scale[1]}
        try:
            fine = PatchConfig(**cfg.patch)
        except ValueError as exc:
            raise InputError(f"--context-scale: {exc}") from None
        if not (fine.context_radius > fine.radius and fine.context_voxel >= fine.support_voxel):
            raise InputError(f"--context-scale {args.context_scale[0]} {args.context_scale[1]}: the coarse scale "
                             f"needs a radius over the patch's {fine.radius} m and a grid of at least its "
                             f"{fine.support_voxel} m")
    log_file = open(args.log, "a" if args.resume else "w") if args.log else None

    def log(msg: str) -> None:
        print(msg, flush=True, file=sys.stderr if args.json else sys.stdout)
        if log_file:
            log_file.write(msg + "\n")
            log_file.flush()

    result = train(cfg, log, resume=args.resume, time_limit_s=None if args.time_limit is None else 60 * args.time_limit)
    if result.get("stopped"):
        print(f"stopped; continue with the same command and --resume ({result['resume']})")
    if args.json:
        print(json.dumps({k: v for k, v in result.items() if k != "history"}, indent=1))
    if args.log:
        log_file.close()
        Path(args.log).with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    return 0


def _cmd_make_scenes(args) -> int:
    from yoho.io import make_folder
    from yoho.train.generate import make_scenes

    if args.rescans < 0 or args.rooms < 0:
        raise InputError("--rescans and --rooms must be >= 0")
    out = make_folder(args.out, "--out")
    summaries = make_scenes(args.data, out, seed=args.seed, rescans=args.rescans, rooms=args.rooms,
                            rooms_fragments=args.room_fragments, scenes=args.scenes, workers=args.workers)
    frags = sum(s["fragments"] for s in summaries)
    pairs = sum(s["3DMatch_pairs"] + s["3DLoMatch_pairs"] for s in summaries)
    print(f"{len(summaries)} scenes, {frags} fragments, {pairs} pairs under {out}")
    return 0


def add_parser(sub) -> None:
    m = sub.add_parser("make-scenes", help="make the generated training scenes (needs the baselines extra)",
                       description="Scan the development scenes under DATA again along new trajectories, and "
                                   "procedural rooms, with a virtual depth camera; write them in the 3DMatch "
                                   "layout under OUT (a cache: scenes already made are kept). Seeded.")
    m.add_argument("--data", required=True, help="folder holding the datasets (e.g. ../shared/data)")
    m.add_argument("--out", required=True, help="the cache folder to fill (e.g. ~/.cache/yoho/scenes)")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--rescans", type=int, default=3, help="new scans of each development scene")
    m.add_argument("--rooms", type=int, default=24, help="procedural rooms")
    m.add_argument("--room-fragments", type=positive_int, default=30, help="fragments per procedural room")
    m.add_argument("--scenes", nargs="*", default=None, help="re-scan only these development scenes")
    m.add_argument("--workers", type=positive_int, default=1,
                   help="processes making scenes side by side (default 1); the scenes do not depend on it")
    m.set_defaults(handler=_cmd_make_scenes)

    p = sub.add_parser("train", help="train the YOHO networks (needs the train extra)",
                       description="Train backbone, embedder and regressor in turn on the real data "
                                   "under DATA (3DMatch-layout fragments, fused RGB-D frames, bunny scans).")
    p.add_argument("--data", required=True, help="folder holding the datasets (e.g. ../shared/data)")
    p.add_argument("--out", required=True, help="output weights .npz")
    p.add_argument("--val-scene", default=None, help="3DMatch scene held out for validation")
    p.add_argument("--epochs", type=positive_int, nargs=3, default=None,
                   help="epochs per stage (default: 1 1 1; the shipped recipe trains 2 2 2)")
    p.add_argument("--patches-per-pair", type=positive_int, default=None,
                   help="patch pairs drawn from each fragment pair (default: 384, the shipped recipe's)")
    p.add_argument("--decay-every", type=positive_float, nargs="+", default=None, metavar="EPOCHS",
                   help="the learning rate halves this often, in epochs of its stage: one value, or three "
                        "(backbone, embedder, regressor) (default: 0.5; the shipped recipe halves it every 1.0)")
    p.add_argument("--generated", default=None,
                   help="a yoho make-scenes folder whose scenes join the training pairs")
    p.add_argument("--generated-pairs-per-scene", type=positive_int, default=None, metavar="N",
                   help="at most N pairs of each generated scene train, an even stride through its pairs "
                        "(default: all; the shipped recipe takes 24)")
    p.add_argument("--generated-kinds", nargs="+", default=list(GENERATED_KINDS), choices=GENERATED_KINDS,
                   help="which of the generated scenes train (default: all; 'room' alone holds no development "
                        "scene, so one pre-training on it serves every fold)")
    p.add_argument("--generated-only", action="store_true",
                   help="a pre-training stage: only the generated scenes train; the 3DMatch-layout pairs "
                        "validate (the held-out scene's, or all of them), the RGB-D and bunny pairs are left out")
    p.add_argument("--init", default=None,
                   help="start from this checkpoint (the .pt written beside every trained .npz): fine-tuning "
                        "after a pre-training stage")
    p.add_argument("--time-limit", type=float, default=None, metavar="MINUTES",
                   help="stop after the first epoch that ends past this many minutes; --resume continues")
    p.add_argument("--resume", action="store_true",
                   help="continue a stopped training from the state beside --out (OUT.resume.pt); the "
                        "epochs of the stage under way, and of later ones, may differ from the stopped run's")
    p.add_argument("--lr", type=positive_float, nargs=3, default=None, metavar=("BACKBONE", "EMBEDDER", "REGRESSOR"),
                   help="Adam's starting rate of each stage (default 2e-3 2e-3 2e-3)")
    p.add_argument("--descriptor-loss", choices=DESCRIPTOR_LOSSES, default="paper",
                   help="the descriptor loss: the paper's formula, or the authors' code's margin on squared "
                        "distances to the hardest negative (TRAINING.md)")
    p.add_argument("--context-scale", type=positive_float, nargs=2, default=None, metavar=("RADIUS", "VOXEL"),
                   help="a second, coarse patch scale: each keypoint's support within RADIUS metres on a VOXEL-metre "
                        "grid, binned beside the fine one (the two-scale recipe: 0.6 0.1; default: none)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="a tiny run (about a minute), for tests")
    p.add_argument("--log", default=None, help="write the log here (and a .json summary beside it)")
    p.add_argument("--json", action="store_true", help="print the final summary as JSON")
    p.set_defaults(handler=_cmd_train)
