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


def test_same_seed_same_result(example):
    a = register(example.source, example.target, seed=3)
    b = register(example.source, example.target, seed=3)
    np.testing.assert_array_equal(a.T_target_source, b.T_target_source)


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
    code = main(["register", str(tmp_path / "missing.ply"), str(tmp_path / "t.ply")])
    err = capsys.readouterr().err
    assert code == 2 and "no such file" in err and "Traceback" not in err


def test_cli_demo(capsys):
    assert main(["demo"]) == 0
    assert "success" in capsys.readouterr().out


def _room_scans(n=3, step=0.4):
    # At 0.5 rad between views the third scan's only unlooped edge scores confidence 0.89 with
    # the session-4 confidence model, under the merge's 0.9 bridge rule, so it is (by that
    # rule) left unplaced; 0.4 rad keeps these tests about a well-posed merge.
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


@pytest.mark.parametrize("solver", ["scipy", "open3d"])
def test_merge_three_scans(solver):
    pytest.importorskip("open3d") if solver == "open3d" else None
    from yoho.geometry import invert_transform
    from yoho.multiway import merge_scans

    poses, clouds = _room_scans()
    res = merge_scans(clouds, seed=0, solver=solver)
    assert all(res.connected) and not res.unplaced
    assert len(res.pairs) == 3 and len(res.edges_used) >= 2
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
    code = main(["merge", *paths, str(tmp_path / "noise.ply"), "--out", str(tmp_path / "m.ply"),
                 "--poses", str(tmp_path / "poses.json"), "--solver", "scipy"])
    out = json.loads((tmp_path / "poses.json").read_text())
    assert code == 3  # one scan unplaced
    assert set(out["T_world_scan"]) == {"scan0.ply", "scan1.ply", "scan2.ply"}
    assert list(out["unplaced"]) == ["noise.ply"] and "no confident registration" in out["unplaced"]["noise.ply"]
    np.testing.assert_allclose(out["T_world_scan"]["scan0.ply"], np.eye(4))
    rre, rte = transform_errors(np.array(out["T_world_scan"]["scan2.ply"]), invert_transform(poses[0]) @ poses[2])
    assert rre < 2.0 and rte < 0.05
    assert "NOT PLACED" in capsys.readouterr().out and (tmp_path / "m.ply").exists()


def test_candidate_pairs_grow_about_linearly_for_large_sets(rng):
    from yoho.multiway import candidate_pairs

    small = [rng.normal(size=(20, 8)) for _ in range(5)]
    assert len(candidate_pairs(small)) == 10
    large = [rng.normal(size=(20, 8)) + 3 * rng.normal(size=8) for _ in range(40)]
    pairs = candidate_pairs(large, top_k=4)
    assert len(pairs) <= 40 * 4 and all(a < b for a, b in pairs)
    assert {k for p in pairs for k in p} == set(range(40))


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
