"""``yoho train``: build patch pairs from real data and train backbone, embedder, regressor.

Stages, in the paper's order (each one frozen before the next):

1. backbone phi: batch-hard loss l1 on the G-averaged f0 plus the rotation loss l2 on f0;
2. group feature embedder: l_d = lambda * l1(d) + l2(f_l), lambda = 5 (paper);
3. rotation residual regressor: quaternion L2 between predicted and true residual
   R_eps+ = R_gt g+^T, with the source features aligned by the true coarse rotation g+.

Every patch pair gets independent uniform random rotations of its two patches.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from yoho import group as G
from yoho.datasets import find_bunny_scans
from yoho.features import (PatchConfig, encode_patches, extract_patches, point_invariants, support_cloud,
                           usable_patches)
from yoho.geometry import apply_transform, matrix_to_quaternion, random_rotations
from yoho.pipeline import YohoConfig
from yoho.pointops import voxel_downsample
from yoho.train import DESCRIPTOR_LOSSES
from yoho.train.models import DEFAULT_ARCH, MULTIPLICATION_T, YohoModel, export_weights
from yoho.train.sources import (GENERATED_KINDS, FragmentPair, bunny_pairs, generated_pairs, icp_shifts_from_truth,
                                rgbd_pairs, threedmatch_pairs)

LAMBDA_DESCRIPTOR = 5.0
TRIPLET_MARGIN = 0.3  # squared distance between unit descriptors (the authors' code)


@dataclass
class TrainConfig:
    data_root: str
    out: str
    val_scene: str | None = None  # a 3DMatch scene kept out for validation (None: train on all)
    # Patch pairs drawn once per fragment pair, each seen once per epoch. The more-pairs round: 384 with
    # one epoch a stage (the steps of 128 x 3 epochs) beat 128 x 3 on 3DLoMatch and tied on
    # 3DMatch, over both folds (TRAINING.md).
    patches_per_pair: int = 384
    keypoint_jitter: float = 0.0  # metres: q is any target grid point this close to the aligned p
    # Fragment pairs per batch. 0: a batch is drawn from all patch pairs at random, so nearly every
    # negative is another scene or scan. k > 0: each batch holds batch_size / k patch pairs of each
    # of k fragment pairs, so most negatives are other places of the same two scans, as at test
    # time (harder negatives).
    batch_pairs: int = 0
    # Metres: two patch pairs of one fragment pair whose keypoints are closer than this are not
    # each other's negatives (a match that near counts as correct at test time). 0: no exclusion.
    negative_radius: float = 0.0
    # Metres; > 0: training pairs whose ICP started at the ground truth moves the source by more
    # than this (RMS, :func:`yoho.train.sources.icp_shifts_from_truth`) are dropped as label
    # noise. 0: every pair is kept. Validation pairs are never dropped.
    max_icp_shift: float = 0.0
    # A `yoho make-scenes` folder (yoho.train.generate): its scenes' pairs join the training
    # pairs, less the re-scans of the held-out scene. "": none.
    generated: str = ""
    generated_pairs_per_scene: int = 0  # at most this many pairs of each generated scene (0: all)
    # The kinds of generated scenes that train: "rescan" (of the development scenes), "room"
    # (procedural rooms, which hold no development scene: one pre-training serves every fold).
    generated_kinds: tuple[str, ...] = GENERATED_KINDS
    # False: the 3DMatch-layout pairs of data_root do not train (a pre-training stage on the
    # generated scenes); they validate instead, the held-out scene's or, without one, all.
    use_match: bool = True
    # A checkpoint (.pt, written beside every trained .npz) whose weights this training starts
    # from: fine-tuning after a pre-training stage. "": from scratch.
    init: str = ""
    val_patches_per_pair: int = 48
    epochs: tuple[int, int, int] = (1, 1, 1)
    batch_size: int = 128
    lr: tuple[float, float, float] = (2e-3, 2e-3, 2e-3)
    # epochs; the rate halves this often (paper: x0.5 every 1.8-3 epochs; here 3x larger epochs):
    # one value for every stage, or three (backbone, embedder, regressor)
    decay_every: float | tuple[float, float, float] = 0.5
    seed: int = 0
    quick: bool = False
    use_rgbd: bool = True
    use_bunny: bool = True
    arch: dict = field(default_factory=dict)  # overrides of models.DEFAULT_ARCH
    # overrides of features.PatchConfig; normal channels chosen by validation (TRAINING.md)
    patch: dict = field(default_factory=lambda: {"channels": ["density", "normal_incidence", "normal_alignment"]})
    descriptor_loss: str = "paper"  # one of DESCRIPTOR_LOSSES

    def __post_init__(self):
        if self.descriptor_loss not in DESCRIPTOR_LOSSES:
            raise ValueError(f"descriptor_loss must be one of {', '.join(DESCRIPTOR_LOSSES)}, got {self.descriptor_loss!r}")
        PatchConfig(**self.patch)  # a bad patch setting fails here (ValueError / TypeError), before the work
        self.generated_kinds = tuple(self.generated_kinds)
        unknown = set(self.generated_kinds) - set(GENERATED_KINDS)
        if unknown or not self.generated_kinds:
            raise ValueError(f"generated_kinds must be some of {', '.join(GENERATED_KINDS)}, got "
                             f"{', '.join(self.generated_kinds) or 'none'}")
        stage_decay(self.decay_every, 0)  # a bad schedule fails here, before the work
        if not self.max_icp_shift >= 0:
            raise ValueError(f"max_icp_shift must be >= 0 metres, got {self.max_icp_shift}")
        check_arch(self.arch)


def stage_decay(decay_every, stage: int) -> float:
    """The epochs between halvings of the rate in ``stage`` (0 backbone, 1 embedder, 2
    regressor) from ``TrainConfig.decay_every``: one number for every stage, or one a stage.
    ValueError for a count other than 1 or 3, or a value that is not > 0."""
    values = list(decay_every) if isinstance(decay_every, (list, tuple)) else [decay_every]
    if len(values) not in (1, 3) or not all(isinstance(v, (int, float)) and v > 0 for v in values):
        raise ValueError(f"decay_every must be one number of epochs > 0, or three (one a stage), got {decay_every!r}")
    return float(values[0] if len(values) == 1 else values[stage])


# What an ``arch`` override may set: counts (>= 1, or >= 0 where 0 switches a part off) and
# lists of layer widths. bin_features and patch follow from ``patch``, not from ``arch``.
ARCH_COUNTS = {"n0": 1, "embedder_layers": 1, "regressor_channels": 1, "regressor_projection": 0}
ARCH_WIDTHS = ("backbone", "regressor_mlp", "point_mlp", "point_net")


def check_arch(arch) -> None:
    """ValueError / TypeError, before any work, for an ``arch`` override the model cannot take
    (an unknown key, a count below its least, a width list that is not of positive ints)."""
    if not isinstance(arch, dict):
        raise TypeError(f"arch must be a JSON object of overrides of {', '.join(DEFAULT_ARCH)}, got {arch!r}")
    unknown = sorted(set(arch) - set(ARCH_COUNTS) - set(ARCH_WIDTHS))
    if unknown:
        raise ValueError(f"arch: unknown {', '.join(unknown)} (it may set {', '.join([*ARCH_COUNTS, *ARCH_WIDTHS])}; "
                         "bin_features follows from patch)")
    for key, least in ARCH_COUNTS.items():
        v = arch.get(key, least)
        if isinstance(v, bool) or not isinstance(v, int) or v < least:
            raise ValueError(f"arch: {key} must be an integer >= {least}, got {v!r}")
    for key in ARCH_WIDTHS:
        v = arch.get(key, [1])
        if not isinstance(v, list) or not all(isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in v):
            raise ValueError(f"arch: {key} must be a list of layer widths (integers >= 1), got {v!r}")


def _prepare(points, cfg: YohoConfig):
    down = voxel_downsample(points, cfg.voxel_size)
    return down, cKDTree(down), support_cloud(down, cfg.patch)


def sample_patch_pairs(pairs: list[FragmentPair], per_pair: int, cfg: YohoConfig,
                       rng: np.random.Generator, jitter: float = 0.0) -> dict[str, np.ndarray]:
    """Corresponding patches (source p, target q) with random rotations and their GT rotation.

    p is a random point of the source grid; q is a target grid point within ``jitter`` (metres)
    of the aligned p, drawn at random among those (the nearest one when ``jitter`` is 0), so
    that, as at test time, the two keypoints need not be the same surface point.

    Returns arrays: hist_p, hist_q (P, 60, F) float32 (for the points encoding the patch points,
    (P, K, 12): :func:`yoho.features.point_inputs`), R_gt (P, 3, 3) with
    q-patch = R_gt p-patch, pair (P,) int64 (the index of each patch pair's fragment pair in
    ``pairs``) and position (P, 3) float32 (its source keypoint in the target frame, metres).
    With learned channels, hist_* hold the fixed channels only, and for each side s the
    rotated patches' offsets_s (P, K, 3) float32, valid_s (P, K) and point invariants
    invariants_s (P, K, 5) float32 let the model bin the learned ones
    (:meth:`yoho.train.models.YohoModel.histograms`).
    """
    prepared: dict[int, tuple] = {}
    learned = cfg.patch.learned_channels > 0
    fixed = dataclasses.replace(cfg.patch, learned_channels=0)
    out: dict[str, list] = {}

    def add(key, value):
        out.setdefault(key, []).append(value)

    for pair_index, pair in enumerate(pairs):
        for arr in (pair.source, pair.target):
            if id(arr) not in prepared:
                prepared[id(arr)] = _prepare(arr, cfg)
        s_down, _, s_sup = prepared[id(pair.source)]
        t_down, t_down_tree, t_sup = prepared[id(pair.target)]
        cand = s_down[rng.choice(len(s_down), size=min(len(s_down), per_pair * 6), replace=False)]
        aligned = apply_transform(pair.T_target_source, cand)
        if jitter > 0:
            dist, idx = t_down_tree.query(aligned, k=8, distance_upper_bound=jitter)
            near = np.isfinite(dist)
            pick = np.argmax(rng.random(near.shape) * near, axis=1)  # a random valid neighbour
            ok = near[np.arange(len(cand)), pick]
            idx = idx[np.arange(len(cand)), pick]
        else:
            dist, idx = t_down_tree.query(aligned)
            ok = dist < cfg.voxel_size
        if ok.sum() < 4:
            continue
        pat_p = extract_patches(s_sup, cand[ok], cfg.patch)
        pat_q = extract_patches(t_sup, t_down[idx[ok]], cfg.patch)
        keep = (usable_patches(pat_p.offsets, pat_p.valid, cfg.planarity_min)
                & usable_patches(pat_q.offsets, pat_q.valid, cfg.planarity_min))
        keep = np.flatnonzero(keep)[:per_pair]
        if len(keep) == 0:
            continue
        n = len(keep)
        r_a = random_rotations(n, rng)
        r_b = random_rotations(n, rng)
        for side, pat, rot in (("p", pat_p, r_a), ("q", pat_q, r_b)):
            rotated = pat.take(keep).rotated(rot)
            add(f"hist_{side}", encode_patches(rotated, fixed))
            if learned:
                add(f"offsets_{side}", rotated.offsets)
                add(f"valid_{side}", rotated.valid)
                add(f"invariants_{side}", point_invariants(rotated, cfg.patch))
        add("R_gt", r_b @ pair.T_target_source[:3, :3] @ np.transpose(r_a, (0, 2, 1)))
        add("pair", np.full(n, pair_index, np.int64))
        add("position", aligned[ok][keep].astype(np.float32))
    return {k: np.concatenate(v) for k, v in out.items()}


# ---------------------------------------------------------------- losses

def batch_hard_loss(d: torch.Tensor, d_pos: torch.Tensor, not_negative: torch.Tensor | None = None) -> torch.Tensor:
    """Paper eq. (l1): (e^{|d-d+|} - min_neg e^{|d-d-|}) / (e^{|d-d+|} + sum_neg e^{|d-d-|}).

    d, d_pos: (B, D) descriptors of the two sides, row i of each a positive pair.
    not_negative: optional (B, B) bool, True where column j is no negative of row i (besides
    the diagonal, which never is).
    """
    dist = torch.cdist(d, d_pos)  # (B, B); diagonal are positives
    pos = torch.diagonal(dist)
    eye = torch.eye(len(d), dtype=torch.bool)
    if not_negative is not None:
        eye = eye | not_negative
    e_pos = torch.exp(pos)
    e_neg = torch.exp(dist.masked_fill(eye, float("inf")))
    e_neg_sum = torch.exp(dist).masked_fill(eye, 0.0).sum(dim=1)
    return ((e_pos - e_neg.min(dim=1).values) / (e_pos + e_neg_sum)).mean()


def triplet_loss(d: torch.Tensor, d_pos: torch.Tensor, not_negative: torch.Tensor | None = None,
                 margin: float = TRIPLET_MARGIN) -> torch.Tensor:
    """The descriptor loss of the authors' code: mean over rows of
    max(0, |d_i - d+_i|^2 - min_j |d_i - d+_j|^2 + margin), j over the negatives of row i.

    Unlike :func:`batch_hard_loss`, whose sum over all negatives in the denominator scales its
    gradient down by about the batch size, every row that breaks the margin pulls with a
    gradient of order one.

    d, d_pos: (B, D) unit descriptors of the two sides, row i of each a positive pair.
    not_negative: optional (B, B) bool, True where column j is no negative of row i (besides
    the diagonal, which never is).
    """
    sq = (2.0 - 2.0 * d @ d_pos.T).clamp(min=0.0)  # (B, B) squared distances of unit vectors
    eye = torch.eye(len(d), dtype=torch.bool)
    if not_negative is not None:
        eye = eye | not_negative
    hardest = sq.masked_fill(eye, float("inf")).min(dim=1).values
    return torch.clamp(torch.diagonal(sq) - hardest + margin, min=0.0).mean()


def descriptor_loss(kind: str, d: torch.Tensor, d_pos: torch.Tensor,
                    not_negative: torch.Tensor | None = None) -> torch.Tensor:
    """l1 of the kind named in DESCRIPTOR_LOSSES; arguments as :func:`batch_hard_loss`."""
    return (triplet_loss if kind == "triplet" else batch_hard_loss)(d, d_pos, not_negative)


def rotation_scores(f_q: torch.Tensor, f_p: torch.Tensor) -> torch.Tensor:
    """(B, 60) <f_q, P_m f_p> for every group element m."""
    gram = torch.einsum("bgc,bhc->bgh", f_q, f_p)
    rows = torch.arange(60)[:, None]
    return gram[:, rows, MULTIPLICATION_T].sum(dim=1)


def rotation_loss(f_q: torch.Tensor, f_p: torch.Tensor, g_true: torch.Tensor) -> torch.Tensor:
    """Paper eq. (l2): cross-entropy of the true coarse rotation over the 60 permutations."""
    return torch.nn.functional.cross_entropy(rotation_scores(f_q, f_p), g_true)


# ---------------------------------------------------------------- training loop

def _tensors(data: dict) -> dict[str, torch.Tensor]:
    g = G.nearest_element(data["R_gt"])
    residual = data["R_gt"] @ np.transpose(G.ROTATIONS[g], (0, 2, 1))
    out = {k: torch.as_tensor(v) for k, v in data.items() if k != "R_gt"}
    out["g"] = torch.as_tensor(g)
    out["q_res"] = torch.as_tensor(matrix_to_quaternion(residual), dtype=torch.float32)
    return out


def _hist(model: YohoModel, batch: dict, side: str) -> torch.Tensor:
    """The backbone input of side "p" or "q": the stored histograms, with the learned channels
    binned here while the point network still trains (see :func:`_bin_learned_channels`)."""
    if f"offsets_{side}" not in batch:
        return batch[f"hist_{side}"]
    return model.histograms(batch[f"hist_{side}"], batch[f"offsets_{side}"], batch[f"valid_{side}"],
                            batch[f"invariants_{side}"])


@torch.no_grad()
def _bin_learned_channels(model: YohoModel, data: dict, chunk: int = 2048) -> None:
    """Once the point network is frozen (after the backbone stage), store the full histograms
    in ``data`` in place and drop the per-point arrays, so later stages read them as before."""
    for side in "pq":
        if f"offsets_{side}" not in data:
            continue
        n = len(data[f"hist_{side}"])
        parts = [_hist(model, {k: v[s:s + chunk] for k, v in data.items()}, side) for s in range(0, n, chunk)]
        data[f"hist_{side}"] = torch.cat(parts)
        for key in ("offsets", "valid", "invariants"):
            del data[f"{key}_{side}"]


def batch_order(pair: np.ndarray, batch_size: int, batch_pairs: int, rng: np.random.Generator) -> list[np.ndarray]:
    """The index batches of one epoch.

    Args:
        pair: (P,) fragment-pair index of every patch pair.
        batch_size: patch pairs per batch (a last, incomplete batch is dropped).
        batch_pairs: 0 for batches drawn from all patch pairs at random; k > 0 for batches made
            of k chunks of batch_size // k patch pairs, each chunk from one fragment pair (a
            fragment pair's patch pairs are cut into chunks, the chunks shuffled over all pairs).

    Returns:
        A list of (batch_size,) int64 index arrays (with k > 0, patch pairs left over after a
        fragment pair's last whole chunk are not used this epoch).
    """
    if batch_pairs <= 0:
        perm = rng.permutation(len(pair))
        return [perm[s:s + batch_size] for s in range(0, len(pair) - batch_size + 1, batch_size)]
    chunk = max(1, batch_size // batch_pairs)
    chunks = []
    for p in np.unique(pair):
        members = rng.permutation(np.flatnonzero(pair == p))
        chunks += [members[s:s + chunk] for s in range(0, len(members) - chunk + 1, chunk)]
    order = rng.permutation(len(chunks))
    per_batch = batch_size // chunk
    return [np.concatenate([chunks[c] for c in order[s:s + per_batch]])
            for s in range(0, len(order) - per_batch + 1, per_batch)]


def near_in_same_pair(batch: dict, radius: float) -> torch.Tensor | None:
    """(B, B) bool: patch pairs of one fragment pair whose keypoints lie within ``radius``
    (metres) of each other; None for radius 0."""
    if radius <= 0:
        return None
    same = batch["pair"][:, None] == batch["pair"][None, :]
    return same & (torch.cdist(batch["position"], batch["position"]) < radius)


def _aligned_inputs(model: YohoModel, batch: dict) -> torch.Tensor:
    with torch.no_grad():
        b = len(batch["hist_p"])
        f0 = model.backbone(torch.cat([_hist(model, batch, "p"), _hist(model, batch, "q")]))
        fl, _ = model.embedder(f0)
        f0_p, f0_q, fl_p, fl_q = f0[:b], f0[b:], fl[:b], fl[b:]
    perm = MULTIPLICATION_T.T[batch["g"]]  # rows of P_g+
    idx = perm[:, :, None]
    f0_pa = torch.gather(f0_p, 1, idx.expand(-1, -1, f0_p.shape[2]))
    fl_pa = torch.gather(fl_p, 1, idx.expand(-1, -1, fl_p.shape[2]))
    return torch.cat([f0_q, fl_q, f0_pa, fl_pa], dim=-1)


def _stage_loss(stage: int, model: YohoModel, batch: dict, negative_radius: float = 0.0,
                loss: str = "paper") -> torch.Tensor:
    """The loss of a stage (0 backbone, 1 embedder, 2 regressor) on one batch; ``loss`` names
    the descriptor loss l1 (DESCRIPTOR_LOSSES)."""
    near = near_in_same_pair(batch, negative_radius) if stage < 2 else None
    if stage == 0:
        f0_p, f0_q = model.backbone(_hist(model, batch, "p")), model.backbone(_hist(model, batch, "q"))
        d_p = torch.nn.functional.normalize(f0_p.mean(1), dim=-1)
        d_q = torch.nn.functional.normalize(f0_q.mean(1), dim=-1)
        fn = torch.nn.functional.normalize
        return (LAMBDA_DESCRIPTOR * descriptor_loss(loss, d_q, d_p, near)
                + rotation_loss(fn(f0_q, dim=-1), fn(f0_p, dim=-1), batch["g"]))
    if stage == 1:
        with torch.no_grad():
            f0_p, f0_q = model.backbone(_hist(model, batch, "p")), model.backbone(_hist(model, batch, "q"))
        fl, d = model.embedder(torch.cat([f0_p, f0_q]))  # one pass for both sides
        b = len(f0_p)
        fl_p, fl_q, d_p, d_q = fl[:b], fl[b:], d[:b], d[b:]
        return LAMBDA_DESCRIPTOR * descriptor_loss(loss, d_q, d_p, near) + rotation_loss(fl_q, fl_p, batch["g"])
    q = model.regressor(_aligned_inputs(model, batch))
    return torch.linalg.norm(q - batch["q_res"], dim=-1).mean()


@torch.no_grad()
def evaluate(model: YohoModel, data: dict[str, torch.Tensor], group_size: int = 256) -> dict:
    """Validation: descriptor top-1 matching recall within groups of ``group_size`` patch
    pairs, coarse-rotation accuracy, and the refined rotation's mean error (degrees)."""
    model.eval()
    n = len(data["g"])
    group_size = max(2, min(group_size, n))
    hits, coarse_ok, rot_err = [], [], []
    for s in range(0, n - group_size + 1, group_size):
        batch = {k: v[s:s + group_size] for k, v in data.items()}
        f0_p, f0_q = model.backbone(_hist(model, batch, "p")), model.backbone(_hist(model, batch, "q"))
        fl_p, d_p = model.embedder(f0_p)
        fl_q, d_q = model.embedder(f0_q)
        nn_idx = torch.cdist(d_q, d_p).argmin(dim=1)
        hits.append((nn_idx == torch.arange(len(nn_idx))).float().mean().item())
        pred_g = rotation_scores(fl_q, fl_p).argmax(dim=1)
        coarse_ok.append((pred_g == batch["g"]).float().mean().item())
        q = model.regressor(_aligned_inputs(model, batch))
        cos = (q * batch["q_res"]).sum(-1).abs().clamp(max=1.0)
        rot_err.append(torch.rad2deg(2 * torch.acos(cos)).mean().item())
    model.train()
    return {"matching_recall_top1": float(np.mean(hits)) if hits else float("nan"),
            "coarse_rotation_accuracy": float(np.mean(coarse_ok)) if coarse_ok else float("nan"),
            "residual_rotation_error_deg": float(np.mean(rot_err)) if rot_err else float("nan")}


def _collect_pairs(cfg: TrainConfig, log) -> tuple[list[FragmentPair], list[FragmentPair]]:
    root = Path(cfg.data_root)
    match_root = next((p for p in [root, *sorted(root.iterdir())] if (p / "fragments").is_dir()
                       or (p / "benchmarks").is_dir()), None) if root.is_dir() else None
    if match_root is None:
        raise SystemExit(f"yoho train: no 3DMatch-layout data under {root}")
    limit = 6 if cfg.quick else None
    all_pairs = threedmatch_pairs(match_root, None, max_pairs_per_scene=limit)
    val = [p for p in all_pairs if cfg.val_scene and p.group == cfg.val_scene]
    train = [p for p in all_pairs if not (cfg.val_scene and p.group == cfg.val_scene)]
    if not cfg.use_match:  # pre-training: the real pairs only validate
        val, train = (val or train), []
    log(f"3DMatch-layout pairs: {len(train)} train, {len(val)} validation ({match_root})")
    if cfg.use_rgbd:
        rgbd_root = next((p for p in sorted(root.iterdir()) if p.is_dir() and any(p.glob("*/frame-*.depth.png"))), None)
        if rgbd_root is not None:
            extra = rgbd_pairs(rgbd_root)
            train += extra[:4] if cfg.quick else extra
            log(f"fused RGB-D pairs: {len(extra)} ({rgbd_root})")
    if cfg.use_bunny:
        bunny_root = find_bunny_scans(root)
        if bunny_root is not None:
            extra = bunny_pairs(bunny_root)
            train += extra[:4] if cfg.quick else extra
            log(f"bunny pairs (x20): {len(extra)} ({bunny_root})")
    if cfg.generated:
        extra = generated_pairs(Path(cfg.generated).expanduser(), cfg.val_scene, cfg.generated_pairs_per_scene or None,
                                cfg.generated_kinds)
        train += extra[:8] if cfg.quick else extra
        log(f"generated pairs: {len(extra)} from {len({p.group for p in extra})} scenes ({cfg.generated})")
    if cfg.max_icp_shift > 0:
        shifts = icp_shifts_from_truth(train)
        dropped = [p.name for p, d in zip(train, shifts) if d > cfg.max_icp_shift]
        train = [p for p, d in zip(train, shifts) if d <= cfg.max_icp_shift]
        log(f"dropped {len(dropped)} training pairs whose ICP from the ground truth moves them more than "
            f"{cfg.max_icp_shift} m: {', '.join(dropped[:20])}{' ...' if len(dropped) > 20 else ''}")
    if not train:
        held = f" with {cfg.val_scene} held out" if cfg.val_scene else ""
        raise SystemExit(f"yoho train: no training pairs under {root}{held}")
    if not val:  # no held-out scene: validate on a seeded 10% of the training pairs
        rng = np.random.default_rng(cfg.seed)
        pick = set(rng.choice(len(train), size=max(1, len(train) // 10), replace=False).tolist())
        val = [p for k, p in enumerate(train) if k in pick]
    return train, val


def checkpoint_path(out: str | Path) -> Path:
    """The torch checkpoint written beside the weights ``out`` (.npz): the model's state, for
    ``TrainConfig.init``."""
    return Path(out).with_suffix(".pt")


def resume_path(out: str | Path) -> Path:
    """Where a training to ``out`` keeps its state after every epoch, for ``train(resume=True)``."""
    return Path(out).with_suffix(".resume.pt")


def file_sha1(path: str | Path) -> str:
    """The first 12 hex digits of the sha1 of a file (how a trained model names its init checkpoint)."""
    import hashlib

    return hashlib.sha1(Path(path).read_bytes()).hexdigest()[:12]


def load_init(model: YohoModel, path: str | Path) -> None:
    """Load the weights of the checkpoint ``path`` (:func:`checkpoint_path`) into ``model``;
    ValueError when it was trained with another architecture or patch encoding."""
    state = torch.load(path, map_location="cpu", weights_only=False)
    if state["arch"] != model.arch:
        raise ValueError(f"{path}: trained with another architecture or patch encoding than this training's "
                         f"({json.dumps(state['arch'], sort_keys=True)} against {json.dumps(model.arch, sort_keys=True)})")
    model.load_state_dict(state["model"])


def check_init(cfg: TrainConfig) -> None:
    """A one-line error (SystemExit) for an ``init`` checkpoint that is missing, before any work."""
    if cfg.init and not Path(cfg.init).is_file():
        raise SystemExit(f"yoho train: init checkpoint {cfg.init} not found (a .pt written beside a trained .npz)")


def continuation_change(saved: dict, config: dict, done) -> str | None:
    """Whether a training of ``config`` may continue from a state saved by a training of
    ``saved`` (both as :func:`train` records them) after ``done`` = (stage, epochs of it): ""
    for the same training, a sentence naming the change when only the epochs of the stage under
    way or of later stages differ (a stage stopped early or run longer: the epochs before
    ``done`` are the same in both), None otherwise. The output path may differ (a state moved
    beside other weights)."""
    stage, epochs_done = done
    rest = [k for k in set(saved) | set(config) if k not in ("out", "epochs")]
    if any(saved.get(k) != config.get(k) for k in rest):
        return None
    old, new = list(saved["epochs"]), list(config["epochs"])
    if old[:stage] != new[:stage] or (stage < len(new) and new[stage] < epochs_done):
        return None
    return "" if old == new else f"epochs a stage {old} -> {new} (after stage {stage + 1} epoch {epochs_done})"


def model_arch(cfg: TrainConfig) -> dict:
    """The network's shape (:class:`yoho.train.models.YohoModel`'s ``arch``) that ``cfg`` trains."""
    patch = PatchConfig(**cfg.patch)
    return {**DEFAULT_ARCH, **cfg.arch, "bin_features": patch.bin_features, "patch": asdict(patch)}


def export_state(state: str | Path, out: str | Path) -> dict:
    """Write the numpy weights (as :class:`yoho.nn.YohoNetworks` reads them) of a training
    stopped part-way, from its state after an epoch (:func:`resume_path`; a copy of it taken
    after epoch k gives the model of epoch k). The stages not trained yet keep their initial
    weights: stopped inside the embedder stage, the descriptors and YOHO-C are those of that
    schedule, YOHO-O's regressor is untrained. Returns the metadata written into the weights:
    the training's configuration, its history so far and ``stopped_after``, the
    ``{"stage", "epoch"}`` (1-based) of the last epoch trained."""
    saved = torch.load(state, map_location="cpu", weights_only=False)
    cfg = TrainConfig(**saved["train_config"])
    model = YohoModel(model_arch(cfg))
    model.load_state_dict(saved["model"])
    model.eval()
    last = saved["history"][-1]
    meta = {"tag": f"yoho-pn-seed{cfg.seed}-stopped-{last['stage']}-{last['epoch']}",
            "train_config": saved["train_config"], "history": saved["history"],
            "stopped_after": {"stage": last["stage"], "epoch": last["epoch"]}}
    export_weights(model, out, meta)
    return meta


def train(cfg: TrainConfig, log=print, resume: bool = False, time_limit_s: float | None = None) -> dict:
    """Run all three stages and export numpy weights to ``cfg.out`` and the model's checkpoint
    beside it (:func:`checkpoint_path`); returns the log.

    After every epoch the state (model, optimiser, schedule, history) goes to
    :func:`resume_path`; with ``resume`` a training continues from there, with the same result
    as an uninterrupted one (the patch pairs are drawn again from the same seeds); the epochs of
    the stage under way and of later stages may differ from the stopped run's
    (:func:`continuation_change`). With
    ``time_limit_s`` it stops after the first epoch that ends past that many seconds and
    returns ``{"stopped": True, ...}``: one part of a long (pre-)training.
    """
    check_init(cfg)
    try:  # the state after every epoch goes beside the output: an unwritable folder fails now
        Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        why = "not a folder" if Path(cfg.out).parent.exists() else exc.strerror
        raise SystemExit(f"yoho train: cannot write to {Path(cfg.out).parent} ({why})") from None
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    rng = np.random.default_rng(cfg.seed)
    t_start = time.time()
    patch = PatchConfig(**cfg.patch)
    ycfg = YohoConfig(patch_reference=patch)
    config = json.loads(json.dumps(asdict(cfg)))  # as the resumable state records it
    saved = None
    if resume and resume_path(cfg.out).exists():
        saved = torch.load(resume_path(cfg.out), map_location="cpu", weights_only=False)
        changed = continuation_change(saved["train_config"], config, saved["done"])
        if changed is None:
            raise SystemExit(f"yoho train: {resume_path(cfg.out)} belongs to another training configuration; "
                             "remove it to start again")
        if changed:
            log(f"resumed with {changed}")
    elif resume:
        log(f"no saved state at {resume_path(cfg.out)}: starting from the beginning")
    train_pairs, val_pairs = _collect_pairs(cfg, log)
    per_pair = 8 if cfg.quick else cfg.patches_per_pair
    val_per_pair = 8 if cfg.quick else cfg.val_patches_per_pair
    train_data = _tensors(sample_patch_pairs(train_pairs, per_pair, ycfg, rng, cfg.keypoint_jitter))
    val_data = _tensors(sample_patch_pairs(val_pairs, val_per_pair, ycfg,
                                           np.random.default_rng(cfg.seed + 1), cfg.keypoint_jitter))
    # Fresh patches of a seeded tenth of the training pairs: against the held-out figures, the
    # gap says whether the next step is capacity (no gap) or more signal (a gap).
    seen_rng = np.random.default_rng(cfg.seed + 2)
    seen = [train_pairs[k] for k in sorted(seen_rng.choice(len(train_pairs), size=max(1, len(train_pairs) // 10),
                                                           replace=False))]
    seen_data = _tensors(sample_patch_pairs(seen, val_per_pair, ycfg, seen_rng, cfg.keypoint_jitter))
    log(f"patch pairs: {len(train_data['g'])} train, {len(val_data['g'])} validation, "
        f"{len(seen_data['g'])} fresh of training pairs ({time.time() - t_start:.0f} s)")
    model = YohoModel(model_arch(cfg))
    if cfg.init:
        load_init(model, cfg.init)
        log(f"started from {cfg.init}")
    history = []
    before_s = 0.0  # seconds the stopped parts of a resumed training took: the times count every part
    epochs = (1, 1, 1) if cfg.quick else cfg.epochs
    done = (0, 0)  # (stage, epochs of it) finished
    if saved is not None:
        model.load_state_dict(saved["model"])
        history, done = saved["history"], tuple(saved["done"])
        before_s = history[-1]["elapsed_s"] if history else 0.0  # the earlier parts' time
        if done[0] >= 1:  # the point network was frozen after the backbone stage
            for data in (train_data, val_data, seen_data):
                _bin_learned_channels(model, data)
        log(f"resumed from {resume_path(cfg.out)} after stage {done[0] + 1} epoch {done[1]}")
    # the point network of the learned channels trains with the backbone, in stage 1
    first = [model.backbone] + ([model.point_mlp] if model.point_mlp is not None else [])
    parts = [torch.nn.ModuleList(first), model.embedder, model.regressor]
    n = len(train_data["g"])
    steps_per_epoch = max(1, n // cfg.batch_size)
    for stage, (name, module) in enumerate(zip(("backbone", "embedder", "regressor"), parts)):
        if stage < done[0]:
            continue
        for other in parts:
            other.requires_grad_(other is module)
        opt = torch.optim.Adam(module.parameters(), lr=cfg.lr[stage])
        sched = torch.optim.lr_scheduler.StepLR(
            opt, step_size=max(1, int(stage_decay(cfg.decay_every, stage) * steps_per_epoch)), gamma=0.5)
        first_epoch = 0
        if saved is not None and stage == done[0] and done[1] > 0:  # resumed inside this stage
            opt.load_state_dict(saved["optimizer"])
            sched.load_state_dict(saved["schedule"])
            first_epoch = done[1]
        for epoch in range(first_epoch, epochs[stage]):
            model.train()
            for other in parts:  # frozen stages keep their BatchNorm statistics
                if other is not module:
                    other.eval()
            batches = batch_order(train_data["pair"].numpy(), cfg.batch_size, cfg.batch_pairs,
                                  np.random.default_rng([cfg.seed, stage, epoch]))
            if not batches:
                raise SystemExit(f"yoho train: {n} patch pairs make no batch of {cfg.batch_size} "
                                 f"(batch_pairs={cfg.batch_pairs} needs {cfg.batch_size // max(1, cfg.batch_pairs)} "
                                 "patch pairs from each of that many fragment pairs)")
            losses = []
            for idx in batches:
                batch = {k: v[torch.as_tensor(idx)] for k, v in train_data.items()}
                loss = _stage_loss(stage, model, batch, cfg.negative_radius, cfg.descriptor_loss)
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
                losses.append(loss.item())
            val = evaluate(model, val_data)
            on_train = {f"train_pairs_{k}": v for k, v in evaluate(model, seen_data).items()}
            entry = {"stage": name, "epoch": epoch + 1, "loss": float(np.mean(losses)),
                     "elapsed_s": round(before_s + time.time() - t_start, 1), **val, **on_train}
            history.append(entry)
            log(json.dumps(entry))
            last = epoch + 1 == epochs[stage]
            # the state after this epoch; at a stage's end, the start of the next one
            done = (stage + 1, 0) if last else (stage, epoch + 1)
            torch.save({"train_config": config, "model": model.state_dict(),
                        "optimizer": opt.state_dict(), "schedule": sched.state_dict(), "history": history,
                        "done": list(done)}, resume_path(cfg.out))
            if time_limit_s is not None and time.time() - t_start > time_limit_s and done[0] < len(parts):
                log(f"stopped after stage {stage + 1} epoch {epoch + 1} ({time.time() - t_start:.0f} s); "
                    f"continue with resume ({resume_path(cfg.out)})")
                return {"stopped": True, "history": history, "resume": str(resume_path(cfg.out))}
        if stage == 0:
            for data in (train_data, val_data, seen_data):
                _bin_learned_channels(model, data)
    model.eval()
    final_val = evaluate(model, val_data)
    final_seen = evaluate(model, seen_data)
    meta = {"tag": f"yoho-pn-seed{cfg.seed}-{'quick' if cfg.quick else 'full'}",
            "train_config": {k: v for k, v in asdict(cfg).items()},
            "n_train_patch_pairs": int(n), "n_val_patch_pairs": int(len(val_data["g"])),
            "validation": final_val, "validation_on_training_pairs": final_seen,
            "n_train_pair_check_patch_pairs": int(len(seen_data["g"])),
            "train_seconds": round(before_s + time.time() - t_start, 1)}
    if cfg.generated:  # what the generated scenes were, wherever they lie (benchmarks/folds.py names recipes by it)
        from yoho.train.generate import dataset_tag

        meta["generated_tag"] = dataset_tag(cfg.generated)
    if cfg.init:
        meta["init_sha1"] = file_sha1(cfg.init)
    export_weights(model, cfg.out, meta)
    torch.save({"arch": model.arch, "model": model.state_dict(), "meta": meta}, checkpoint_path(cfg.out))
    resume_path(cfg.out).unlink(missing_ok=True)
    log(f"wrote {cfg.out} ({before_s + time.time() - t_start:.0f} s); validation {json.dumps(final_val)}; "
        f"on fresh patches of training pairs {json.dumps(final_seen)}")
    return {"history": history, **meta}
