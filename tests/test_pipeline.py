"""End to end with the shipped weights: the built-in example, bad inputs, determinism, CLI."""

import json

import numpy as np
import pytest

from yoho.cli import main
from yoho.errors import InputError
from yoho.geometry import apply_transform, make_transform, random_rotations, transform_errors
from yoho.io import write_ply
from yoho.nn import DEFAULT_WEIGHTS
from yoho.pipeline import register
from yoho.synthetic import example_pair

pytestmark = pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="no shipped weights")


@pytest.fixture(scope="module")
def example():
    return example_pair(seed=0)


@pytest.mark.parametrize("method", ["yoho-o", "yoho-c"])
def test_registers_the_builtin_example(example, method):
    res = register(example.source, example.target, method=method, seed=0)
    rre, rte = transform_errors(res.T_target_source, example.T_target_source)
    assert res.confident
    assert rre < 5.0 and rte < 0.1, (rre, rte)
    assert res.num_inliers >= 10 and 0 < res.inlier_ratio <= 1
    assert 0.5 <= res.confidence <= 1 and not res.degenerate and 0 < res.overlap_conditioning <= 1


def test_union_matching_registers_with_more_correspondences_and_its_own_confidence(example):
    from yoho.confidence import shipped_model

    mutual = register(example.source, example.target, seed=0)
    union = register(example.source, example.target, seed=0, matching="union")
    rre, rte = transform_errors(union.T_target_source, example.T_target_source)
    assert rre < 5.0 and rte < 0.1, (rre, rte)
    assert union.num_correspondences > mutual.num_correspondences
    assert union.confident and union.confidence != mutual.confidence
    model = shipped_model("union")
    assert model is not None and model.info["matching"] == "union" and model is not shipped_model("mutual")
    with pytest.raises(InputError, match="unknown matching 'ratio'"):
        register(example.source, example.target, matching="ratio")
    with pytest.raises(InputError, match="its own correspondences"):
        register(example.source, example.target, method="fpfh-ransac", matching="union")
    from yoho.multiway import merge_scans

    with pytest.raises(InputError, match="unknown matching 'ratio'"):
        merge_scans([example.source, example.target], matching="ratio")


def test_same_seed_same_result(example):
    a = register(example.source, example.target, seed=3)
    b = register(example.source, example.target, seed=3)
    np.testing.assert_array_equal(a.T_target_source, b.T_target_source)


def test_no_free_space_leaves_the_sensors_out_of_the_selection_and_the_confidence(example, monkeypatch):
    """By default the verifier gets each cloud's sensor at its file's origin (in the local frame
    register works in); with free_space=False it gets none, and the confidence's free-space
    evidence goes unmeasured. The example registers either way."""
    import yoho.pipeline as pipeline

    seen = {}
    real_verifier, real_evidence = pipeline.overlap_verifier, pipeline.alignment_evidence

    def verifier(source, target, config, sensors=None):
        seen["sensors"] = sensors
        return real_verifier(source, target, config, sensors)

    def evidence(*args):
        seen["conflict"] = (out := real_evidence(*args))["free_space_conflict"]
        return out

    monkeypatch.setattr(pipeline, "overlap_verifier", verifier)
    monkeypatch.setattr(pipeline, "alignment_evidence", evidence)
    for free_space in (True, False):
        res = register(example.source, example.target, seed=0, free_space=free_space)
        rre, rte = transform_errors(res.T_target_source, example.T_target_source)
        assert rre < 5.0 and rte < 0.1, (free_space, rre, rte)
        if free_space:
            assert len(seen["sensors"]) == 2 and seen["conflict"] is not None
        else:
            assert seen["sensors"] is None and seen["conflict"] is None


def _turned(real_estimate):
    """``real_estimate`` with its pick turned away from the true pose and the true pick as the
    only alternative (0 inliers for the turned one)."""
    from yoho.ransac import RansacResult

    def turned_estimate(*args, **kwargs):
        res, info = real_estimate(*args, **kwargs)
        turned = make_transform(random_rotations(1, seed=5)[0], [0.5, 0.0, 0.0]) @ res.T_target_source
        wrong = RansacResult(turned, np.zeros_like(res.inliers), res.num_hypotheses, res.num_inliers, 0.0,
                             _others=lambda k: [res][:k])
        return wrong, info

    return turned_estimate


def test_a_pick_that_is_not_confident_gives_way_to_a_more_confident_alternative(example, monkeypatch):
    """RANSAC's pick turned away from the true pose, with the true one as its only alternative:
    register judges both and returns the true, confident one; with no alternatives judged
    (RETRY_ALTERNATIVES = 0) the turned pick stays, not confident."""
    import yoho.pipeline as pipeline

    monkeypatch.setattr(pipeline, "estimate", _turned(pipeline.estimate))
    res = register(example.source, example.target, seed=0)
    rre, rte = transform_errors(res.T_target_source, example.T_target_source)
    assert res.confident and rre < 5.0 and rte < 0.1, (rre, rte)
    monkeypatch.setattr(pipeline, "RETRY_ALTERNATIVES", 0)
    res = register(example.source, example.target, seed=0)
    assert not res.confident and transform_errors(res.T_target_source, example.T_target_source)[0] > 15.0


def test_the_merge_takes_a_second_look_only_when_asked(example, monkeypatch):
    """The merge's registration turned away from the true pose, with the true one as its only
    alternative: by default (no second look) the turned pick stays, not confident, and the scan
    is left out; with second_look the true, confident one places it, with its own inliers."""
    import yoho.multiway as multiway
    from yoho import pipeline

    monkeypatch.setattr(pipeline, "estimate", _turned(pipeline.estimate))  # under estimate_matched
    clouds = [example.target, example.source]
    plain = multiway.merge_scans(clouds, seed=0, join=False)
    assert not plain.pairs[0].confident and not plain.connected[1]
    looked = multiway.merge_scans(clouds, seed=0, join=False, second_look=True)
    assert looked.pairs[0].confident and all(looked.connected) and looked.pairs[0].num_inliers >= 10
    rre, rte = transform_errors(looked.T_world_scan[1], example.T_target_source)
    assert rre < 5.0 and rte < 0.1, (rre, rte)


def test_arbitrary_rotation_of_the_source(example):
    R = make_transform(random_rotations(1, seed=21)[0], [1.0, -2.0, 0.5])
    moved = apply_transform(R, example.source)
    res = register(moved, example.target, seed=0)
    rre, rte = transform_errors(res.T_target_source @ R, example.T_target_source)
    assert rre < 5.0 and rte < 0.1, (rre, rte)


def test_unrelated_clouds_give_low_confidence_not_silent_identity(rng):
    a = example_pair(seed=0).source
    b = rng.uniform(-2, 2, size=(4000, 3))
    res = register(a, b, seed=0)
    assert not res.confident
    assert "low confidence" in res.message


@pytest.mark.parametrize("bad, match", [
    (np.zeros((0, 3)), "empty"),
    (np.full((100, 3), np.nan), "NaN"),
    (np.random.default_rng(0).uniform(size=(5, 3)), "only"),
])
def test_bad_input_raises_clear_errors(example, bad, match):
    with pytest.raises(InputError, match=match):
        register(bad, example.target)


def test_planar_input_is_reported_as_degenerate(rng):
    xy = rng.uniform(-2, 2, size=(20000, 2))
    plane = np.column_stack([xy, 0.0005 * rng.normal(size=len(xy))])
    with pytest.raises(InputError, match="planar"):
        register(plane, plane + 0.1)


def test_millimetre_input_warns(example):
    with pytest.warns(UserWarning, match="millimetres"):
        with pytest.raises(InputError):
            register(example.source * 1000, example.target * 1000)


def test_cli_register_json_and_errors(example, tmp_path, capsys):
    write_ply(tmp_path / "s.ply", example.source)
    write_ply(tmp_path / "t.ply", example.target)
    code = main(["register", str(tmp_path / "s.ply"), str(tmp_path / "t.ply"), "--json",
                 "--out", str(tmp_path / "T.txt"), "--save-merged", str(tmp_path / "m.ply")])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    T = np.array(out["T_target_source"])
    rre, rte = transform_errors(T, example.T_target_source)
    assert rre < 5.0 and rte < 0.1
    np.testing.assert_allclose(np.loadtxt(tmp_path / "T.txt"), T, rtol=1e-8)
    assert (tmp_path / "m.ply").exists()
    with pytest.raises(SystemExit) as stop:
        main(["register", str(tmp_path / "s.ply"), str(tmp_path / "t.ply"), "--matching", "ratio"])
    assert stop.value.code == 2 and "invalid choice: 'ratio'" in capsys.readouterr().err
    code = main(["benchmark", "--data", str(tmp_path), "--method", "fpfh-ransac", "--matching", "union"])
    err = capsys.readouterr().err
    assert code == 2 and "its own correspondences" in err and "Traceback" not in err
    code = main(["register", str(tmp_path / "missing.ply"), str(tmp_path / "t.ply")])
    err = capsys.readouterr().err
    assert code == 2 and "no such file" in err and "Traceback" not in err


def test_a_second_network_in_register_and_its_bad_uses(example, tmp_path, capsys, monkeypatch):
    from yoho import confidence

    one = register(example.source, example.target, seed=0)
    # the same network twice adds no match: the same registration, judged alike by the same model
    monkeypatch.setattr(confidence, "SECOND_MODEL_PATH", tmp_path / "absent.json")
    two = register(example.source, example.target, seed=0, second_weights=str(DEFAULT_WEIGHTS))
    np.testing.assert_allclose(two.T_target_source, one.T_target_source)
    assert (two.num_correspondences, two.num_inliers, two.confidence) == (
        one.num_correspondences, one.num_inliers, one.confidence)
    monkeypatch.undo()
    for bad, said in (({"method": "yoho-c"}, "yoho-o with mutual"), ({"matching": "union"}, "yoho-o with mutual"),
                      ({"method": "fpfh-ransac"}, "yoho-o with mutual")):
        with pytest.raises(InputError, match=said):
            register(example.source, example.target, second_weights=str(DEFAULT_WEIGHTS), **bad)
    write_ply(tmp_path / "s.ply", example.source)
    write_ply(tmp_path / "t.ply", example.target)
    code = main(["register", str(tmp_path / "s.ply"), str(tmp_path / "t.ply"), "--second-weights",
                 str(tmp_path / "none.npz")])
    err = capsys.readouterr().err
    assert code != 0 and "none.npz" in err and "not found" in err and "Traceback" not in err
    code = main(["benchmark", "--data", str(tmp_path), "--method", "yoho-c", "--second-weights", str(DEFAULT_WEIGHTS)])
    err = capsys.readouterr().err
    assert code == 2 and "yoho-o with mutual" in err and "Traceback" not in err


def test_the_shipped_second_network_by_name(example, tmp_path, monkeypatch, capsys):
    import yoho.nn

    # "shipped" names the package's second network; here a copy of the first stands in for it
    stand_in = tmp_path / "yoho_pn_two_scale.npz"
    stand_in.write_bytes(DEFAULT_WEIGHTS.read_bytes())
    monkeypatch.setattr(yoho.nn, "SECOND_WEIGHTS", stand_in)
    assert yoho.nn.second_weights_path("shipped") == str(stand_in)
    assert yoho.nn.second_weights_path("w.npz") == "w.npz" and yoho.nn.second_weights_path(None) is None
    one = register(example.source, example.target, seed=0)
    two = register(example.source, example.target, seed=0, second_weights="shipped")
    np.testing.assert_allclose(two.T_target_source, one.T_target_source)
    from yoho.pipeline import YohoMethod

    assert YohoMethod("yoho-o", num_keypoints=100, second_weights="shipped").second is not None
    # a package without it says so in one line, before the work
    monkeypatch.setattr(yoho.nn, "SECOND_WEIGHTS", tmp_path / "absent.npz")
    write_ply(tmp_path / "s.ply", example.source)
    write_ply(tmp_path / "t.ply", example.target)
    code = main(["register", str(tmp_path / "s.ply"), str(tmp_path / "t.ply"), "--second-weights", "shipped"])
    err = capsys.readouterr().err
    assert code != 0 and "no shipped second network" in err and "Traceback" not in err


def test_two_networks_registrations_are_judged_by_the_two_networks_model(example, tmp_path, monkeypatch):
    """register(second_weights=...) takes its confidence from confidence.SECOND_MODEL_PATH; one
    network keeps the one-network model."""
    from yoho import confidence

    one = confidence.shipped_model("mutual")
    flat = confidence.ConfidenceModel([0.0] * len(one.coef), -3.0, one.mean, one.scale, one.features)
    flat.save(tmp_path / "two.json")
    monkeypatch.setattr(confidence, "SECOND_MODEL_PATH", tmp_path / "two.json")
    two = register(example.source, example.target, seed=0, second_weights=str(DEFAULT_WEIGHTS))
    assert two.confidence == pytest.approx(1.0 / (1.0 + np.exp(3.0))) and not two.confident
    assert register(example.source, example.target, seed=0).confident


def test_the_shipped_two_networks_confidence_goes_with_the_shipped_weights():
    import hashlib

    from yoho.confidence import FEATURES, SECOND_MODEL_PATH, shipped_model

    model = shipped_model("mutual", second=True)
    assert SECOND_MODEL_PATH.is_file() and model is not shipped_model("mutual")
    assert model.info["two_networks"] and model.info["matching"] == "mutual"
    assert model.info["weights_sha1"] == hashlib.sha1(DEFAULT_WEIGHTS.read_bytes()).hexdigest()[:12]
    assert set(model.features) <= set(FEATURES) and 0.5 <= model.threshold < 1.0


def test_cli_demo(capsys):
    assert main(["demo"]) == 0
    assert "success" in capsys.readouterr().out


def _room_scans(n=3, step=0.4):
    # Views 0.4 rad apart by default: every pair overlaps well, so all pairs register.
    from yoho.pointops import voxel_downsample
    from yoho.synthetic import look_at, make_room, render_depth_scan

    prims = make_room(0)
    poses, clouds = [], []
    for k in range(n):
        yaw = 0.5 + step * k
        eye = np.array([0.1 * k, 0.0, 1.5])
        pose = look_at(eye, eye + np.array([np.cos(yaw), np.sin(yaw), -0.45]))
        poses.append(pose)
        clouds.append(voxel_downsample(render_depth_scan(prims, pose, seed=k, width=240, height=180), 0.025))
    return poses, clouds


@pytest.mark.parametrize("solver", ["irls", "open3d"])
def test_merge_three_scans(solver):
    pytest.importorskip("open3d") if solver == "open3d" else None
    from yoho.geometry import invert_transform
    from yoho.multiway import merge_scans

    poses, clouds = _room_scans()
    turned = solver == "irls"  # issue 41's rule under measurement: the turned fits, measured on request
    res = merge_scans(clouds, seed=0, solver=solver, turned_fit=turned)
    assert all(res.connected) and not res.unplaced
    assert len(res.pairs) == 3 and len(res.edges_used) >= 2
    # measured for every confident registration with turned_fit, for none without
    assert all((p.turned_fit is not None) == (turned and p.confident) for p in res.pairs)
    assert not turned or all(p.turned_fit < 0.9 for p in res.pairs if p.confident)  # a furnished room
    for k in (1, 2):
        rre, rte = transform_errors(res.T_world_scan[k], invert_transform(poses[0]) @ poses[k])
        assert rre < 2.0 and rte < 0.05


def test_cli_merge_writes_poses_json_and_names_the_unplaced(tmp_path, capsys, rng):
    from yoho.geometry import invert_transform

    poses, clouds = _room_scans()
    paths = []
    for k, c in enumerate(clouds):
        write_ply(tmp_path / f"scan{k}.ply", c)
        paths.append(str(tmp_path / f"scan{k}.ply"))
    write_ply(tmp_path / "noise.ply", rng.uniform(-2, 2, size=(4000, 3)))  # overlaps nothing
    # a flat wall: valid input, but no keypoint has a non-planar neighbourhood to describe;
    # the merge leaves it out with that reason instead of failing on it
    xy = np.stack(np.meshgrid(np.arange(0, 2, 0.02), np.arange(0, 2, 0.02)), -1).reshape(-1, 2)
    write_ply(tmp_path / "wall.ply", np.column_stack([xy, np.full(len(xy), 2.0)]))
    code = main(["merge", *paths, str(tmp_path / "noise.ply"), str(tmp_path / "wall.ply"),
                 "--out", str(tmp_path / "m.ply"), "--poses", str(tmp_path / "poses.json")])
    out = json.loads((tmp_path / "poses.json").read_text())
    assert code == 3  # two scans unplaced
    assert set(out["T_world_scan"]) == {"scan0.ply", "scan1.ply", "scan2.ply"}
    assert list(out["unplaced"]) == ["noise.ply", "wall.ply"] and "no registration" in out["unplaced"]["noise.ply"]
    assert "not registered" in out["unplaced"]["wall.ply"] and "non-planar" in out["unplaced"]["wall.ply"]
    assert out["components"] == [{"frame": "scan0.ply", "scans": ["scan0.ply", "scan1.ply", "scan2.ply"]}]
    for k in range(3):
        scan = out["scans"][f"scan{k}.ply"]
        assert scan["component"] == 0 and scan["support"] == 2 and not scan["weakly_supported"]
        assert scan["uncertainty"]["rotation_deg"] < 2.0 and scan["uncertainty"]["translation"] < 0.05
    np.testing.assert_allclose(out["T_world_scan"]["scan0.ply"], np.eye(4))
    rre, rte = transform_errors(np.array(out["T_world_scan"]["scan2.ply"]), invert_transform(poses[0]) @ poses[2])
    assert rre < 2.0 and rte < 0.05
    assert "NOT IN THE SCENE" in capsys.readouterr().out and (tmp_path / "m.ply").exists()
    # every join with its evidence: two joins put three scans together, each held by agreeing
    # registrations of the scans it joins, and nothing undone
    assert len(out["joins"]) == 2 and out["joins_undone"] == [] and out["single_registration_joins"] == []
    assert out["contradicted_registrations"] == []
    for j in out["joins"]:
        assert j["in_scene"] and j["evidence"] > 0 and j["agreeing"]
        assert {a for a, b, _ in j["agreeing"]} | {b for a, b, _ in j["agreeing"]} <= set(j["group_a"] + j["group_b"])


def _true_records(poses, n, rng, wrong=()):
    """PairRecords of every pair of ``n`` scans from the true poses, with small noise and
    confidence 0.85; the pairs in ``wrong`` get a gross error and confidence 0.95."""
    from yoho.geometry import invert_transform, make_transform, random_rotations
    from yoho.multiway import PairRecord

    out = []
    for a in range(n):
        for b in range(a + 1, n):
            T = invert_transform(poses[a]) @ poses[b] @ make_transform(np.eye(3), rng.normal(size=3) * 0.005)
            conf = 0.85
            if (a, b) in wrong:
                T, conf = make_transform(random_rotations(1, rng)[0], rng.uniform(-1, 1, 3)) @ T, 0.95
            out.append(PairRecord(a, b, T, 60, 0.1, 0.5, conf, conf >= 0.5, 0.01))
    return out


def test_the_merge_judges_its_registrations_by_the_model_of_its_own_selection():
    """The merge keeps the hypothesis selection of 2026-12-23 and the confidence model fitted on
    its registrations (confidence.MERGE_MODEL_PATHS), not register's."""
    from yoho.confidence import Evidence, feature_vector, merge_model, shipped_model
    from yoho.multiway import merge_scans

    _, clouds = _room_scans()
    res = merge_scans(clouds, seed=0)
    model, other = merge_model(), shipped_model()
    assert model.info != other.info  # two fits, so a registration's confidence tells which judged it
    for p in res.pairs:
        x = feature_vector(Evidence(**p.evidence), 0.025, model.features)
        assert p.confidence == pytest.approx(float(model.predict(x)))
        assert p.confident == (p.confidence >= model.threshold)
    assert any(float(other.predict(feature_vector(Evidence(**p.evidence), 0.025, other.features)))
               != pytest.approx(p.confidence) for p in res.pairs)


def test_merge_rejects_deliberately_wrong_registrations(rng):
    """Six scans of a room, all 15 pairs registered; three registrations are wrong and more
    confident than the right ones. Cycle consistency rejects exactly those three and every
    scan is placed right."""
    from yoho.geometry import invert_transform
    from yoho.multiway import place_scans

    poses, clouds = _room_scans(n=6, step=0.3)
    wrong = {(0, 3), (1, 4), (2, 5)}
    records = _true_records(poses, 6, rng, wrong)
    res = place_scans(clouds, records, 0.025)
    assert {(records[k].a, records[k].b) for k in res.edges_rejected} == wrong
    assert all(res.connected) and not res.unplaced and res.anchors == [0]
    # the merged poses contradict exactly the three wrong registrations: the user is told of them
    assert {(records[k].a, records[k].b) for k in res.contradicted} == wrong
    for k in range(6):
        rre, rte = transform_errors(res.T_world_scan[k], invert_transform(poses[0]) @ poses[k])
        assert rre < 1.0 and rte < 0.03


def test_merge_places_the_largest_component_and_lists_the_rest(rng):
    """Scan 0 overlaps nothing: the scene is the other scans, in the frame of scan 1."""
    from yoho.geometry import invert_transform
    from yoho.multiway import PairRecord, place_scans

    poses, clouds = _room_scans(n=5, step=0.3)
    records = [r for r in _true_records(poses, 5, rng) if r.a != 0]
    records += [PairRecord(0, b, np.eye(4), 2, 0.001, 0.0, 0.01, False, None) for b in range(1, 5)]
    res = place_scans(clouds, records, 0.025)
    assert res.anchors == [1] and res.component == [None, 0, 0, 0, 0]
    assert "estimate" in res.unplaced[0] and res.T_world_scan[0] is None
    for k in range(1, 5):
        rre, rte = transform_errors(res.T_world_scan[k], invert_transform(poses[1]) @ poses[k])
        assert rre < 1.0 and rte < 0.03


def test_a_group_left_apart_says_which_join_was_refused_and_why(rng):
    """Two groups of three scans, each registered rightly within (0.97), and between them one
    right registration (0.90) and one turned (0.85): the second group stays a further
    component, and both the reason of its scans and poses.json's ``joins_refused`` say that one
    registration stood against another."""
    from yoho.cli.merge import poses_document
    from yoho.geometry import make_transform, random_rotations
    from yoho.multiway import PairRecord, place_scans

    poses, clouds = _room_scans(n=6, step=0.3)
    within = {(0, 1), (0, 2), (1, 2), (3, 4), (3, 5), (4, 5)}
    records = [PairRecord(r.a, r.b, r.T_a_b, r.num_inliers, r.inlier_ratio, r.icp_fitness,
                          0.90 if (r.a, r.b) == (2, 3) else 0.97, True, r.icp_rmse)
               for r in _true_records(poses, 6, rng) if (r.a, r.b) in within | {(2, 3)}]
    records.append(PairRecord(0, 5, make_transform(random_rotations(1, rng)[0], rng.uniform(-1, 1, 3)), 60, 0.1, 0.5,
                              0.85, True, 0.01))
    res = place_scans(clouds, records, 0.025, free_space=False)
    assert res.component == [0, 0, 0, 1, 1, 1]
    why = res.not_in_scene()
    assert set(why) == {3, 4, 5} and all("stands against another" in why[k] for k in (3, 4, 5))
    doc = poses_document(res, [f"s{k}.ply" for k in range(6)])
    [refused] = doc["joins_refused"]
    assert sorted([refused["group_a"], refused["group_b"]]) == [["s0.ply", "s1.ply", "s2.ply"],
                                                                ["s3.ply", "s4.ply", "s5.ply"]]
    assert refused["agreeing"] == [["s2.ply", "s3.ply", 0.9]] and "stands against another" in refused["reason"]


def test_join_components_registers_a_group_and_a_scan_onto_the_scene(rng):
    """Five scans: two groups, and a scan, whose registrations with each other found next to
    nothing. The first solve leaves two components and an unplaced scan; registering the
    group's merged cloud and the scan onto the merged scans of the scene they share inliers
    with places all five right, each join recorded as a round-2 registration from the scene's
    first scan."""
    from yoho.geometry import invert_transform
    from yoho.multiway import PairRecord, join_components, place_scans
    from yoho.pipeline import YohoConfig

    poses, clouds = _room_scans(n=5, step=0.25)
    records = [r for r in _true_records(poses, 5, rng) if (r.a, r.b) in {(0, 1), (3, 4)}]
    records += [PairRecord(a, b, np.eye(4), 4, 0.001, 0.0, 0.01, False, None)  # found next to nothing
                for a in range(5) for b in range(a + 1, 5) if (a, b) not in {(0, 1), (3, 4)}]
    before = place_scans(clouds, records, 0.025)
    assert before.component == [0, 0, None, 1, 1]
    res = join_components(clouds, records, before, YohoConfig(0.025), "yoho-o", None, "icp", 0)
    assert res.component == [0] * 5 and res.anchors == [0]
    joins = [p for p in res.pairs if p.round == 2]
    assert [(p.a, p.b) for p in joins] == [(0, 3), (0, 2)] and all(p.confident for p in joins)
    for k in range(5):
        rre, rte = transform_errors(res.T_world_scan[k], invert_transform(poses[0]) @ poses[k])
        assert rre < 2.0 and rte < 0.05, (k, rre, rte)
    assert join_components(clouds, res.pairs, res, YohoConfig(0.025), "yoho-o", None, "icp", 0) is res


def test_merge_fails_fast_on_unwritable_outputs_and_missing_extras(tmp_path, monkeypatch, capsys):
    """Before any work: --poses into a missing folder, --out a folder, --plot without
    matplotlib are one-line errors (exit 2), not a traceback after the merge."""
    import yoho.multiway
    import yoho.plots
    from yoho.errors import YohoError

    def no_work(*a, **k):
        raise AssertionError("the merge started")

    monkeypatch.setattr(yoho.multiway, "merge_scans", no_work)
    scans = []
    for k in range(2):
        write_ply(tmp_path / f"s{k}.ply", np.random.default_rng(k).uniform(size=(100, 3)))
        scans.append(str(tmp_path / f"s{k}.ply"))
    out = str(tmp_path / "m.ply")
    assert main(["merge", *scans, "--out", out, "--poses", str(tmp_path / "nope" / "poses.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["merge", *scans, "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err

    def missing():
        raise YohoError("--plot needs matplotlib: pip install 'yoho[plot]'")

    monkeypatch.setattr(yoho.plots, "pyplot", missing)
    assert main(["merge", *scans, "--out", out, "--plot", str(tmp_path / "p.png")]) == 2
    assert "matplotlib" in capsys.readouterr().err
    assert main(["register", *scans, "--out", str(tmp_path / "x" / "T.txt")]) == 2
    assert main(["benchmark", "--data", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err


def test_candidate_pairs_grow_about_linearly_for_large_sets(rng):
    from yoho.multiway import candidate_pairs

    small = [rng.normal(size=(20, 8)) for _ in range(5)]
    assert len(candidate_pairs(small)) == 10
    large = [rng.normal(size=(20, 8)) + 3 * rng.normal(size=8) for _ in range(60)]
    pairs = candidate_pairs(large, top_k=4)
    assert len(pairs) <= 60 * 4 and all(a < b for a, b in pairs)
    assert {k for p in pairs for k in p} == set(range(60))


def test_a_scan_without_descriptors_is_in_no_candidate_pair(rng):
    """A scan whose features could not be computed ((0, D) descriptors) is paired with nothing,
    in the all-pairs regime and the top-k one, and takes no other scan's top-k place."""
    from yoho.multiway import candidate_pairs, retry_pairs, similarity

    small = [rng.normal(size=(20, 8)) for _ in range(5)]
    small[2] = np.zeros((0, 8))
    assert candidate_pairs(small) == [(0, 1), (0, 3), (0, 4), (1, 3), (1, 4), (3, 4)]
    large = [rng.normal(size=(20, 8)) + 3 * rng.normal(size=8) for _ in range(60)]
    large[7] = np.zeros((0, 8))
    assert np.isneginf(similarity(large)[7]).all() and np.isneginf(similarity(large)[:, 7]).all()
    pairs = candidate_pairs(large, top_k=4)
    assert not any(7 in p for p in pairs) and {k for p in pairs for k in p} == set(range(60)) - {7}
    per_scan = {a: sum(a in p for p in pairs) for a in range(60) if a != 7}
    assert min(per_scan.values()) >= 4  # each usable scan still has its 4 nearest usable ones
    assert not any(7 in p for p in retry_pairs(large, [3, 7], set(pairs), 4, 4))


def test_refined_rotations_feed_the_regressor_the_coarsely_aligned_source(rng):
    from yoho import group as G
    from yoho.geometry import quaternion_to_matrix
    from yoho.nn import YohoNetworks
    from yoho.pipeline import refined_rotations

    nets = YohoNetworks.load()
    n0 = nets.config["arch"]["n0"]

    def feats(k):
        return {"f0": rng.normal(size=(k, 60, n0)).astype(np.float16),
                "fl": rng.normal(size=(k, 60, n0)).astype(np.float16)}

    src, tgt = feats(7), feats(6)
    corr = np.array([[0, 5], [3, 1], [6, 0], [2, 2]])
    coarse = np.array([0, 17, 42, 59])
    got = refined_rotations(nets, src, tgt, corr, coarse)
    for (i, j), g, rot in zip(corr, coarse, got):
        q = nets.regress(tgt["f0"][j:j + 1].astype(np.float32), tgt["fl"][j:j + 1].astype(np.float32),
                         G.permute_group_feature(src["f0"][i:i + 1].astype(np.float32), g),
                         G.permute_group_feature(src["fl"][i:i + 1].astype(np.float32), g))
        np.testing.assert_allclose(rot, quaternion_to_matrix(q)[0] @ G.ROTATIONS[g], atol=1e-6)


def test_georeferenced_coordinates_register_as_well_as_local_ones():
    """UTM-sized coordinates (float32 would round them to decimetres) give the transform of the
    clouds near the origin, moved into the georeferenced frames. Compared on the points, since
    far from the origin a tiny rotation difference is a large translation difference."""
    ex = example_pair(seed=0)
    offset = np.array([512345.0, 4123456.0, 250.0])
    local = register(ex.source, ex.target, seed=0)
    geo = register(ex.source + offset, ex.target + offset, seed=0)
    assert geo.confident
    moved_geo = apply_transform(geo.T_target_source, ex.source + offset) - offset
    np.testing.assert_allclose(moved_geo, apply_transform(local.T_target_source, ex.source), atol=0.01)
    err = np.linalg.norm(moved_geo - apply_transform(ex.T_target_source, ex.source), axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.05


def test_scans_left_outside_get_their_next_most_similar_scans(rng):
    from yoho.multiway import candidate_pairs, retry_pairs, similarity

    descs = [rng.normal(size=(20, 8)) for _ in range(50)]
    first = set(candidate_pairs(descs, top_k=3))
    more = retry_pairs(descs, [7], first, top_k=3, retry_k=4)
    order = [int(b) for b in np.argsort(-similarity(descs)[7], kind="stable")]
    expected = {(min(7, b), max(7, b)) for b in order[3:7]} - first
    assert set(more) == expected and len(more) >= 1
    assert not set(more) & first and all(7 in p for p in more)
    assert retry_pairs(descs, [], first, 3, 4) == []


def test_merge_refuses_a_bad_scan_before_any_features(monkeypatch):
    """A scan of only NaN coordinates, anywhere in the list, is a one-line error before the
    first scan's features are computed."""
    from yoho.errors import InputError
    from yoho.multiway import merge_scans
    from yoho.pipeline import YohoExtractor

    calls = []
    monkeypatch.setattr(YohoExtractor, "extract", lambda self, *a, **k: calls.append(1))
    good = np.random.default_rng(0).uniform(0, 2, (500, 3))
    with pytest.raises(InputError, match="scan 2: every point has a NaN"):
        merge_scans([good, good, np.full((50, 3), np.nan)])
    assert calls == []


def test_contradiction_entry_says_how_far_the_merged_poses_lie_from_a_registration():
    """poses.json's entry for a contradicted registration: its scans, confidence, and the
    rotation and translation between it and the merged placement of its scans."""
    from types import SimpleNamespace

    from yoho.cli.merge import contradiction_entry
    from yoho.geometry import make_transform
    from yoho.multiway import PairRecord

    turned = np.diag([-1.0, -1.0, 1.0])  # 180 degrees about z
    pair = PairRecord(0, 1, make_transform(turned, np.array([1.0, 0.5, 0.0])), 40, 0.1, 0.6, 0.93, True, 0.01)
    merged = SimpleNamespace(pairs=[pair], T_component_scan=[np.eye(4), make_transform(np.eye(3), np.array([1.0, 0, 0]))])
    entry = contradiction_entry(merged, 0, ["a.ply", "b.ply"])
    assert entry["scans"] == ["a.ply", "b.ply"] and entry["confidence"] == 0.93
    assert abs(entry["off_by_deg"] - 180.0) < 1e-6 and abs(entry["off_by"] - 0.5) < 1e-6


def test_single_registration_joins_name_where_the_scene_rests_on_one_registration():
    """A join of two groups held by one registration is named (by its smaller group's first
    scan); a join of a single scan, or one with two agreeing registrations, or outside the
    scene, is not."""
    from types import SimpleNamespace

    from yoho.cli.merge import single_registration_joins

    joins = [{"cluster_a": [0, 1, 2], "cluster_b": [3, 4], "agreeing": [[2, 3, 0.9]]},
             {"cluster_a": [0, 1, 2, 3, 4], "cluster_b": [5], "agreeing": [[4, 5, 0.95]]},
             {"cluster_a": [6, 7], "cluster_b": [8, 9], "agreeing": [[6, 8, 0.9], [7, 9, 0.9]]},
             {"cluster_a": [10, 11], "cluster_b": [12, 13], "agreeing": [[10, 12, 0.9]]}]
    merged = SimpleNamespace(joins=joins, component=[0] * 10 + [1] * 4)
    assert single_registration_joins(merged) == [3]


def test_a_second_network_adds_its_matches_and_the_same_network_twice_changes_nothing(example):
    from yoho.pipeline import YohoMethod

    one = YohoMethod("yoho-o", num_keypoints=1000)
    two = YohoMethod("yoho-o", num_keypoints=1000, second_weights=str(DEFAULT_WEIGHTS))
    f1 = [one.extract(p, seed=0) for p in (example.source, example.target)]
    f2 = [two.extract(p, seed=0) for p in (example.source, example.target)]
    assert np.array_equal(f2[0]["second_descriptors"], f1[0]["descriptors"])
    a, b = one.register(*f1, seed=0), two.register(*f2, seed=0)
    assert b.info["second_matches"] == 0  # every match of the second network is one of the first's
    assert np.allclose(a.T_target_source, b.T_target_source) and len(a.correspondences) == len(b.correspondences)
    assert two.feature_config() != one.feature_config()  # the harness caches them apart
    with pytest.raises(InputError, match="yoho-o with mutual"):
        YohoMethod("yoho-c", second_weights=str(DEFAULT_WEIGHTS))
