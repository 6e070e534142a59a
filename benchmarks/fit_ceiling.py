"""The fit test: how well an encoding can fit a fixed set of its own training pairs.

An encoding (``PatchConfig`` overrides, and optionally the backbone's widths) is trained on a
fixed set of patch pairs of a few development scenes, backbone then embedder as ``yoho train``
does, each stage for as long as the top-1 matching recall on those same patch pairs keeps
rising (the rate halves at every epoch without a gain; the stage ends after ``--patience``
halvings without one, or at ``--max-epochs``). Its ceiling is that top-1: an encoding that
cannot fit its own training pairs has nothing more to give a longer schedule or more data.
Beside it, every epoch, the same figure on fresh patches of the same fragment pairs and on a
held-out scene, so the gap between fitting and generalising shows too.

    python benchmarks/fit_ceiling.py --data ../shared/data --name today \\
        --out benchmarks/results/fit_ceiling/today.json
    python benchmarks/fit_ceiling.py --data ../shared/data --name orbits3-kappa24 \\
        --patch '{"n_orbits": 3, "kappa": 24}' --out benchmarks/results/fit_ceiling/orbits3-kappa24.json

Top-1 is the fraction of patch pairs whose target descriptor's nearest source descriptor is its
own, within groups of 256 patch pairs (as ``yoho.train.trainer.evaluate``); the coarse rotation
accuracy is that of the group features' best of the 60 permutations. Scenes are picked by
position in the sorted list of the data's scenes (``--train-scenes``, ``--held-out``), never by
name. Seeded: the same arguments give the same figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from common import write_report
from evidence.harness import find_registration_root
from yoho.errors import InputError
from yoho.io import check_writable
from yoho.train import DESCRIPTOR_LOSSES

DEFAULT_PATCH = {"channels": ["density", "normal_incidence", "normal_alignment"]}  # the shipped encoding's overrides
GROUP = 256  # patch pairs per top-1 group, as in training's validation


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--name", required=True, help="the encoding's label in the report (what changed)")
    ap.add_argument("--patch", default=json.dumps(DEFAULT_PATCH),
                    help="PatchConfig overrides as JSON (default: the shipped encoding's)")
    ap.add_argument("--arch", default="{}", help="DEFAULT_ARCH overrides as JSON, e.g. '{\"backbone\": [256]}'")
    ap.add_argument("--train-scenes", type=int, nargs="+", default=[0, 1],
                    help="positions in the sorted scene list of the scenes that train (default 0 1)")
    ap.add_argument("--held-out", type=int, default=-1, help="position of the held-out scene (default the last)")
    ap.add_argument("--patch-pairs", type=int, default=20000, help="the fixed training patch pairs")
    ap.add_argument("--check-pairs", type=int, default=4096, help="patch pairs each top-1 is read on")
    ap.add_argument("--max-epochs", type=int, nargs=2, default=[12, 12], metavar=("BACKBONE", "EMBEDDER"))
    ap.add_argument("--patience", type=int, default=2, help="halvings of the rate without a gain that end a stage")
    ap.add_argument("--descriptor-loss", choices=DESCRIPTOR_LOSSES, default="paper",
                    help="the descriptor loss l1 (yoho.train.DESCRIPTOR_LOSSES; default paper, as shipped)")
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    try:
        args.patch_overrides = json.loads(args.patch)
        args.arch_overrides = json.loads(args.arch)
    except json.JSONDecodeError as exc:
        ap.error(f"--patch / --arch must be JSON objects ({exc})")
    if args.patch_pairs < GROUP or args.check_pairs < GROUP:
        ap.error(f"--patch-pairs and --check-pairs must be at least {GROUP}")
    return args


def top1(model, data: dict, n: int, stage: int) -> dict:
    """Top-1 and coarse-rotation accuracy on the first ``n`` patch pairs of ``data``, of the
    backbone's G-averaged f0 (stage 0) or the embedder's descriptor (stage 1)."""
    import torch

    from yoho.train.trainer import rotation_scores

    model.eval()
    hits, coarse = [], []
    with torch.no_grad():
        for s in range(0, min(n, len(data["g"])) - GROUP + 1, GROUP):
            f0_p = model.backbone(data["hist_p"][s:s + GROUP])
            f0_q = model.backbone(data["hist_q"][s:s + GROUP])
            if stage == 0:
                fn = torch.nn.functional.normalize
                d_p, d_q, f_p, f_q = fn(f0_p.mean(1), dim=-1), fn(f0_q.mean(1), dim=-1), fn(f0_p, dim=-1), fn(f0_q, dim=-1)
            else:
                f_p, d_p = model.embedder(f0_p)
                f_q, d_q = model.embedder(f0_q)
            nn_idx = torch.cdist(d_q, d_p).argmin(dim=1)
            hits.append((nn_idx == torch.arange(GROUP)).float().mean().item())
            coarse.append((rotation_scores(f_q, f_p).argmax(dim=1) == data["g"][s:s + GROUP]).float().mean().item())
    model.train()
    return {"top1": round(float(np.mean(hits)), 4), "coarse": round(float(np.mean(coarse)), 4)}


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        check_writable(args.out, make_parent=True)
        from yoho.features import PatchConfig

        patch = PatchConfig(**{**args.patch_overrides})
        root = find_registration_root(Path(args.data))
    except (InputError, ValueError, TypeError) as exc:
        print(f"fit_ceiling: {exc}", file=sys.stderr)
        return 2
    import dataclasses

    import torch

    from yoho.datasets import load_benchmark
    from yoho.pipeline import YohoConfig
    from yoho.train.models import DEFAULT_ARCH, YohoModel
    from yoho.train.sources import threedmatch_pairs
    from yoho.train.trainer import _stage_loss, _tensors, check_arch, sample_patch_pairs

    check_arch(args.arch_overrides)
    scenes = sorted({s.name for b in ("3DMatch", "3DLoMatch") for s in load_benchmark(root, b).scenes})
    try:
        train_names = [scenes[k] for k in args.train_scenes]
        held_name = scenes[args.held_out]
    except IndexError:
        print(f"fit_ceiling: the data has {len(scenes)} scenes; positions out of range", file=sys.stderr)
        return 2
    if held_name in train_names:
        print(f"fit_ceiling: the held-out scene {held_name} also trains", file=sys.stderr)
        return 2
    t0 = time.time()
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    ycfg = YohoConfig(patch_reference=patch)
    train_pairs = threedmatch_pairs(root, train_names)
    held_pairs = threedmatch_pairs(root, [held_name])
    per_pair = int(np.ceil(1.5 * args.patch_pairs / len(train_pairs)))
    raw = sample_patch_pairs(train_pairs, per_pair, ycfg, rng)
    pick = np.sort(rng.permutation(len(raw["R_gt"]))[:args.patch_pairs])
    train = _tensors({k: v[pick] for k, v in raw.items()})
    mix = torch.as_tensor(rng.permutation(len(pick)))  # groups mix scenes and fragment pairs
    train = {k: v[mix] for k, v in train.items()}
    check_per_pair = max(4, int(np.ceil(2 * args.check_pairs / len(train_pairs))))
    fresh = _tensors(sample_patch_pairs(train_pairs, check_per_pair, ycfg, np.random.default_rng(args.seed + 1)))
    mix = torch.as_tensor(np.random.default_rng(args.seed + 3).permutation(len(fresh["g"])))
    fresh = {k: v[mix] for k, v in fresh.items()}
    held = _tensors(sample_patch_pairs(held_pairs, max(4, int(np.ceil(2 * args.check_pairs / len(held_pairs)))), ycfg,
                                       np.random.default_rng(args.seed + 2)))
    mix = torch.as_tensor(np.random.default_rng(args.seed + 4).permutation(len(held["g"])))
    held = {k: v[mix] for k, v in held.items()}
    sample_s = time.time() - t0
    short = [f"{what} {len(d['g'])}" for what, d in (("training", train), ("fresh", fresh), ("held-out", held))
             if len(d["g"]) < min(args.check_pairs, args.patch_pairs if what == "training" else args.check_pairs)]
    if short:
        print(f"fit_ceiling: too few usable patch pairs ({', '.join(short)}); lower --patch-pairs / --check-pairs",
              file=sys.stderr)
        return 2
    print(f"{args.name}: {len(train['g'])} training patch pairs of {len(train_pairs)} fragment pairs "
          f"({', '.join(train_names)}); {len(fresh['g'])} fresh, {len(held['g'])} held out ({held_name}); "
          f"{patch.bin_features} values a bin; sampled in {sample_s:.0f} s", flush=True)
    arch = {**DEFAULT_ARCH, **args.arch_overrides, "bin_features": patch.bin_features,
            "patch": dataclasses.asdict(patch)}
    model = YohoModel(arch)
    history = []
    stages = {}
    for stage, (name, module) in enumerate((("backbone", model.backbone), ("embedder", model.embedder))):
        for part in (model.backbone, model.embedder, model.regressor):
            part.requires_grad_(part is module)
        opt = torch.optim.Adam(module.parameters(), lr=args.lr)
        lr, best, misses, best_state = args.lr, -1.0, 0, None
        t_stage = time.time()
        for epoch in range(args.max_epochs[stage]):
            model.train()
            if stage == 1:
                model.backbone.eval()
            order = np.random.default_rng([args.seed, stage, epoch]).permutation(len(train["g"]))
            losses = []
            for s in range(0, len(order) - 127, 128):
                batch = {k: v[torch.as_tensor(order[s:s + 128])] for k, v in train.items()}
                loss = _stage_loss(stage, model, batch, loss=args.descriptor_loss)
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(loss.item())
            entry = {"stage": name, "epoch": epoch + 1, "lr": lr, "loss": round(float(np.mean(losses)), 4),
                     "fit": top1(model, train, args.check_pairs, stage),
                     "fresh": top1(model, fresh, args.check_pairs, stage),
                     "held_out": top1(model, held, args.check_pairs, stage),
                     "elapsed_s": round(time.time() - t0, 1)}
            history.append(entry)
            print(json.dumps(entry), flush=True)
            if entry["fit"]["top1"] > best + 0.002:
                best, misses = entry["fit"]["top1"], 0
                best_state = {k: v.clone() for k, v in module.state_dict().items()}
            else:
                misses += 1
                if misses > args.patience:
                    break
                lr *= 0.5
                for group in opt.param_groups:
                    group["lr"] = lr
        module.load_state_dict(best_state)  # the stage's best fit goes on to the next stage
        best_entry = max((h for h in history if h["stage"] == name), key=lambda h: h["fit"]["top1"])
        stages[name] = {"ceiling": best_entry["fit"], "at_epoch": best_entry["epoch"],
                        "fresh": best_entry["fresh"], "held_out": best_entry["held_out"],
                        "best_held_out": max(h["held_out"]["top1"] for h in history if h["stage"] == name),
                        "epochs": sum(h["stage"] == name for h in history),
                        "seconds": round(time.time() - t_stage, 1)}
        print(f"{args.name} {name}: ceiling {best_entry['fit']['top1']:.3f} at epoch {best_entry['epoch']}, "
              f"fresh {best_entry['fresh']['top1']:.3f}, held out {best_entry['held_out']['top1']:.3f}", flush=True)
    report = {"name": args.name, "patch": dataclasses.asdict(patch), "arch": args.arch_overrides,
              "descriptor_loss": args.descriptor_loss,
              "train_scenes": train_names, "held_out_scene": held_name,
              "n_train_patch_pairs": int(len(train["g"])), "n_fresh": int(len(fresh["g"])),
              "n_held_out": int(len(held["g"])), "check_pairs": args.check_pairs, "seed": args.seed,
              "stages": stages, "history": history, "sample_seconds": round(sample_s, 1),
              "total_seconds": round(time.time() - t0, 1),
              "command": "python benchmarks/fit_ceiling.py " + " ".join(sys.argv[1:] if argv is None else argv)}
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
