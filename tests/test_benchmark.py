"""The harness scores a known-perfect and a known-wrong method as it must."""

import hashlib
import json

import numpy as np
import pytest

from conftest import make_tiny_benchmark
from yoho.benchmark import format_table, run_benchmark
from yoho.geometry import apply_transform, invert_transform
from yoho.matching import mutual_nearest_neighbours
from yoho.methods import PairOutcome


class OracleMethod:
    """Knows every fragment's world pose; returns the exact GT and world-frame descriptors."""

    name = "oracle"

    def __init__(self, poses_by_hash, wrong=False):
        self.poses_by_hash = poses_by_hash
        self.wrong = wrong

    def config(self):
        return {"method": self.name, "wrong": self.wrong}

    def extract(self, points, seed):
        pose = self.poses_by_hash[hashlib.sha1(np.asarray(points, np.float32).tobytes()).hexdigest()]
        kp = points[:: max(1, len(points) // 300)]
        return {"keypoints": kp, "descriptors": apply_transform(pose, kp).astype(np.float32),
                "pose": pose}

    def register(self, source, target, seed):
        corr = mutual_nearest_neighbours(source["descriptors"], target["descriptors"])
        T = invert_transform(target["pose"]) @ source["pose"]
        if self.wrong:
            T = np.eye(4)
            corr = corr[::-1].copy()
            corr[:, 1] = corr[::-1, 1]
        return PairOutcome(T, corr, len(corr))


@pytest.fixture
def tiny(tmp_path):
    scene, poses = make_tiny_benchmark(tmp_path, n_fragments=4)
    from yoho.datasets import load_benchmark

    bench = load_benchmark(tmp_path)
    by_hash = {}
    for k, pose in poses.items():
        pts = bench.load_fragment(bench.scenes[0], k)
        by_hash[hashlib.sha1(pts.astype(np.float32).tobytes()).hexdigest()] = pose
    return tmp_path, by_hash


def test_oracle_scores_perfectly_and_schema(tiny, tmp_path):
    root, by_hash = tiny
    res = run_benchmark(root, "3DMatch", OracleMethod(by_hash), cache_dir=tmp_path / "cache", progress=False)
    assert res["mean"]["RR"] == 1.0 and res["mean"]["FMR"] == 1.0
    assert res["mean"]["IR"] > 0.5
    s = res["scenes"]["synthetic-room"]
    assert s["n_pairs"] == 6 and s["n_rr_pairs"] == 3  # only j - i > 1 count for RR
    for key in ("feature_s_per_fragment_median", "registration_s_per_pair_median", "peak_rss_mb"):
        assert res["timing"][key] is not None
    assert {"mean", "pooled", "scenes", "timing", "config", "version"} <= set(res)
    json.dumps(res)  # serialisable
    assert "synthetic-room" in format_table(res)
    # A second run reads the feature cache and gives the same figures.
    again = run_benchmark(root, "3DMatch", OracleMethod(by_hash), cache_dir=tmp_path / "cache", progress=False)
    assert again["mean"] == res["mean"]
    assert any((tmp_path / "cache").rglob("*.npz"))
    # Holding one fragment in memory at a time (the rest re-read from the cache) changes nothing.
    lean = run_benchmark(root, "3DMatch", OracleMethod(by_hash), cache_dir=tmp_path / "cache2",
                         progress=False, feature_memory_mb=0)
    assert lean["mean"] == res["mean"] and lean["pooled"] == res["pooled"]


def test_wrong_method_scores_zero(tiny):
    root, by_hash = tiny
    res = run_benchmark(root, "3DMatch", OracleMethod(by_hash, wrong=True), cache_dir=None, progress=False)
    assert res["mean"]["RR"] == 0.0
    assert res["pooled"]["IR"] < 0.2
