"""Real fragment pairs with ground truth, for training: 3DMatch scenes, fused RGB-D frames and
the Stanford bunny range scans. Every pair is (source, target, T_target_source) in metres.

Folders are found by listing; nothing is named here but the dataset sub-folder layouts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from yoho.datasets import load_benchmark, load_bunny_scans
from yoho.errors import InputError
from yoho.geometry import apply_transform, invert_transform
from yoho.icp import IcpCloud, prepare_icp_cloud, refine_icp
from yoho.pointops import capped_subset, voxel_downsample
from yoho.train.scanner import overlap

GENERATED_KINDS = ("rescan", "room")
"""The kinds of scene ``yoho make-scenes`` writes (``scene.json`` "kind"): re-scans of the
development scenes, and procedural rooms (which hold no development scene)."""


@dataclass
class FragmentPair:
    name: str
    source: NDArray[np.float64]  # (N, 3) metres
    target: NDArray[np.float64]  # (M, 3)
    T_target_source: NDArray[np.float64]
    group: str  # "train"/"val" bucket key (the scene)


def threedmatch_pairs(root: Path, scenes: list[str] | None, benchmarks=("3DMatch", "3DLoMatch"),
                      max_pairs_per_scene: int | None = None) -> list[FragmentPair]:
    """GT pairs of the 3DMatch-layout dataset at ``root`` (fragments loaded once each)."""
    out: list[FragmentPair] = []
    cache: dict[tuple[str, int], NDArray] = {}
    for bench_name in benchmarks:
        try:
            bench = load_benchmark(root, bench_name)
        except InputError:
            continue
        for scene in bench.scenes:
            if scenes is not None and scene.name not in scenes:
                continue
            pairs = scene.pairs[:max_pairs_per_scene] if max_pairs_per_scene else scene.pairs
            for p in pairs:
                for k in (p.i, p.j):
                    if (scene.name, k) not in cache:
                        cache[(scene.name, k)] = bench.load_fragment(scene, k)
                out.append(FragmentPair(f"{bench_name}/{scene.name}/{p.i}-{p.j}",
                                        cache[(scene.name, p.j)], cache[(scene.name, p.i)],
                                        p.T_target_source, scene.name))
    return out


def generated_pairs(root: Path, held_out: str | None, max_pairs_per_scene: int | None = None,
                    kinds: tuple[str, ...] | None = None) -> list[FragmentPair]:
    """The pairs of a ``yoho make-scenes`` folder (both benchmarks; at most ``max_pairs_per_scene``
    of each scene, evenly spread), less every scene made from
    the real scene ``held_out`` (its ``scene.json`` records it as ``source_scene``): a fold's
    held-out scene reaches its training neither as itself nor as a re-scan. ``kinds``: only
    the scenes of these kinds (``scene.json`` "kind": "rescan", "room"); None: all."""
    import json

    frag_root = Path(root) / "fragments"
    if not frag_root.is_dir():
        raise InputError(f"{root}: not a yoho make-scenes folder (no fragments/)")
    keep = []
    for meta in sorted(frag_root.glob("*/scene.json")):
        card = json.loads(meta.read_text())
        if (held_out is None or card.get("source_scene") != held_out) and (kinds is None or card.get("kind") in kinds):
            keep.append(meta.parent.name)
    pairs = threedmatch_pairs(Path(root), keep)
    if not max_pairs_per_scene:
        return pairs
    out = []
    for scene in keep:  # an even stride through each scene's pairs (both benchmarks)
        mine = [p for p in pairs if p.group == scene]
        step = max(1.0, len(mine) / max_pairs_per_scene)
        out += [mine[int(k * step)] for k in range(min(len(mine), max_pairs_per_scene))]
    return out


def icp_shifts_from_truth(pairs: list[FragmentPair], voxel_size: float = 0.025, points: int = 5000
                          ) -> NDArray[np.float64]:
    """How far the shipped ICP (:func:`yoho.icp.refine_icp`), started at the ground truth,
    moves each pair's source: the RMS distance (metres, (P,)) between up to ``points`` source
    points placed by the ground truth and by the ICP result. Near 0 where the ground truth
    agrees with the geometry; large where it does not (the pair's patch pairs would be offset:
    label noise). Each fragment's ICP cloud is prepared once."""
    clouds: dict[int, IcpCloud] = {}

    def cloud(points_: NDArray) -> IcpCloud:
        if id(points_) not in clouds:
            clouds[id(points_)] = prepare_icp_cloud(points_, voxel_size)
        return clouds[id(points_)]

    out = np.zeros(len(pairs))
    for k, pair in enumerate(pairs):
        T_icp = refine_icp(cloud(pair.source), cloud(pair.target), pair.T_target_source).T_target_source
        pts = pair.source[capped_subset(len(pair.source), points)]
        diff = apply_transform(T_icp, pts) - apply_transform(pair.T_target_source, pts)
        out[k] = np.sqrt(np.mean(np.sum(diff * diff, axis=1))) if len(pts) else 0.0
    return out


def _read_depth_png(path: Path) -> NDArray[np.float64]:
    from PIL import Image

    return np.asarray(Image.open(path), dtype=np.float64) / 1000.0


def rgbd_fragments(folder: Path, frames_per_fragment: int = 10, pixel_step: int = 4,
                   voxel_size: float = 0.0125) -> list[tuple[NDArray, NDArray]]:
    """Fuse consecutive depth frames of one run into fragments.

    Returns:
        list of (points in the frame of the group's first camera, camera-to-world pose).
    """
    intr = np.loadtxt(folder / "camera-intrinsics.txt")
    fx, fy, cx, cy = intr[0, 0], intr[1, 1], intr[0, 2], intr[1, 2]
    depths = sorted(folder.glob("frame-*.depth.png"))
    frags = []
    for start in range(0, len(depths) - frames_per_fragment + 1, frames_per_fragment):
        group = depths[start:start + frames_per_fragment]
        poses = [np.loadtxt(str(p).replace(".depth.png", ".pose.txt")) for p in group]
        world = []
        for path, pose in zip(group, poses):
            z = _read_depth_png(path)[::pixel_step, ::pixel_step]
            v, u = np.mgrid[0:z.shape[0], 0:z.shape[1]] * pixel_step
            ok = (z > 0.3) & (z < 4.0)
            cam = np.stack([(u[ok] - cx) * z[ok] / fx, (v[ok] - cy) * z[ok] / fy, z[ok]], axis=1)
            world.append(apply_transform(pose, cam))
        base = poses[0]
        pts = apply_transform(invert_transform(base), np.concatenate(world))
        frags.append((voxel_downsample(pts, voxel_size), base))
    return frags


def rgbd_pairs(root: Path, min_overlap: float = 0.2) -> list[FragmentPair]:
    """Pairs of fused fragments from every run folder (with depth PNGs) under ``root``."""
    runs = sorted(p for p in root.iterdir() if p.is_dir() and any(p.glob("frame-*.depth.png")))
    frags = [(run.name, k, pts, pose) for run in runs for k, (pts, pose) in enumerate(rgbd_fragments(run))]
    out = []
    for a in range(len(frags)):
        for b in range(a + 1, len(frags)):
            name_a, ka, pa, Pa = frags[a]
            name_b, kb, pb, Pb = frags[b]
            T = invert_transform(Pa) @ Pb  # fragment b -> fragment a
            # Runs may come from different scenes (different world frames): demand more
            # overlap, more tightly, across runs.
            same_run = name_a == name_b
            if overlap(pb, pa, T, 0.05 if same_run else 0.03, sample=2000) >= (min_overlap if same_run else 0.3):
                out.append(FragmentPair(f"rgbd/{name_b}{kb}->{name_a}{ka}", pb, pa, T, "rgbd"))
    return out


def bunny_pairs(root: Path, scale: float = 20.0, min_overlap: float = 0.3) -> list[FragmentPair]:
    """Bunny scan pairs, scaled by ``scale`` to 3DMatch-like sizes (0.15 m -> 3 m)."""
    loaded = load_bunny_scans(root)
    poses = {name: pose for name, (_, pose) in loaded.items()}
    scans = {name: voxel_downsample(points * scale, 0.0125) for name, (points, _) in loaded.items()}
    names = sorted(scans)
    out = []
    for a in names:
        for b in names:
            if a == b:
                continue
            T = invert_transform(poses[a]) @ poses[b]
            T[:3, 3] *= scale
            if overlap(scans[b], scans[a], T, 0.03, sample=2000) >= min_overlap:
                out.append(FragmentPair(f"bunny/{b}->{a}", scans[b], scans[a], T, "bunny"))
    return out
