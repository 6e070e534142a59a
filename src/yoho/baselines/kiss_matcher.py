"""KISS-Matcher (Lim et al., ICRA 2025; ``pip install kiss-matcher``, the ``kiss`` extra): fast,
robust global registration on the CPU, a peer users compare yoho with.

Its own pipeline runs whole inside :meth:`KissMatcher.register` (voxelisation, Faster-PFH
features, graph-based outlier pruning, GNC-TLS solver) on the points as given: ``extract`` only
keeps them (float32, as the package takes them; voxelising them first, then again inside the
package, cost 6 points of RR on the development scenes). The harness scores the initial
correspondences KISS-Matcher reports, mapped to the nearest input point, for FMR and IR. Its
own threads make repeated runs differ slightly (it takes no seed).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from yoho.errors import YohoError
from yoho.methods import Features, PairOutcome

DEFAULT_VOXEL = 0.05
"""Chosen on the development scenes among 0.025, 0.05 and 0.075: 3DMatch RR 0.503 / 0.512 /
0.398, 1.9 / 0.19 / 0.08 s a pair (benchmarks/RESULTS.md, the two-scales round)."""


def _kiss():
    try:
        import kiss_matcher
    except ImportError as exc:
        raise YohoError(f"kiss-matcher needs the KISS-Matcher package: pip install 'yoho[kiss]' ({exc})") from exc
    return kiss_matcher


class KissMatcher:
    """KISS-Matcher with its default settings at ``voxel_size``."""

    name = "kiss-matcher"

    def __init__(self, voxel_size: float = DEFAULT_VOXEL):
        _kiss()  # a missing extra fails here, before any work
        self.voxel_size = float(voxel_size)

    def config(self) -> dict:
        km = _kiss()
        return {"method": self.name, "voxel_size": self.voxel_size, "package": "kiss-matcher",
                "version": getattr(km, "__version__", "unknown")}

    def extract(self, points: NDArray, seed: int = 0) -> Features:
        """The points themselves, (N, 3) float32 'keypoints' (KISS-Matcher voxelises them)."""
        return {"keypoints": np.ascontiguousarray(points, dtype=np.float32)}

    def register(self, source: Features, target: Features, seed: int = 0) -> PairOutcome:
        km = _kiss()
        src = np.ascontiguousarray(source["keypoints"], dtype=np.float32)
        tgt = np.ascontiguousarray(target["keypoints"], dtype=np.float32)
        matcher = km.KISSMatcher(km.KISSMatcherConfig(self.voxel_size))
        sol = matcher.estimate(src, tgt)
        T = np.eye(4)
        T[:3, :3] = np.asarray(sol.rotation, dtype=np.float64)
        T[:3, 3] = np.asarray(sol.translation, dtype=np.float64).ravel()
        corr = np.zeros((0, 2), dtype=np.int64)
        pairs = matcher.get_initial_correspondences()
        if pairs:
            p_src, p_tgt = (np.asarray(c, dtype=np.float64).reshape(-1, 3) for c in matcher.get_processed_input_clouds())
            idx = np.asarray(pairs, dtype=np.int64)
            corr = np.stack([cKDTree(src).query(p_src[idx[:, 0]])[1], cKDTree(tgt).query(p_tgt[idx[:, 1]])[1]], axis=1)
        return PairOutcome(T, corr.astype(np.int64), int(matcher.get_num_final_inliers()),
                           {"valid": bool(sol.valid), "rotation_inliers": int(matcher.get_num_rotation_inliers())})
