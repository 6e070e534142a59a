"""FPFH + RANSAC with Open3D's best-practice settings (the ``baselines`` extra).

Recipe: voxel v = 5 cm; normals at radius 2v (30 nn); FPFH at radius 5v (100 nn); mutual
filter; max correspondence distance 1.5v; edge-length checker 0.9 and distance checker 1.5v;
50k iterations with confidence 0.999.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from yoho.errors import YohoError
from yoho.matching import mutual_nearest_neighbours
from yoho.methods import Features, PairOutcome


def _open3d():
    try:
        import open3d as o3d
    except ImportError as exc:
        raise YohoError(
            "fpfh-ransac needs Open3D: pip install 'yoho[baselines]' "
            f"(and the system library libusb-1.0-0 on Debian/Ubuntu). Import failed: {exc}"
        ) from exc
    return o3d


class FpfhRansac:
    """Open3D FPFH features + RANSAC on feature matches."""

    name = "fpfh-ransac"

    def __init__(self, voxel_size: float = 0.05, iters: int = 50_000, confidence: float = 0.999):
        _open3d()  # a missing extra fails here, before any work
        self.voxel_size = float(voxel_size)
        self.iters = int(iters)
        self.confidence = float(confidence)

    def config(self) -> dict:
        v = self.voxel_size
        return {"method": self.name, "voxel_size": v, "normal_radius": 2 * v, "normal_max_nn": 30,
                "fpfh_radius": 5 * v, "fpfh_max_nn": 100, "distance": 1.5 * v, "iters": self.iters,
                "confidence": self.confidence, "edge_length_checker": 0.9, "mutual_filter": True}

    def extract(self, points: NDArray, seed: int = 0) -> Features:
        o3d = _open3d()
        v = self.voxel_size
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
        down = pcd.voxel_down_sample(v)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * v, max_nn=30))
        fpfh = o3d.pipelines.registration.compute_fpfh_feature(
            down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * v, max_nn=100))
        return {"keypoints": np.asarray(down.points), "normals": np.asarray(down.normals),
                "descriptors": np.asarray(fpfh.data).T.astype(np.float32)}

    def register(self, source: Features, target: Features, seed: int = 0) -> PairOutcome:
        o3d = _open3d()
        reg = o3d.pipelines.registration
        v = self.voxel_size

        def cloud(f):
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(f["keypoints"]))
            pcd.normals = o3d.utility.Vector3dVector(f["normals"])
            feat = reg.Feature()
            feat.data = np.asarray(f["descriptors"], np.float64).T
            return pcd, feat

        src, src_f = cloud(source)
        tgt, tgt_f = cloud(target)
        o3d.utility.random.seed(int(seed))
        result = reg.registration_ransac_based_on_feature_matching(
            src, tgt, src_f, tgt_f, True, 1.5 * v,
            reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
             reg.CorrespondenceCheckerBasedOnDistance(1.5 * v)],
            reg.RANSACConvergenceCriteria(self.iters, self.confidence))
        corr = mutual_nearest_neighbours(source["descriptors"], target["descriptors"])
        return PairOutcome(np.asarray(result.transformation).copy(), corr,
                           int(len(result.correspondence_set)), {"fitness": float(result.fitness)})
