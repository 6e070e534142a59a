"""The calibrated confidence: its features, fitting, the shipped model, the fallback rule."""

import numpy as np
import pytest

from yoho.confidence import (FEATURES, ConfidenceModel, Evidence, assess, feature_vector, fit,
                             precision_recall, shipped_model)
from yoho.ransac import runner_up_inliers
from yoho.geometry import make_transform


def _evidence(**kw):
    base = dict(num_inliers=40, num_correspondences=400, icp_fitness=0.6, icp_rmse=0.01, overlap=0.5,
                inlier_spread=0.5, runner_up=10, rotation_agreement=0.75)
    return Evidence(**{**base, **kw})


def test_feature_vector_values_and_order():
    x = feature_vector(_evidence(), 0.025)
    assert len(x) == len(FEATURES)
    v = dict(zip(FEATURES, x))
    assert v["log_inliers"] == pytest.approx(np.log(41))
    assert v["inlier_ratio"] == pytest.approx(0.1)
    assert v["icp_rmse_voxels"] == pytest.approx(0.4)
    assert v["log_inlier_spread_voxels"] == pytest.approx(np.log1p(20))
    assert v["runner_up_ratio"] == pytest.approx(0.25)
    # no overlap at all: the residual counts as the 2-voxel gate; no inliers: fully ambiguous
    none = dict(zip(FEATURES, feature_vector(_evidence(num_inliers=0, icp_rmse=None), 0.025)))
    assert none["icp_rmse_voxels"] == 2.0 and none["runner_up_ratio"] == 1.0 and none["inlier_ratio"] == 0.0
    # a model picks its own features, in its own order
    assert feature_vector(_evidence(), 0.025, ("overlap", "log_inliers")).tolist() == [0.5, pytest.approx(np.log(41))]


def test_a_model_of_fewer_features_still_predicts():
    old = ConfidenceModel([1.0, 0.0, 0.0, 0.0], 0.0, [3.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0],
                          ("log_inliers", "inlier_ratio", "icp_fitness", "icp_rmse_voxels"))
    strong = assess(_evidence(num_inliers=200), 0.025, model=old)
    weak = assess(_evidence(num_inliers=3), 0.025, model=old)
    assert strong.confident and not weak.confident and "only 3 of 400" in weak.message


def test_fit_separates_and_reports_precision_recall(rng):
    good = [_evidence(num_inliers=int(rng.integers(40, 200)), rotation_agreement=rng.uniform(0.6, 1.0),
                      runner_up=int(rng.integers(0, 10))) for _ in range(60)]
    bad = [_evidence(num_inliers=int(rng.integers(5, 60)), rotation_agreement=rng.uniform(0.0, 0.4),
                     runner_up=int(rng.integers(5, 60)), icp_fitness=rng.uniform(0.0, 0.4)) for _ in range(60)]
    x = np.array([feature_vector(e, 0.025) for e in good + bad])
    y = np.array([1] * 60 + [0] * 60)
    model = fit(x, y)
    assert model.features == FEATURES
    p, r = precision_recall(model.predict(x), y)
    assert p > 0.95 and r > 0.9
    with pytest.raises(ValueError, match="both"):
        fit(x[:60], y[:60])


def test_without_any_model_the_inlier_rule_decides(monkeypatch):
    import yoho.confidence

    monkeypatch.setattr(yoho.confidence, "shipped_model", lambda: None)
    assert assess(_evidence(num_inliers=12), 0.025, min_inliers=10).confidence == 1.0
    assert assess(_evidence(num_inliers=9), 0.025, min_inliers=10).confidence == 0.0


def test_shipped_model_names_features_it_can_compute():
    model = shipped_model()
    assert model is not None and set(model.features) <= set(FEATURES)
    assert 0.0 <= float(model.predict(feature_vector(_evidence(), 0.025, model.features))) <= 1.0


def test_runner_up_counts_only_hypotheses_far_from_the_result():
    T = np.eye(4)
    src = np.zeros((5, 3))
    near = make_transform(np.eye(3), [0.01, 0, 0])
    far_t = make_transform(np.eye(3), [1.0, 0, 0])
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    far_r = make_transform(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), [0, 0, 0])
    hyps = np.stack([near, far_t, far_r])
    counts = np.array([50, 7, 9])
    assert runner_up_inliers(hyps[:, :3, :3], hyps[:, :3, 3], counts, T, src, 0.075) == 9
    assert runner_up_inliers(hyps[:1, :3, :3], hyps[:1, :3, 3], counts[:1], T, src, 0.075) == 0
