"""Readers for 3DMatch-style registration benchmarks.

Two folder layouts are understood; scenes are found by listing folders, never by name.

* Predator layout (``shared/data/3dmatch_test_predator``)::

    ROOT/fragments/<scene>/cloud_bin_K.npz          (key 'points', metres)
    ROOT/benchmarks/<3DMatch|3DLoMatch>/<scene>/gt.log, gt.info

* Official 3DMatch download layout::

    ROOT/<scene>/cloud_bin_K.ply
    ROOT/<scene>-evaluation/gt.log, gt.info   (or gt files inside ROOT/<scene>/,
                                               or ROOT/<benchmark>/<scene>/)
    ROOT/<scene>/Keypoints/cloud_bin_KKeypoints.txt   (optional, 0-based point indices)
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from yoho.errors import InputError
from yoho.geometry import make_transform, random_rotations
from yoho.io import read_info, read_log, read_point_cloud

BENCHMARKS = ("3DMatch", "3DLoMatch")
_FRAGMENT_SUFFIXES = (".npz", ".ply", ".npy", ".pcd")


@dataclass(frozen=True)
class BenchmarkPair:
    """A ground-truth pair: source fragment j, target fragment i, x_i = T x_j."""

    scene: str
    i: int  # target fragment
    j: int  # source fragment
    T_target_source: NDArray[np.float64]
    information: NDArray[np.float64] | None


@dataclass
class BenchmarkScene:
    """One scene of a benchmark: where its fragments are, and its GT pairs."""

    name: str
    fragment_dir: Path
    keypoint_dir: Path | None
    pairs: list[BenchmarkPair] = field(default_factory=list)

    def fragment_path(self, k: int) -> Path:
        for suffix in _FRAGMENT_SUFFIXES:
            p = self.fragment_dir / f"cloud_bin_{k}{suffix}"
            if p.exists():
                return p
        raise InputError(f"{self.fragment_dir}: fragment cloud_bin_{k} not found")

    def fragment_ids(self) -> list[int]:
        return sorted({p.i for p in self.pairs} | {p.j for p in self.pairs})

    def keypoint_indices(self, k: int) -> NDArray[np.int64] | None:
        if self.keypoint_dir is None:
            return None
        p = self.keypoint_dir / f"cloud_bin_{k}Keypoints.txt"
        if not p.exists():
            return None
        return np.loadtxt(p, dtype=np.int64).reshape(-1)


@dataclass
class RegistrationBenchmark:
    """A benchmark (3DMatch or 3DLoMatch) over the scenes found under a root folder."""

    root: Path
    name: str
    scenes: list[BenchmarkScene]
    rotation_seed: int | None = None  # set for the "--rotated" variant

    def fragment_rotation(self, scene: str, k: int) -> NDArray[np.float64]:
        """The extra rotation applied to fragment k (identity unless rotated)."""
        if self.rotation_seed is None:
            return np.eye(3)
        seed = [self.rotation_seed, zlib.crc32(scene.encode()), k]
        return random_rotations(1, np.random.default_rng(seed))[0]

    def load_fragment(self, scene: BenchmarkScene, k: int) -> NDArray[np.float64]:
        """(N, 3) points of fragment k, rotated if this is the rotated variant."""
        pts = read_point_cloud(scene.fragment_path(k))
        return pts @ self.fragment_rotation(scene.name, k).T

    def fragment_pose(self, scene: BenchmarkScene, k: int) -> NDArray[np.float64] | None:
        """(4, 4) pose of fragment k in the scene's world (``cloud_bin_K.info.txt``, lines 2-5),
        or None where the layout has no such file. Not adjusted for the rotated variant."""
        path = scene.fragment_path(k)
        info = path.with_name(f"cloud_bin_{k}.info.txt")
        if not info.exists():
            return None
        try:
            rows = [[float(v) for v in line.split()] for line in info.read_text().splitlines()[1:5]]
            return np.array(rows).reshape(4, 4)
        except ValueError as exc:
            raise InputError(f"{info}: expected a 4x4 pose on lines 2-5") from exc

    def pair_ground_truth(self, pair: BenchmarkPair) -> tuple[NDArray, NDArray | None]:
        """(T_target_source, information) adjusted for the fragment rotations."""
        if self.rotation_seed is None:
            return pair.T_target_source, pair.information
        r_i = make_transform(self.fragment_rotation(pair.scene, pair.i), np.zeros(3))
        r_j = self.fragment_rotation(pair.scene, pair.j)
        T = r_i @ pair.T_target_source @ make_transform(r_j.T, np.zeros(3))
        info = pair.information
        if info is not None:
            # The error vector e of the RMSE test lives in the source frame; it rotates with R_j.
            b = np.zeros((6, 6))
            b[:3, :3] = r_j
            b[3:, 3:] = r_j
            info = b @ info @ b.T
        return T, info


def _pairs_from_gt(scene: str, log_path: Path, info_path: Path | None) -> list[BenchmarkPair]:
    logs = read_log(log_path)
    infos = read_info(info_path) if info_path is not None and info_path.exists() else None
    info_by_pair = {(r.i, r.j): r.matrix for r in infos} if infos else {}
    return [BenchmarkPair(scene, r.i, r.j, r.matrix, info_by_pair.get((r.i, r.j))) for r in logs]


def _has_fragments(folder: Path) -> bool:
    return folder.is_dir() and any(folder.glob("cloud_bin_*"))


def load_benchmark(root: str | Path, benchmark: str = "3DMatch",
                   rotation_seed: int | None = None) -> RegistrationBenchmark:
    """Find every scene of ``benchmark`` under ``root`` (either layout).

    Args:
        root: dataset folder.
        benchmark: "3DMatch" or "3DLoMatch" (case-insensitive).
        rotation_seed: if given, every fragment gets a seeded random rotation and the GT is
            adjusted (the paper's "Rotated" variant).
    Raises:
        InputError: unknown benchmark, missing folder, or no scene with both fragments and gt.log.
    """
    root = Path(root)
    names = {b.lower(): b for b in BENCHMARKS}
    if benchmark.lower() not in names:
        raise InputError(f"unknown benchmark '{benchmark}'; choose from {', '.join(BENCHMARKS)}")
    bench = names[benchmark.lower()]
    if not root.is_dir():
        raise InputError(f"{root}: dataset folder not found")
    scenes: list[BenchmarkScene] = []
    if (root / "fragments").is_dir():  # Predator layout
        for frag_dir in sorted(p for p in (root / "fragments").iterdir() if _has_fragments(p)):
            gt_dir = root / "benchmarks" / bench / frag_dir.name
            if (gt_dir / "gt.log").exists():
                kp = frag_dir / "Keypoints"
                scenes.append(BenchmarkScene(frag_dir.name, frag_dir, kp if kp.is_dir() else None,
                                             _pairs_from_gt(frag_dir.name, gt_dir / "gt.log",
                                                            gt_dir / "gt.info")))
    else:  # official layout
        for frag_dir in sorted(p for p in root.iterdir() if _has_fragments(p)):
            candidates = [root / bench / frag_dir.name, root / "benchmarks" / bench / frag_dir.name]
            if bench == "3DMatch":
                candidates += [root / f"{frag_dir.name}-evaluation", frag_dir]
            for gt_dir in candidates:
                if (gt_dir / "gt.log").exists():
                    kp = frag_dir / "Keypoints"
                    scenes.append(BenchmarkScene(
                        frag_dir.name, frag_dir, kp if kp.is_dir() else None,
                        _pairs_from_gt(frag_dir.name, gt_dir / "gt.log", gt_dir / "gt.info")))
                    break
    if not scenes:
        raise InputError(f"{root}: found no {bench} scene (fragments with a gt.log); see "
                         "`yoho benchmark --help` for the folder layouts")
    return RegistrationBenchmark(root, bench, scenes, rotation_seed)


def find_bunny_scans(root: str | Path) -> Path | None:
    """The first folder under ``root`` (or ``root`` itself) holding ``scans/poses_scan_to_world.txt``."""
    root = Path(root)
    if (root / "scans" / "poses_scan_to_world.txt").exists():
        return root
    if not root.is_dir():
        return None
    return next((p for p in sorted(root.iterdir()) if (p / "scans" / "poses_scan_to_world.txt").exists()), None)


def load_bunny_scans(root: str | Path) -> dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """The Stanford bunny range scans of ``root/scans``: name -> ((N, 3) points in scanner
    coordinates, metres; (4, 4) T_world_scan from ``poses_scan_to_world.txt``, a name line then
    four rows per scan). Scans whose ``<name>.npz`` is missing are left out.

    Raises:
        InputError: no pose file, or a malformed one.
    """
    scans_dir = Path(root) / "scans"
    pose_file = scans_dir / "poses_scan_to_world.txt"
    if not pose_file.exists():
        raise InputError(f"{root}: no scans/poses_scan_to_world.txt (the bunny layout)")
    lines = [ln.strip() for ln in pose_file.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    out = {}
    try:
        for k in range(0, len(lines), 5):
            pose = np.array([[float(v) for v in ln.split()] for ln in lines[k + 1:k + 5]]).reshape(4, 4)
            f = scans_dir / f"{lines[k]}.npz"
            if f.exists():
                out[lines[k]] = (read_point_cloud(f), pose)
    except ValueError as exc:
        raise InputError(f"{pose_file}: expected a name line then a 4x4 pose per scan") from exc
    return out
