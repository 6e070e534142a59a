"""The SGHR-style multiview score (benchmarks/multiview.py): pairs from merged poses."""

import hashlib
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import make_tiny_benchmark
from yoho.datasets import load_benchmark
from yoho.geometry import invert_transform, make_transform

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import multiview  # noqa: E402


def _result(poses: dict, component: list):
    """A merge result holding ``poses`` (scan -> T_component_scan) in ``component``."""
    return SimpleNamespace(component=component,
                           T_component_scan=[poses.get(n) if c is not None else None for n, c in enumerate(component)])


def _tiny_truth(root):
    """The tiny benchmark under ``root``: (benchmark, fragment ids, world poses, the true merged
    poses in the frame of fragment 0)."""
    _, truth = make_tiny_benchmark(root)
    bench = load_benchmark(root, "3DMatch")
    ids = sorted(truth)
    frame = invert_transform(truth[0])
    return bench, ids, truth, {n: frame @ truth[k] for n, k in enumerate(ids)}


def test_pairs_from_true_poses_all_register_and_lost_pairs_are_counted(tmp_path):
    bench, ids, truth, poses = _tiny_truth(tmp_path)
    s = multiview.score_pairs(_result(poses, [0, 0, 0, 0]), ids, bench)
    assert s["n_rr_pairs"] == 3 and s["RR"] == 1.0  # (0, 2), (0, 3), (1, 3)
    assert s["rotation_ecdf"]["1.0"] == 1.0 and s["lost_unplaced"] == s["lost_split"] == 0

    s = multiview.score_pairs(_result(poses, [0, 0, 0, None]), ids, bench)  # scan 3 unplaced
    assert s["lost_unplaced"] == 2 and s["RR"] == 1 / 3 and s["rotation_ecdf"]["30.0"] == 1 / 3

    # scans 1 and 3 in a further component, in the frame of scan 1: their pair still scores
    split = {**poses, 1: np.eye(4), 3: invert_transform(truth[1]) @ truth[3]}
    s = multiview.score_pairs(_result(split, [0, 1, 0, 1]), ids, bench)
    assert s["lost_split"] == 1 and s["RR"] == 2 / 3  # (0, 3) split; (0, 2) and (1, 3) right

    wrong = {**poses, 3: make_transform(np.eye(3), np.array([1.0, 0, 0])) @ poses[3]}
    s = multiview.score_pairs(_result(wrong, [0, 0, 0, 0]), ids, bench)
    assert s["RR"] == 1 / 3 and s["translation_ecdf"]["0.5"] == 1 / 3


def test_scans_placed_wrong_are_counted_against_their_components_first_scan(tmp_path):
    _, ids, truth, poses = _tiny_truth(tmp_path)
    world = [truth[k] for k in ids]
    res = _result(poses, [0, 0, 0, 0])
    res.anchors = [0]
    assert multiview.placed_wrong(res, world) == 0
    res.T_component_scan[2] = make_transform(np.eye(3), np.array([0.6, 0, 0])) @ poses[2]  # 0.6 m off
    assert multiview.placed_wrong(res, world) == 1
    # scans 1 and 3 in a further component, right in the frame of scan 1: not wrong
    split = _result({**poses, 1: np.eye(4), 3: invert_transform(truth[ids[1]]) @ truth[ids[3]]}, [0, 1, 0, 1])
    split.anchors = [0, 1]
    assert multiview.placed_wrong(split, world) == 0
    assert multiview.placed_wrong(split, [None] * 4) is None


def test_multiview_merges_and_scores_a_tiny_scene(tmp_path, capsys):
    make_tiny_benchmark(tmp_path / "data")
    out = tmp_path / "mv.json"
    assert multiview.main(["--data", str(tmp_path / "data"), "--out", str(out), "--pair-icp",
                           "--weights", str(ROOT / "src" / "yoho" / "weights" / "yoho_pn.npz")]) == 0
    report = json.loads(out.read_text())
    row = report["scenes"]["synthetic-room"]
    assert row["n_fragments"] == 4 and row["3DMatch"]["n_rr_pairs"] == 3
    assert 0.0 <= row["placed_in_scene"] <= 1.0 and row["seconds"] > 0
    assert report["mean"]["RR_3DMatch"] == row["3DMatch"]["RR"]
    placed = [r for r in row["3DMatch"]["pairs"] if "success_icp" in r]
    assert row["3DMatch"]["RR_icp"] == sum(r["success_icp"] for r in placed) / 3
    assert "mean over 1 scenes" in capsys.readouterr().out


def test_icp_from_the_merged_pose_turns_a_near_miss_right(tmp_path):
    from yoho.icp import prepare_icp_cloud

    bench, ids, _, poses = _tiny_truth(tmp_path)
    near = {**poses, 3: poses[3] @ make_transform(np.eye(3), np.array([0.18, -0.13, 0.0]))}  # 22 cm off
    s = bench.scenes[0]
    clouds = {k: prepare_icp_cloud(bench.load_fragment(s, k), 0.025) for k in ids}
    r = multiview.score_pairs(_result(near, [0, 0, 0, 0]), ids, bench, clouds.__getitem__)
    assert r["RR"] == 1 / 3  # (0, 2) right; (0, 3) and (1, 3) off by 22 cm
    assert r["RR_icp"] == 1.0 and r["icp_turned_right"] == 2 and r["icp_turned_wrong"] == 0


def test_multiview_refuses_an_unwritable_output_before_the_work(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(SystemExit) as exc:
        multiview.main(["--data", str(tmp_path), "--out", str(blocker / "mv.json")])
    assert exc.value.code == 2 and f"{blocker} is a file, not a folder" in capsys.readouterr().err


def test_a_rescan_is_merged_by_the_fold_model_that_held_out_its_source_scene(tmp_path, monkeypatch):
    """Under a yoho make-scenes folder, a re-scan's weights are those of the fold model that held
    out the development scene it re-scans; a room, or a scene without a card, keeps its name."""
    card = tmp_path / "fragments" / "kitchen.rescan0" / "scene.json"
    card.parent.mkdir(parents=True)
    card.write_text(json.dumps({"kind": "rescan", "source_scene": "kitchen"}))
    room = tmp_path / "fragments" / "procedural-room-000" / "scene.json"
    room.parent.mkdir(parents=True)
    room.write_text(json.dumps({"kind": "room"}))
    assert multiview.source_scene(str(tmp_path), "kitchen.rescan0") == "kitchen"
    assert multiview.source_scene(str(tmp_path), "procedural-room-000") == "procedural-room-000"
    assert multiview.source_scene(str(tmp_path), "no-card") == "no-card"
    folds = tmp_path / "folds"
    folds.mkdir()
    for scene in ("home", "kitchen"):
        (folds / f"{scene}.npz").touch()
    import suite

    monkeypatch.setattr(suite, "shipped_fold_dir", lambda: folds)
    monkeypatch.setattr(multiview, "held_out_scene", lambda w: Path(w).stem)
    assert multiview.scene_weights("kitchen.rescan0", None, str(tmp_path)) == str(folds / "kitchen.npz")
    assert multiview.scene_weights("procedural-room-000", None, str(tmp_path)) is None  # the shipped weights
    assert multiview.scene_weights("kitchen.rescan0", "mine.npz", str(tmp_path)) == "mine.npz"


def test_kept_registrations_are_rejudged_by_the_confidence_of_their_matching(tmp_path):
    """A cached union registration gets the union model's confidence back, not the mutual one's;
    each the merge's model of its matching (yoho.confidence.merge_model), not register's."""
    import merge_eval
    from yoho.confidence import Evidence, assess, merge_model
    from yoho.multiway import PairRecord

    ev = Evidence(num_inliers=300, num_correspondences=6000, icp_fitness=0.6, icp_rmse=0.01, overlap=0.5,
                  inlier_spread=0.5, runner_up=40, rotation_agreement=0.75)
    record = PairRecord(0, 1, np.eye(4), 300, 0.05, 0.6, 0.0, False, 0.01, ev.to_dict())
    path = tmp_path / "kept.json"
    path.write_text(json.dumps({"pairs": [record.to_dict()]}))
    union = merge_eval.load_kept_pairs(path, "union")[0]
    mutual = merge_eval.load_kept_pairs(path)[0]
    assert union.confidence == pytest.approx(assess(ev, 0.025, merge_model("union"), matching="union").confidence)
    assert mutual.confidence == pytest.approx(assess(ev, 0.025, merge_model()).confidence)
    assert union.confidence != mutual.confidence
    assert mutual.confidence != pytest.approx(assess(ev, 0.025).confidence)  # register's model judges otherwise


def test_a_refused_join_is_judged_by_the_recorded_poses():
    """``refusal_row`` maps a refused join to fragment ids and says whether its proposed
    placement (root_b in root_a's frame) would have put the group wrong."""
    from yoho.geometry import make_transform
    from scipy.spatial.transform import Rotation

    truth = {10: np.eye(4), 20: make_transform(np.eye(3), [1.0, 0.0, 0.0]), 30: None}
    ids = [10, 20, 30]
    base = {"cluster_a": [0], "cluster_b": [1], "reason": "r", "strongest": 0.9, "held": 2.2, "against": 1.7,
            "conflict": None, "root_a": 0, "root_b": 1}
    right = multiview.refusal_row({**base, "T_root_a_root_b": truth[20].tolist()}, ids, truth)
    assert right["wrong"] is False and right["group_a"] == [10] and right["group_b"] == [20]
    turned = make_transform(Rotation.from_euler("z", 90, degrees=True).as_matrix(), [1.0, 0.0, 0.0])
    assert multiview.refusal_row({**base, "T_root_a_root_b": turned.tolist()}, ids, truth)["wrong"] is True
    unknown = multiview.refusal_row({**base, "root_b": 2, "cluster_b": [2], "T_root_a_root_b": np.eye(4).tolist()},
                                    ids, truth)
    assert unknown["wrong"] is None and unknown["group_b"] == [30]


def test_merge_cached_tells_a_component_held_by_a_loop_from_one_that_is_not():
    """component_rows: per component, its scans, those placed wrong, its distinct registered
    pairs (a pair registered twice counts once), whether they close a loop, and whether the
    confident ones do."""
    import merge_cached
    from yoho.multiway import PairRecord

    pairs = [PairRecord(a, b, np.eye(4), 10, 0.1, 0.5, 0.9, True) for a, b in
             [(0, 1), (1, 2), (0, 2), (3, 4), (3, 4), (5, 6)]]
    res = SimpleNamespace(anchors=[0, 3], component=[0, 0, 0, 1, 1, None, None], pairs=pairs,
                          edges_used=[0, 1, 2, 3, 4, 5])
    rows = merge_cached.component_rows(res, wrong_scans={4, 6})
    assert rows == [{"scans": 3, "placed_wrong": 0, "scan_pairs": 3, "loop": True, "confident_loop": True},
                    {"scans": 2, "placed_wrong": 1, "scan_pairs": 1, "loop": False, "confident_loop": False}]
    pairs[2].confidence = 0.7  # the loop 0-1-2 closes only through a doubtful registration
    assert merge_cached.component_rows(res, set())[0]["confident_loop"] is False


def test_merge_cached_reads_the_turned_fits_of_a_screen_report(tmp_path):
    """merge_cached.py --ambiguous: each measured registration's turned fit, by fragment pair
    and scene; a file that is no such report is a one-line error."""
    import argparse

    import merge_cached

    report = {"scenes": {"room": {"pairs": [{"a": 0, "b": 1, "ratio": 0.95}, {"a": 0, "b": 2, "ratio": 0.5},
                                            {"a": 1, "b": 2, "ratio": None}]}}}
    path = tmp_path / "screen.json"
    path.write_text(json.dumps(report))
    ap = argparse.ArgumentParser()
    assert merge_cached.turned_fits(ap, str(path)) == {"room": {(0, 1): 0.95, (0, 2): 0.5}}
    path.write_text("[]")
    with pytest.raises(SystemExit):
        merge_cached.turned_fits(ap, str(path))


def test_kept_registrations_get_the_turned_fit_the_merge_measures():
    """merge_eval.fill_turned_fits measures a confident registration kept without a turned fit
    as the merge does (about the scans' local origins, here far from their frames'), and leaves
    a doubtful one, and one already measured, as they are; two workers measure the same."""
    import merge_eval
    from yoho.icp import prepare_icp_cloud, turned_fit
    from yoho.multiway import PairRecord
    from yoho.synthetic import example_pair

    ex = example_pair(seed=0)
    shift = np.array([400.0, -250.0, 10.0])  # both scans far from their frames' origins
    clouds = [ex.target + shift, ex.source + shift]
    T = make_transform(np.eye(3), shift) @ ex.T_target_source @ make_transform(np.eye(3), -shift)
    pairs = [PairRecord(0, 1, T, 50, 0.3, 0.8, 0.9, True), PairRecord(0, 1, T, 50, 0.3, 0.8, 0.3, False),
             PairRecord(0, 1, T, 50, 0.3, 0.8, 0.9, True, turned_fit=0.123)]
    assert merge_eval.fill_turned_fits(clouds, pairs) == 1
    direct = turned_fit(prepare_icp_cloud(ex.source, 0.025), prepare_icp_cloud(ex.target, 0.025),
                        ex.T_target_source)
    assert pairs[0].turned_fit == pytest.approx(direct, abs=0.02) and pairs[0].turned_fit < 0.8
    assert pairs[1].turned_fit is None and pairs[2].turned_fit == 0.123
    again = [PairRecord(0, 1, T, 50, 0.3, 0.8, 0.9, True)]
    assert merge_eval.fill_turned_fits(clouds, again, workers=2) == 1 and again[0].turned_fit == pairs[0].turned_fit


def test_registrations_with_the_second_look_are_kept_apart(tmp_path):
    """The merge's registrations made with the second look are kept under their own key; those
    kept before the option keep theirs."""
    import merge_eval

    weights = str(ROOT / "src" / "yoho" / "weights" / "yoho_pn.npz")
    plain = merge_eval.kept_pairs_path(tmp_path, "room", [0, 1], weights, 0, "icp")
    looked = merge_eval.kept_pairs_path(tmp_path, "room", [0, 1], weights, 0, "icp", second_look=True)
    assert plain != looked and plain == merge_eval.kept_pairs_path(tmp_path, "room", [0, 1], weights, 0, "icp", False)
    sha = hashlib.sha1(Path(weights).read_bytes()).hexdigest()[:12]
    key = hashlib.sha1(json.dumps(["room", [0, 1], sha, "yoho-o", 0, "icp", "retry10"]).encode()).hexdigest()[:16]
    assert plain.name == f"room.{key}.json"  # the key of the registrations kept before the option
    two = merge_eval.kept_pairs_path(tmp_path, "room", [0, 1], weights, 0, "icp", second_weights=weights)
    assert two not in (plain, looked)  # a second network's registrations under their own key


def test_a_second_recipe_needs_a_fold_model_for_every_scene(tmp_path, capsys, monkeypatch):
    """--second-recipe: an unknown recipe, or one with no fold model that held out a scene that
    the shipped recipe's folds hold out, is a one-line error before any work; a scene that no
    fold holds out takes the shipped second network, as it takes the shipped first."""
    import suite
    import yoho.nn

    make_tiny_benchmark(tmp_path / "data")
    out = tmp_path / "mv.json"

    class Merged(Exception):
        pass

    def merge_scene(*args, **kwargs):
        raise Merged(args[3], kwargs["second_weights"])

    monkeypatch.setattr(multiview, "merge_scene", merge_scene)

    def run(recipe):
        return multiview.main(["--data", str(tmp_path / "data"), "--out", str(out), "--second-recipe", recipe])

    monkeypatch.setattr(yoho.nn, "SECOND_WEIGHTS", tmp_path / "absent.npz")
    for recipe, said in (("no-such-recipe", "unknown recipe"), ("triplet-loss-lr5e-4", "no shipped second network")):
        with pytest.raises(SystemExit):
            run(recipe)
        assert said in capsys.readouterr().err
    assert not out.exists()
    monkeypatch.setattr(yoho.nn, "SECOND_WEIGHTS", tmp_path / "two.npz")
    (tmp_path / "two.npz").touch()
    with pytest.raises(Merged) as merged:
        run("triplet-loss-lr5e-4")
    assert merged.value.args == (None, "shipped")  # no fold holds the room out: the shipped pair

    folds, first_folds = tmp_path / "folds", tmp_path / "first_folds"
    folds.mkdir()
    first_folds.mkdir()
    (first_folds / "synthetic-room.npz").touch()
    shipped = suite.recipe_fold_dir
    monkeypatch.setattr(suite, "recipe_fold_dir", lambda name: folds if name == "mine" else shipped(name))
    monkeypatch.setattr(suite, "shipped_fold_dir", lambda: first_folds)
    monkeypatch.setattr(multiview, "held_out_scene", lambda w: Path(w).stem)
    with pytest.raises(SystemExit):  # a development scene: its second network must be a fold model too
        run("mine")
    assert "no fold model" in capsys.readouterr().err
    (folds / "synthetic-room.npz").touch()
    with pytest.raises(Merged) as merged:
        run("mine")
    assert merged.value.args == (str(first_folds / "synthetic-room.npz"), str(folds / "synthetic-room.npz"))


def test_the_aliasing_screen_tells_places_that_look_alike_from_a_turned_view():
    """screens/room_aliasing.py: a wrong registration that lays a scan onto another where the
    recorded poses say they do not overlap is aliased; one of scans that do overlap is not."""
    sys.path.insert(0, str(ROOT / "benchmarks" / "screens"))
    import room_aliasing

    rng = np.random.default_rng(0)
    wall = np.c_[rng.uniform(0, 2, 3000), rng.uniform(0, 2, 3000), np.zeros(3000)]
    assert room_aliasing.overlap(wall, wall, np.eye(4)) == 1.0
    assert room_aliasing.overlap(wall, wall, make_transform(np.eye(3), [5.0, 0, 0])) == 0.0
    half = room_aliasing.overlap(wall, wall, make_transform(np.eye(3), [1.0, 0, 0]))
    assert 0.4 < half < 0.6
    rows = [{"wrong": True, "overlap_truth": 0.0, "overlap_registered": 0.9},  # two places alike
            {"wrong": True, "overlap_truth": 0.6, "overlap_registered": 0.9},  # one place, turned
            {"wrong": False, "overlap_truth": 0.7, "overlap_registered": 0.7}]
    got = room_aliasing.summary(rows)
    assert (got["n"], got["wrong"], got["wrong_without_overlap_in_truth"], got["aliased"]) == (3, 2, 1, 1)
    # consecutive scans under the recorded poses: a trajectory (each overlapping the next) or not
    far = make_transform(np.eye(3), [5.0, 0, 0])
    scene = {"clouds": [wall, wall, wall], "truth": [np.eye(4), np.eye(4), far]}
    along = room_aliasing.consecutive_in_truth(scene)
    assert (along["pairs"], along["min"], along["median"], along["at_most_no_overlap"]) == (2, 0.0, 0.5, 1)
