"""New training scenes from the development scenes: their fused geometry scanned again.

Each scene's fragments are placed in the world by their recorded poses and fused into one
surface (screened Poisson reconstruction of the union, with every fragment's normals turned
towards its own camera; faces far from any measured point are cut away, so holes stay holes).
The virtual handheld camera of :mod:`yoho.train.scanner` then scans that surface along new
trajectories: each new fragment starts near one of the scene's recorded camera positions
(moved by up to ``offset_m`` and kept ``clearance_m`` from the surface, so it stays in the free
space the real camera moved through), turned by a random yaw and pitch, and sweeps its own
window of frames. The result is new viewpoints, cuts, overlaps and sensor noise on real
geometry, with exact poses.

Only scenes named are scanned; the trainer keeps a fold's held-out scene out by the
``source_scene`` each generated scene records (:func:`yoho.train.sources.generated_pairs`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from yoho.geometry import apply_transform, make_transform
from yoho.train.scanner import Handheld, ScanResult, Sensor, open3d, raycasting_scene, scan_scene


def fused_surface(fragments: list[NDArray], T_world_fragment: list[NDArray], voxel: float = 0.015,
                  depth: int = 9, max_gap: float = 0.05) -> tuple[NDArray, NDArray]:
    """One mesh (vertices (V, 3), triangles (T, 3)) of the fragments placed by their poses.

    Each fragment's normals are estimated in its own frame and turned towards its camera (the
    frame's origin); the union, voxelised at ``voxel``, is reconstructed by screened Poisson
    (octree ``depth``); faces with a vertex farther than ``max_gap`` from every input point are
    removed (Poisson closes holes and openings with invented surface)."""
    o3d = open3d()
    pts_all, nrm_all = [], []
    for pts, T in zip(fragments, T_world_fragment):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(pts, np.float64)))
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.1, max_nn=30))
        pc.orient_normals_towards_camera_location(np.zeros(3))
        pts_all.append(apply_transform(T, np.asarray(pc.points)))
        nrm_all.append(np.asarray(pc.normals) @ T[:3, :3].T)
    pts = np.concatenate(pts_all)
    nrm = np.concatenate(nrm_all)
    # one point per voxel (the first in a stable order), with its normal
    keys = np.floor(pts / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    first = np.sort(first)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[first]))
    pc.normals = o3d.utility.Vector3dVector(nrm[first])
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=depth, n_threads=1)
    vertices = np.asarray(mesh.vertices)
    triangles = np.asarray(mesh.triangles)
    d, _ = cKDTree(pts[first]).query(vertices)
    near = d <= max_gap
    keep = near[triangles].all(axis=1)
    return vertices, triangles[keep]


def rescan_starts(T_world_camera: list[NDArray], scene, rng: np.random.Generator, offset_m: float = 0.3,
                  yaw_deg: float = 35.0, pitch_deg: float = 12.0, clearance_m: float = 0.35,
                  tries: int = 20) -> list[NDArray]:
    """One start pose (camera-to-world) near each recorded camera: moved by a Gaussian of
    ``offset_m`` (per axis) to a place at least ``clearance_m`` from the surface (the recorded
    place after ``tries`` misses), turned about its up axis by up to ``yaw_deg`` and about its
    horizontal axis by up to ``pitch_deg`` (uniform)."""
    o3d = open3d()
    out = []
    for T in T_world_camera:
        eye = T[:3, 3]
        for _ in range(tries):
            cand = eye + rng.normal(0.0, offset_m, 3)
            dist = scene.compute_distance(o3d.core.Tensor(cand[None].astype(np.float32))).numpy()[0]
            if dist >= clearance_m:
                eye = cand
                break
        turn = Rotation.from_rotvec([0.0, -np.deg2rad(rng.uniform(-yaw_deg, yaw_deg)), 0.0]).as_matrix()
        tilt = Rotation.from_rotvec([np.deg2rad(rng.uniform(-pitch_deg, pitch_deg)), 0.0, 0.0]).as_matrix()
        out.append(make_transform(T[:3, :3] @ turn @ tilt, eye))
    return out


def rescan(fragments: list[NDArray], T_world_fragment: list[NDArray], seed: int, sensor: Sensor = Sensor(),
           motion: Handheld = Handheld(), surface: tuple[NDArray, NDArray] | None = None) -> ScanResult:
    """A new scan of a real scene from its fragments and their world poses (see the module
    docstring). ``surface`` (vertices, triangles) skips the reconstruction."""
    vertices, triangles = surface if surface is not None else fused_surface(fragments, T_world_fragment)
    scene = raycasting_scene(vertices, triangles)
    rng = np.random.default_rng(seed)
    starts = rescan_starts(T_world_fragment, scene, rng)
    return scan_scene(scene, starts, seed=int(rng.integers(1 << 31)), sensor=sensor, motion=motion)

