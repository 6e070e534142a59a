"""The calibrated confidence: its features, fitting, the shipped model, the fallback rule."""

import numpy as np
import pytest

from yoho.confidence import (CONDITIONING_FLOOR, FEATURES, ConfidenceModel, Evidence, assess, feature_vector, fit,
                             precision_recall, shipped_model)
from yoho.errors import InputError
from yoho.matching import MATCHINGS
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
    # the overlap conditioning as log10, floored where too little overlaps to measure it
    assert dict(zip(FEATURES, feature_vector(_evidence(overlap_conditioning=0.01), 0.025)))["log_conditioning"] == \
        pytest.approx(-2.0)
    assert dict(zip(FEATURES, feature_vector(_evidence(overlap_conditioning=0.0), 0.025)))["log_conditioning"] == \
        pytest.approx(np.log10(CONDITIONING_FLOOR))
    assert np.isnan(dict(zip(FEATURES, feature_vector(_evidence(), 0.025)))["log_conditioning"])  # not measured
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

    monkeypatch.setattr(yoho.confidence, "shipped_model", lambda matching="mutual", second=False: None)
    assert assess(_evidence(num_inliers=12), 0.025, min_inliers=10).confidence == 1.0
    assert assess(_evidence(num_inliers=9), 0.025, min_inliers=10).confidence == 0.0


@pytest.mark.parametrize("matching", MATCHINGS)
def test_shipped_model_names_features_it_can_compute(matching):
    model = shipped_model(matching)
    assert model is not None and set(model.features) <= set(FEATURES)
    assert 0.0 <= float(model.predict(feature_vector(_evidence(), 0.025, model.features))) <= 1.0
    assert model.info.get("matching", "mutual") == matching  # fitted on registrations of its own matching


def test_each_matching_is_judged_by_its_own_model():
    ev = _evidence()
    for matching in MATCHINGS:
        expected = float(shipped_model(matching).predict(feature_vector(ev, 0.025, shipped_model(matching).features)))
        assert assess(ev, 0.025, matching=matching).confidence == pytest.approx(expected)
    assert assess(ev, 0.025, matching="union").confidence != assess(ev, 0.025).confidence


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


def test_features_not_measured_count_as_the_mean():
    """A model with the geometric features, given evidence that lacks them (None: no ICP, no
    plausible sensor), predicts as if they sat at their means."""
    names = ("log_inliers", "free_space_conflict", "log_icp_shift_voxels")
    model = ConfidenceModel([1.0, -2.0, -1.0], 0.2, [3.0, 0.02, 1.0], [1.0, 0.05, 0.5], names)
    ev = _evidence(num_inliers=60)
    x = feature_vector(ev, 0.025, names)
    assert np.isnan(x[1:]).all()
    at_mean = model.predict(np.array([x[0], 0.02, 1.0]))
    assert model.predict(x) == pytest.approx(at_mean)
    conflicting = feature_vector(_evidence(num_inliers=60, free_space_conflict=0.3, icp_shift=0.0,
                                           fine_fitness=0.3), 0.025, names)
    assert model.predict(conflicting) < at_mean


def test_alignment_evidence_sees_the_flipped_room_and_the_icp_shift():
    """Two scans of a nearly symmetric room (tests/test_visibility.py): at the true pose little
    lies in free space and most of the source sits within a voxel of the target; 180 degrees
    turned, which fits the walls, the free-space conflict is large. The ICP shift is the RMS
    move of the source's points between the two estimates; a georeferenced frame (its origin
    far from the scan) leaves the conflict unmeasured."""
    from test_visibility import FLIP, _poses, _scan

    from yoho.confidence import alignment_evidence
    from yoho.geometry import invert_transform
    from yoho.icp import DEGENERATE_CONDITIONING, overlap_conditioning, prepare_icp_cloud

    (T_wt, T_ws) = _poses()
    target, source = _scan(T_wt[:3, 3], seed=1), _scan(T_ws[:3, 3], seed=2)
    ct, cs = prepare_icp_cloud(target, 0.05), prepare_icp_cloud(source, 0.05)
    T = invert_transform(T_wt) @ T_ws
    zero = np.zeros(3)
    right = alignment_evidence(cs, ct, T, T, zero, zero)
    assert right["free_space_conflict"] < 0.01 and right["fine_fitness"] > 0.5 and right["icp_shift"] == 0.0
    flipped = alignment_evidence(cs, ct, invert_transform(T_wt) @ FLIP @ T_ws, None, zero, zero)
    assert flipped["free_space_conflict"] > 0.05 and flipped["icp_shift"] is None
    moved = make_transform(np.eye(3), np.array([0.03, 0.04, 0.0])) @ T
    assert alignment_evidence(cs, ct, T, moved, zero, zero)["icp_shift"] == pytest.approx(0.05)
    far = np.array([5e5, 4e6, 0.0])  # the sensors as a georeferenced file's frame would put them
    assert alignment_evidence(cs, ct, T, T, far, zero)["free_space_conflict"] is None
    # the conditioning of the final estimate's overlap, as the registration reports it
    assert right["overlap_conditioning"] == pytest.approx(overlap_conditioning(cs, ct, T))
    assert right["overlap_conditioning"] > DEGENERATE_CONDITIONING  # a room pins the pose down


def test_fit_confidence_gives_old_records_the_geometric_evidence(tmp_path):
    """A pairs file recorded before the geometric fields existed: benchmarks/fit_confidence.py
    computes them from the fragments and both estimates, as the benchmark does now, so the rows
    carry finite values that tell the true pose from one 20 cm off."""
    import gzip
    import json
    import sys
    from pathlib import Path

    from conftest import make_tiny_benchmark
    from yoho.geometry import invert_transform

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from fit_confidence import _rows_from_pairs

    _, poses = make_tiny_benchmark(tmp_path / "data", n_fragments=4)
    T = invert_transform(poses[0]) @ poses[2]  # fragment 2 into fragment 0
    off = make_transform(np.eye(3), np.array([0.2, 0.0, 0.0])) @ T
    old = {"num_inliers": 30, "num_correspondences": 300, "icp_fitness": 0.5, "icp_rmse": 0.01, "overlap": 0.5,
           "inlier_spread": 0.4, "runner_up": 3, "rotation_agreement": 0.8}
    records = [{"method": "yoho-o", "benchmark": "3DMatch", "scene": "synthetic-room", "i": 0, "j": 2,
                "success": s, "icp_fitness": 0.5, "T_target_source": M.tolist(),
                "unrefined": {"T_target_source": T.tolist()}, "evidence": old}
               for s, M in ((True, T), (False, off))]
    path = tmp_path / "pairs.jsonl.gz"
    with gzip.open(path, "wt") as fh:
        fh.write(json.dumps({"header": True}) + "\n" + "".join(json.dumps(r) + "\n" for r in records))
    right, wrong = (dict(zip(FEATURES, r["x"])) for r in _rows_from_pairs(str(path), "yoho-o", str(tmp_path / "data")))
    assert right["log_icp_shift_voxels"] == 0.0 and wrong["log_icp_shift_voxels"] == pytest.approx(np.log1p(8.0))
    assert right["fine_fitness_ratio"] > wrong["fine_fitness_ratio"]
    assert np.isfinite(right["free_space_conflict"]) and np.isfinite(wrong["free_space_conflict"])
    assert np.isfinite(right["log_conditioning"]) and np.isfinite(wrong["log_conditioning"])
    # a record that has some geometric fields keeps them and gets only the missing ones
    records[0]["evidence"] = {**old, "fine_fitness": 0.123, "icp_shift": 0.0, "free_space_conflict": 0.0}
    with gzip.open(path, "wt") as fh:
        fh.write(json.dumps({"header": True}) + "\n" + json.dumps(records[0]) + "\n")
    (kept,) = (dict(zip(FEATURES, r["x"])) for r in _rows_from_pairs(str(path), "yoho-o", str(tmp_path / "data")))
    assert kept["fine_fitness_ratio"] == pytest.approx(0.123 / 0.5) and np.isfinite(kept["log_conditioning"])


def test_confident_means_the_models_own_threshold():
    """A model fitted to a target precision carries its threshold: a registration it gives 0.7
    is confident under a threshold of 0.5 and not under 0.8, and the threshold survives a save."""
    import dataclasses

    names = ("log_inliers",)
    logit = np.log(0.7 / 0.3)
    model = ConfidenceModel([1.0], logit - (np.log(41) - 3.0), [3.0], [1.0], names)
    assert assess(_evidence(), 0.025, model=model).confidence == pytest.approx(0.7)
    assert assess(_evidence(), 0.025, model=model).confident
    strict = dataclasses.replace(model, threshold=0.8)
    verdict = assess(_evidence(), 0.025, model=strict)
    assert not verdict.confident and "low confidence (0.70)" in verdict.message
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        strict.save(f"{d}/m.json")
        assert ConfidenceModel.load(f"{d}/m.json").threshold == 0.8


def _fit_confidence_module():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import fit_confidence

    return fit_confidence


def test_nested_threshold_is_chosen_without_the_held_out_scene():
    """Three scenes where one feature separates right from wrong, the third scene shifted so
    that its wrong registrations score as high as the others' right ones: the threshold each
    scene gets comes from the other scenes only, so the shifted scene's wrong ones are called
    confident (its precision falls), while reading the threshold off the held-out predictions
    themselves would have hidden that."""
    fc = _fit_confidence_module()
    rng = np.random.default_rng(0)
    x, y, scene = [], [], []
    for s, shift in (("a", 0.0), ("b", 0.0), ("c", 2.0)):
        labels = rng.integers(0, 2, 200)
        x.append(np.where(labels == 1, 2.0, 0.0)[:, None] + shift + rng.normal(0, 0.3, (200, 1)))
        y.append(labels)
        scene += [s] * 200
    x, y, scene = np.vstack(x), np.concatenate(y), np.array(scene)
    nested, called = fc.nested_threshold(x, y, scene, ("f",), target=0.95)
    assert set(nested["by_scene"]) == {"a", "b", "c"}
    assert nested["by_scene"]["a"]["precision"] > 0.95 and nested["by_scene"]["c"]["precision"] < 0.7
    assert nested["precision"] < 0.9  # pooled: the shifted scene's confident wrong ones count
    assert called.shape == y.shape and called[scene == "c"].mean() > called[scene == "a"].mean()
    p = fc.leave_scene_out(x, y, scene, ("f",))
    assert np.isfinite(p).all()
    ab = scene != "c"
    assert fc.threshold_reaching(p[ab], y[ab], 0.95) is not None  # a and b alone reach the target
    assert fc.threshold_reaching(np.where(y == 1, 0.2, 0.9), y, 0.95) is None  # nothing reaches it


def test_generated_rows_only_train_and_stay_out_of_their_home_scenes_folds():
    """Rows of generated scenes (``home`` not their own scene) are never held out or scored; a
    re-scan of scene c (home c) trains the folds of a and b but not c's, whose figures are
    exactly those without it; a procedural room (home "") trains every fold."""
    fc = _fit_confidence_module()
    rng = np.random.default_rng(0)

    def rows(name, shift, n=200):
        labels = rng.integers(0, 2, n)
        return np.where(labels == 1, 2.0, 0.0)[:, None] + shift + rng.normal(0, 0.3, (n, 1)), labels, [name] * n

    real = [rows("a", 0.0), rows("b", 0.0), rows("c", 2.0)]
    x, y, scene = np.vstack([r[0] for r in real]), np.concatenate([r[1] for r in real]), np.array(sum((r[2] for r in real), []))
    base, _ = fc.nested_threshold(x, y, scene, ("f",), target=0.95)
    base_p = fc.leave_scene_out(x, y, scene, ("f",))
    rx, ry, rs = rows("c.rescan0", 2.0)
    x2, y2, scene2 = np.vstack([x, rx]), np.concatenate([y, ry]), np.array([*scene, *rs])
    home2 = np.array([*scene, *["c"] * len(rs)])
    with_rescan, called = fc.nested_threshold(x2, y2, scene2, ("f",), target=0.95, home=home2)
    assert set(with_rescan["by_scene"]) == {"a", "b", "c"} and not called[len(y):].any()
    assert with_rescan["by_scene"]["c"] == base["by_scene"]["c"]  # c's fold never saw its re-scan
    p = fc.leave_scene_out(x2, y2, scene2, ("f",), home=home2)
    assert np.isnan(p[len(y):]).all()
    assert np.array_equal(p[:len(y)][scene == "c"], base_p[scene == "c"])
    assert not np.allclose(p[:len(y)][scene == "a"], base_p[scene == "a"])  # a's fold trained on it
    ox, oy, os_ = rows("room-0", 2.0)
    x3, y3, scene3 = np.vstack([x, ox]), np.concatenate([y, oy]), np.array([*scene, *os_])
    p3 = fc.leave_scene_out(x3, y3, scene3, ("f",), home=np.array([*scene, *[""] * len(os_)]))
    assert not np.allclose(p3[:len(y)][scene == "c"], base_p[scene == "c"])  # the room trains c's fold too


def test_fit_confidence_rows_cache_is_keyed_by_its_inputs(tmp_path):
    """The cached rows are read back only for the same pairs files and options."""
    import argparse

    fc = _fit_confidence_module()
    pairs, weights = tmp_path / "p.jsonl", tmp_path / "w.npz"
    pairs.write_text("{}\n")
    weights.write_bytes(b"w")
    args = argparse.Namespace(pairs=[str(pairs)], pair_weights=[str(weights)], pair_second_weights=None,
                              method="yoho-o", matching="mutual", negatives=30, seed=0)
    rows = [{"scene": "s", "kind": "3DMatch", "label": 1, "rre_deg": 1.0, "x": [0.0] * len(FEATURES)}]
    cache = tmp_path / "rows.json.gz"
    assert fc.load_rows(str(cache), args) is None
    fc.save_rows(str(cache), args, rows)
    assert fc.load_rows(str(cache), args) == rows
    args.negatives = 10
    assert fc.load_rows(str(cache), args) is None
    args.negatives = 30
    args.matching = "union"  # rows of union registrations are not those of mutual ones
    assert fc.load_rows(str(cache), args) is None
    args.matching = "mutual"
    assert fc.load_rows(str(cache), args) == rows
    args.pair_second_weights = [str(weights)]  # negatives registered with two networks are other rows
    assert fc.load_rows(str(cache), args) is None
    args.pair_second_weights = None
    pairs.write_text("{}\n{}\n")
    assert fc.load_rows(str(cache), args) is None


def test_confidence_screen_adds_the_generated_rows_to_the_fits_only(tmp_path, capsys):
    """The screen with generated rows: each named candidate gets a twin fitted with them; the
    scored rows, and so the pair counts behind precision and recall, stay the real ones."""
    import gzip
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "screens"))
    import confidence_screen as cs

    rng = np.random.default_rng(0)

    def rows(scene, n, kind="3DMatch"):
        labels = rng.integers(0, 2, n)
        x = rng.normal(0, 0.3, (n, len(FEATURES))) + labels[:, None]
        return [{"scene": scene, "kind": kind, "label": int(v), "rre_deg": 3.0 if v == 0 else 1.0, "x": r.tolist()}
                for r, v in zip(x, labels)]

    real = rows("a", 120) + rows("b", 120) + rows("c", 120)
    generated = rows("c.rescan0", 80) + rows("procedural-room-000", 80)
    for name, rows_ in (("real", real), ("generated", generated)):
        with gzip.open(tmp_path / f"{name}.json.gz", "wt") as fh:
            json.dump({"key": {}, "rows": rows_}, fh)
    folder = tmp_path / "scenes"
    for scene, source in (("c.rescan0", "c"), ("procedural-room-000", None)):
        (folder / "fragments" / scene).mkdir(parents=True)
        (folder / "fragments" / scene / "scene.json").write_text(json.dumps({"source_scene": source}))
    assert cs.generated_homes(folder) == {"c.rescan0": "c", "procedural-room-000": ""}
    out = tmp_path / "screen.json"
    assert cs.main(["--rows", str(tmp_path / "real.json.gz"), "--generated-rows", str(tmp_path / "generated.json.gz"),
                    "--generated", str(folder), "--out", str(out)]) == 0
    report = json.loads(out.read_text())["candidates"]
    twins = [n for n in report if n.endswith("with the generated scenes' rows")]
    assert len(twins) == len(cs.WITH_GENERATED)
    positives = sum(r["label"] for r in real)
    for name in twins:
        res = report[name]
        assert set(res["by_scene"]) == {"a", "b", "c"}
        assert round(res["recall_rr"] * positives) == pytest.approx(res["recall_rr"] * positives, abs=1e-6)
    # rows made before the last feature existed: the candidates that need it are skipped, with a line
    short = [{**r, "x": r["x"][:-1]} for r in real]
    with gzip.open(tmp_path / "short.json.gz", "wt") as fh:
        json.dump({"key": {}, "rows": short}, fh)
    capsys.readouterr()
    assert cs.main(["--rows", str(tmp_path / "short.json.gz"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"skipped (rows made before {FEATURES[-1]} existed" in printed
    report = json.loads(out.read_text())["candidates"]
    assert "eleven (the geometric refit)" in report and not any(n.startswith("twelve") for n in report)
    with pytest.raises(SystemExit):  # the rows without their folder
        cs.main(["--rows", str(tmp_path / "real.json.gz"), "--generated-rows", str(tmp_path / "generated.json.gz"),
                 "--out", str(out)])
    assert "go together" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # rows of a scene the folder did not make
        cs.main(["--rows", str(tmp_path / "real.json.gz"), "--generated-rows", str(tmp_path / "real.json.gz"),
                 "--generated", str(folder), "--out", str(out)])
    assert "not generated scenes" in capsys.readouterr().err


def test_a_model_named_by_the_environment_replaces_the_shipped_mutual_one(tmp_path, monkeypatch):
    from yoho.confidence import MODEL_ENV

    shipped = shipped_model("mutual")
    other = ConfidenceModel(list(np.zeros(len(shipped.coef))), 2.0, shipped.mean, shipped.scale, shipped.features)
    other.save(tmp_path / "held_out.json")
    monkeypatch.setenv(MODEL_ENV, str(tmp_path / "held_out.json"))
    expected = 1.0 / (1.0 + np.exp(-2.0))  # no coefficients: the intercept alone
    assert assess(_evidence(), 0.025).confidence == pytest.approx(expected)
    assert assess(_evidence(), 0.025, matching="union").confidence != pytest.approx(expected)  # union keeps its own
    monkeypatch.setenv(MODEL_ENV, str(tmp_path / "absent.json"))
    with pytest.raises(InputError, match="absent.json"):
        shipped_model("mutual")
    monkeypatch.delenv(MODEL_ENV)
    assert shipped_model("mutual") is shipped


def test_two_networks_registrations_are_judged_by_their_own_model(tmp_path, monkeypatch):
    """shipped_model(second=True): the model of two networks' matches where the package has it,
    the one-network model where it does not; YOHO_CONFIDENCE_MODEL still names the mutual one."""
    from yoho import confidence
    from yoho.confidence import MODEL_ENV

    one = shipped_model("mutual")
    two = ConfidenceModel(list(np.zeros(len(one.coef))), -1.0, one.mean, one.scale, one.features)
    two.save(tmp_path / "two.json")
    monkeypatch.setattr(confidence, "SECOND_MODEL_PATH", tmp_path / "two.json")
    expected = 1.0 / (1.0 + np.exp(1.0))
    assert assess(_evidence(), 0.025, second=True).confidence == pytest.approx(expected)
    assert assess(_evidence(), 0.025).confidence != pytest.approx(expected)
    assert shipped_model("union", second=True) is shipped_model("union")  # union has no such model
    monkeypatch.setenv(MODEL_ENV, str(tmp_path / "two.json"))
    assert shipped_model("mutual", second=True) is shipped_model("mutual")
    monkeypatch.delenv(MODEL_ENV)
    monkeypatch.setattr(confidence, "SECOND_MODEL_PATH", tmp_path / "absent.json")
    assert shipped_model("mutual", second=True) is one
