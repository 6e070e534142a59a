"""The peers in the harness: fpfh-ransac (Open3D) and kiss-matcher, each behind its extra."""

import builtins

import numpy as np
import pytest

from yoho.errors import YohoError
from yoho.geometry import transform_errors
from yoho.methods import available_methods, make_method
from yoho.synthetic import example_pair


def test_kiss_matcher_registers_the_builtin_example():
    pytest.importorskip("kiss_matcher")
    ex = example_pair(seed=0)
    method = make_method("kiss-matcher")
    out = method.register(method.extract(ex.source, 0), method.extract(ex.target, 1), seed=0)
    rre, rte = transform_errors(out.T_target_source, ex.T_target_source)
    assert rre < 5.0 and rte < 0.1
    assert out.num_inliers > 0 and out.correspondences.ndim == 2 and out.correspondences.shape[1] == 2
    # its correspondences index the keypoints the harness scores IR on
    assert out.correspondences[:, 0].max() < len(method.extract(ex.source, 0)["keypoints"])


def test_fpfh_ransac_returns_a_rigid_transform():
    # Not checked for accuracy on this small synthetic pair (FPFH at 5 cm often fails on it),
    # nor for determinism (Open3D's parallel RANSAC is not deterministic).
    pytest.importorskip("open3d")
    ex = example_pair(seed=0)
    method = make_method("fpfh-ransac", iters=2000)
    out = method.register(method.extract(ex.source, 0), method.extract(ex.target, 1), seed=3)
    R = out.T_target_source[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)


def test_kiss_matcher_takes_its_voxel_size():
    # Not checked for bit-for-bit repeatability: KISS-Matcher's own threads make runs differ
    # slightly (seen here in about one run of four).
    pytest.importorskip("kiss_matcher")
    ex = example_pair(seed=0)
    method = make_method("kiss-matcher", voxel_size=0.075, iters=5)  # iters: not its option, ignored
    assert method.config()["voxel_size"] == 0.075
    out = method.register(method.extract(ex.source, 0), method.extract(ex.target, 1))
    rre, rte = transform_errors(out.T_target_source, ex.T_target_source)
    assert rre < 5.0 and rte < 0.1


def _without(monkeypatch, module: str) -> None:
    """Make ``import module`` fail, as on a machine without that extra."""
    real = builtins.__import__

    def missing(name, *a, **k):
        if name == module:
            raise ImportError(f"no {module}")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", missing)


def test_kiss_matcher_without_its_package_names_the_extra(monkeypatch):
    _without(monkeypatch, "kiss_matcher")
    with pytest.raises(YohoError, match=r"yoho\[kiss\]"):
        make_method("kiss-matcher")


def test_the_table_lists_every_method():
    assert available_methods() == ["fpfh-ransac", "kiss-matcher", "yoho-c", "yoho-o", "yoho-ransac"]


def test_register_takes_the_peers_and_gives_them_no_made_up_confidence():
    pytest.importorskip("kiss_matcher")
    from yoho.pipeline import register

    ex = example_pair(seed=0)
    res = register(ex.source, ex.target, method="kiss-matcher", refine="icp")
    R = res.T_target_source[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
    assert res.method == "kiss-matcher" and np.isnan(res.confidence) and not res.confident
    assert "no calibrated confidence" in res.message
    assert res.to_dict()["confidence"] is None  # JSON has no NaN
    assert set(res.timings) == {"features_s", "estimate_s", "icp_s"} and 0.0 <= res.icp_fitness <= 1.0


def test_register_refuses_a_budget_a_peer_does_not_have():
    pytest.importorskip("kiss_matcher")
    from yoho.errors import InputError
    from yoho.pipeline import register

    ex = example_pair(seed=0)
    with pytest.raises(InputError, match="no iteration budget"):
        register(ex.source, ex.target, method="kiss-matcher", iters=10)
    with pytest.raises(InputError, match="unknown method 'ransac'"):
        register(ex.source, ex.target, method="ransac")


def test_fpfh_ransac_without_open3d_fails_before_any_work(monkeypatch):
    _without(monkeypatch, "open3d")
    with pytest.raises(YohoError, match=r"yoho\[baselines\]"):
        make_method("fpfh-ransac")


@pytest.mark.parametrize("method", ["fpfh-ransac", "kiss-matcher"])
def test_merge_refuses_the_peers_with_the_reason(method):
    from yoho.errors import InputError
    from yoho.multiway import merge_scans

    ex = example_pair(seed=0)
    with pytest.raises(InputError, match="calibrated confidence"):
        merge_scans([ex.source, ex.target], method=method)


def test_every_command_offers_the_same_method_table():
    from yoho.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in ("register", "merge", "benchmark", "demo"):
        action = next(a for a in sub.choices[name]._actions if a.dest == "method")
        assert sorted(action.choices) == available_methods(), name
