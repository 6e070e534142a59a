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


class NearMissMethod(OracleMethod):
    """The oracle's transform, then turned by 6 degrees about the aligned source's centre."""

    name = "near-miss"

    def extract(self, points, seed):
        return {**super().extract(points, seed), "centre": np.asarray(points, float).mean(axis=0)}

    def register(self, source, target, seed):
        from scipy.spatial.transform import Rotation
        from yoho.geometry import make_transform

        out = super().register(source, target, seed)
        c = apply_transform(out.T_target_source, source["centre"][None])[0]
        R = Rotation.from_rotvec(np.deg2rad(6.0) * np.array([0.6, 0.0, 0.8])).as_matrix()
        out.T_target_source = make_transform(R, c - R @ c + 0.05) @ out.T_target_source
        return out


def test_refine_icp_turns_near_misses_into_successes_and_is_recorded(tiny):
    root, by_hash = tiny
    raw = run_benchmark(root, "3DMatch", NearMissMethod(by_hash), cache_dir=None, progress=False)
    fine = run_benchmark(root, "3DMatch", NearMissMethod(by_hash), cache_dir=None, progress=False,
                         refine="icp")
    assert raw["config"]["refine"] == "none" and raw["timing"]["icp_s_per_pair_median"] is None
    assert fine["config"]["refine"] == "icp" and fine["timing"]["icp_s_per_pair_median"] > 0
    # Every RR pair that overlaps (>= 20 % of the source within 5 cm at the GT) is a near
    # miss before ICP and a success after; the tiny set's low-overlap pair is left out.
    from yoho.datasets import load_benchmark
    from yoho.icp import alignment_fitness, prepare_icp_cloud

    bench = load_benchmark(root)
    gt = {(p.i, p.j): p.T_target_source for p in bench.scenes[0].pairs}
    cloud = {k: prepare_icp_cloud(bench.load_fragment(bench.scenes[0], k), 0.025) for k in range(4)}
    overlapping = [(i, j) for (i, j) in gt if j - i > 1
                   and alignment_fitness(cloud[j], cloud[i], gt[(i, j)])[0] >= 0.2]
    assert len(overlapping) >= 2
    before = {(p["i"], p["j"]): p for p in raw["pairs"]}
    after = {(p["i"], p["j"]): p for p in fine["pairs"]}
    for key in overlapping:
        assert not before[key]["success"] and before[key]["RRE_deg"] > 5.5
        assert after[key]["success"] and after[key]["RRE_deg"] < 1.0, after[key]
    assert all("icp_fitness" in p for p in fine["pairs"])
    assert "refine icp" in format_table(fine)
    assert fine["mean"]["IR"] == raw["mean"]["IR"]  # the descriptors are scored before refinement
    np.testing.assert_equal(fine["unrefined"]["mean"], raw["mean"])  # NaN == NaN here
    np.testing.assert_equal(fine["unrefined"]["pooled"], raw["pooled"])


def test_sampled_keypoints_and_pair_hook(tiny):
    root, by_hash = tiny
    seen = []

    def hook(src, tgt, outcome, T_gt):
        seen.append((len(src["keypoints"]), len(tgt["keypoints"])))
        return {"hooked": int(len(outcome.correspondences))}

    full = run_benchmark(root, "3DMatch", OracleMethod(by_hash), cache_dir=None, progress=False)
    few = run_benchmark(root, "3DMatch", OracleMethod(by_hash), cache_dir=None, progress=False,
                        sample_keypoints=50, pair_hook=hook)
    assert few["config"]["sample_keypoints"] == 50 and len(seen) == 6
    assert all(n == (50, 50) for n in seen)  # every fragment has more than 50 keypoints
    assert all(p["hooked"] == p["n_correspondences"] <= 50 for p in few["pairs"])
    assert max(p["n_correspondences"] for p in full["pairs"]) > 50
    # The subset is seeded: the same seed draws the same keypoints, another seed others.
    again = run_benchmark(root, "3DMatch", OracleMethod(by_hash), cache_dir=None, progress=False,
                          sample_keypoints=50)
    other = run_benchmark(root, "3DMatch", OracleMethod(by_hash), cache_dir=None, progress=False,
                          sample_keypoints=50, seed=1)
    assert [p["IR"] for p in again["pairs"]] == [p["IR"] for p in few["pairs"]]
    assert [p["IR"] for p in other["pairs"]] != [p["IR"] for p in few["pairs"]]
    # Every record carries its estimate: here the exact ground truth.
    bench_gt = {(p["i"], p["j"]): np.array(p["T_target_source"]) for p in full["pairs"]}
    from yoho.datasets import load_benchmark

    for pair in load_benchmark(root).scenes[0].pairs:
        assert np.allclose(bench_gt[(pair.i, pair.j)], pair.T_target_source, atol=1e-6)
    assert full["timing"]["registration_s_total"] > 0 and full["timing"]["feature_s_total"] > 0


def test_an_unscorable_information_block_is_warned_and_counted_not_failed(tiny, tmp_path):
    """A gt.info block of zeros (one held-out 3DLoMatch pair has one) cannot score its pair:
    the run warns, leaves it out of RR and counts it, instead of a silent NaN failure."""
    from dataclasses import replace

    from yoho.io import read_info, write_info

    root, by_hash = tiny
    for path in root.rglob("gt.info"):
        recs = read_info(path)
        recs = [replace(r, matrix=np.zeros((6, 6))) if (r.i, r.j) == (0, 2) else r for r in recs]
        write_info(path, recs)
    with pytest.warns(UserWarning, match="cannot be scored"):
        res = run_benchmark(root, "3DMatch", OracleMethod(by_hash), cache_dir=None, progress=False)
    assert res["n_unscorable_pairs"] == 1 and res["pooled"]["n_unscorable"] == 1
    rec = next(r for r in res["pairs"] if (r["i"], r["j"]) == (0, 2))
    assert rec["unscorable"] and "success" not in rec
    assert res["pooled"]["RR"] == 1.0 and res["pooled"]["n_rr_pairs"] == 2
