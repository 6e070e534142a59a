"""The generated training scenes: the virtual depth camera, re-scans, procedural rooms."""

import json

import numpy as np
import pytest

from conftest import make_tiny_benchmark
from yoho.geometry import invert_transform, make_transform
from yoho.synthetic import look_at

pytest.importorskip("open3d")
from yoho.train import scanner  # noqa: E402
from yoho.train.rooms import make_room_mesh, room_path  # noqa: E402


def _wall(z: float = 2.0, tilt_deg: float = 0.0, half: float = 3.0):
    """A square wall facing the camera at the origin (looking +z), ``z`` metres ahead,
    turned by ``tilt_deg`` about the vertical axis."""
    a = np.deg2rad(tilt_deg)
    corners = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], float)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    v = corners @ R.T + [0, 0, z]
    return scanner.raycasting_scene(v, np.array([[0, 1, 2], [0, 2, 3]]))


def test_a_wall_ahead_reads_at_its_depth_with_the_sensors_noise(rng):
    sensor = scanner.Sensor()
    depth = scanner.render_depth(_wall(2.0), np.eye(4), sensor, rng)
    seen = depth[depth > 0]
    assert depth.shape == (sensor.height, sensor.width)
    assert seen.size > 0.9 * depth.size
    sigma = 0.0012 + 0.0019 * 1.6 ** 2
    assert abs(np.median(seen) - 2.0) < 0.01
    assert sigma < seen.std() < 4 * sigma  # noise plus quantisation steps of about 1.1 cm
    assert len(np.unique(np.round(seen, 5))) < 40  # quantised disparity: a few depth levels only
    assert (scanner.render_depth(_wall(6.0), np.eye(4), sensor, rng) == 0).all()  # beyond range


def test_grazing_surfaces_and_depth_edges_leave_holes(rng):
    sensor = scanner.Sensor()
    facing = scanner.render_depth(_wall(2.0), np.eye(4), sensor, rng)
    grazing = scanner.render_depth(_wall(2.0, tilt_deg=86.0, half=1.0), np.eye(4), sensor, rng)
    assert (grazing > 0).mean() < 0.1 * (facing > 0).mean() + 1e-9
    small = scanner.render_depth(_wall(2.0, half=0.3), np.eye(4), sensor, rng)  # a panel with edges
    inside = small[sensor.height // 2 - 5:sensor.height // 2 + 5, sensor.width // 2 - 5:sensor.width // 2 + 5]
    assert (inside > 0).all()
    ring = (small > 0).sum()
    ideal = (2 * 0.3 * sensor.fx / 2.0) ** 2  # the panel's pixels without edge holes
    assert ring < 0.9 * ideal


def test_fusion_averages_the_noise_onto_the_surface(rng):
    sensor = scanner.Sensor()
    scene = _wall(2.0125)  # mid-cell of the 2.5 cm grid
    poses = [make_transform(np.eye(3), np.array([0.01 * k, 0.0, 0.0])) for k in range(8)]
    depths = [scanner.render_depth(scene, T, sensor, rng) for T in poses]
    raw = np.concatenate([d[d > 0] for d in depths])
    fused = scanner.fuse(depths, poses, sensor)
    assert len(fused) > 1000
    assert abs(np.median(fused[:, 2]) - 2.0125) < 0.005
    assert fused[:, 2].std() < 0.5 * raw.std()  # flatter than any one frame
    grid = np.unique(np.floor(fused[:, :2] / scanner.FRAGMENT_VOXEL), axis=0)
    assert len(grid) > 0.99 * len(fused)  # one point per 2.5 cm cell of the wall: a surface, not a slab
    assert len(scanner.fuse(depths[:1], poses[:1], sensor, min_weight=50)) == 0  # too few updates


def test_the_windows_error_pattern_is_shared_by_its_frames_and_survives_fusion(rng):
    """Independent noise averages out over a window's frames; the sensor's fixed error pattern,
    which every frame of the window shares, does not: the fused wall is rougher with it, and two
    frames' errors correlate."""
    sensor = scanner.Sensor()
    scene = _wall(2.0125)
    poses = [make_transform(np.eye(3), np.array([0.002 * k, 0.0, 0.0])) for k in range(8)]
    pattern = scanner.error_pattern(sensor, rng)
    assert pattern.shape == (sensor.height, sensor.width)
    assert scanner.error_pattern(scanner.Sensor(pattern_noise=0.0), rng) is None
    rough = [scanner.render_depth(scene, T, sensor, rng, pattern) for T in poses]
    plain = [scanner.render_depth(scene, T, sensor, rng) for T in poses]
    both = (rough[0] > 0) & (rough[1] > 0)
    assert np.corrcoef(rough[0][both] - 2.0125, rough[1][both] - 2.0125)[0, 1] > 0.5
    both = (plain[0] > 0) & (plain[1] > 0)
    assert abs(np.corrcoef(plain[0][both] - 2.0125, plain[1][both] - 2.0125)[0, 1]) < 0.3
    assert scanner.fuse(rough, poses, sensor)[:, 2].std() > 1.5 * scanner.fuse(plain, poses, sensor)[:, 2].std()


def test_fusion_poses_keep_the_first_camera_and_drift_the_others():
    poses = [make_transform(np.eye(3), np.array([0.01 * k, 0.0, 0.0])) for k in range(50)]
    drifted = scanner.fusion_poses(poses, scanner.Handheld(), np.random.default_rng(0))
    assert np.array_equal(drifted[0], poses[0])
    gaps = [np.linalg.norm((invert_transform(T) @ U)[:3, 3]) for T, U in zip(poses, drifted)]
    assert 0 < gaps[1] < gaps[-1] < 0.05  # a random walk of about 1 mm a frame
    still = scanner.fusion_poses(poses, scanner.Handheld(fusion_error_deg=0.0, fusion_error_m=0.0),
                                 np.random.default_rng(0))
    assert all(np.array_equal(a, b) for a, b in zip(still, poses))


def _room_scan(seed: int, n: int = 3):
    v, t, layout = make_room_mesh(4)
    starts = room_path(layout, n, np.random.default_rng(1))
    motion = scanner.Handheld(frames=12)
    return scanner.scan_scene(scanner.raycasting_scene(v, t), starts, seed=seed, motion=motion, min_points=500)


def test_a_scan_is_seeded_and_its_pairs_carry_their_overlap():
    a, b, c = _room_scan(0), _room_scan(0), _room_scan(1)
    assert len(a.fragments) == 3
    for fa, fb in zip(a.fragments, b.fragments):
        assert np.array_equal(fa, fb)
    assert not np.array_equal(a.fragments[0], c.fragments[0])
    for i, j, ov in a.pairs:
        T = invert_transform(a.T_world_fragment[i]) @ a.T_world_fragment[j]
        assert ov == scanner.overlap(a.fragments[j], a.fragments[i], T) >= 0.1
    # fragments are in their first camera's frame: in front of it
    assert all(np.median(f[:, 2]) > 0.5 for f in a.fragments)


def test_rooms_are_seeded_and_the_path_stays_inside():
    v1, t1, lay1 = make_room_mesh(7)
    v2, t2, _ = make_room_mesh(7)
    v3, _, _ = make_room_mesh(8)
    assert np.array_equal(v1, v2) and np.array_equal(t1, t2)
    assert v1.shape != v3.shape or not np.array_equal(v1, v3)
    X, Y, H = lay1["extent"]
    assert 3 <= X <= 7 and 3 <= Y <= 6 and 2.4 <= H <= 3
    scene = scanner.raycasting_scene(v1, t1)
    import open3d as o3d

    for T in room_path(lay1, 8, np.random.default_rng(0)):
        eye = T[:3, 3]
        assert 0 < eye[0] < X and 0 < eye[1] < Y and 1.0 < eye[2] < H
        assert scene.compute_distance(o3d.core.Tensor(eye[None].astype(np.float32))).numpy()[0] > 0.2


def test_make_scenes_writes_the_3dmatch_layout_and_folds_leave_their_scene_out(tmp_path):
    from yoho.train.generate import make_scenes
    from yoho.train.sources import generated_pairs

    data = tmp_path / "data"
    scene, poses = make_tiny_benchmark(data)
    frag_dir = data / "fragments" / scene
    for k, P in poses.items():  # the world poses the re-scan needs
        (frag_dir / f"cloud_bin_{k}.info.txt").write_text(
            f"{scene} seq-00 {k} {k}\n" + "".join(" ".join(f"{v:.10e}" for v in row) + "\n" for row in P))
    out = tmp_path / "scenes"
    motion = scanner.Handheld(frames=10)
    made = make_scenes(data, out, seed=0, rescans=1, rooms=1, rooms_fragments=3, log=lambda m: None, motion=motion)
    assert [m["kind"] for m in made] == ["rescan", "room"]
    meta = json.loads((out / "fragments" / f"{scene}.rescan0" / "scene.json").read_text())
    assert meta["source_scene"] == scene and meta["fragments"] >= 1
    from yoho.datasets import load_benchmark

    bench = load_benchmark(out, "3DMatch")
    for s in bench.scenes:
        for p in s.pairs:
            P_i, P_j = bench.fragment_pose(s, p.i), bench.fragment_pose(s, p.j)
            assert np.allclose(p.T_target_source, invert_transform(P_i) @ P_j, atol=1e-8)
            # each pair has its gt.info block, so RR scores it: the truth passes, 25 cm off fails
            from yoho.metrics import information_is_scorable, is_registration_success

            assert information_is_scorable(p.information)
            assert is_registration_success(p.T_target_source, p.T_target_source, p.information)
            off = p.T_target_source @ make_transform(np.eye(3), [0.25, 0.0, 0.0])
            assert not is_registration_success(off, p.T_target_source, p.information)
    assert sum(len(s.pairs) for s in bench.scenes) > 0
    every = generated_pairs(out, None)
    kept = generated_pairs(out, scene)
    assert {p.group for p in kept} <= {"procedural-room-000"}
    assert len(kept) == sum(p.group == "procedural-room-000" for p in every)
    # two workers make the same scenes, bit for bit (each scene has its own seed)
    side = tmp_path / "scenes_two_workers"
    twice = make_scenes(data, side, seed=0, rescans=1, rooms=1, rooms_fragments=3, log=lambda m: None,
                        motion=motion, workers=2)
    assert [m["kind"] for m in twice] == ["rescan", "room"]
    files = sorted(f.relative_to(out) for f in (out / "fragments").rglob("*.npz"))
    assert files and files == sorted(f.relative_to(side) for f in (side / "fragments").rglob("*.npz"))
    for f in files:
        with np.load(out / f) as a, np.load(side / f) as b:
            assert all(np.array_equal(a[k], b[k]) for k in a.files)
    infos = sorted(f.relative_to(out) for f in (out / "benchmarks").rglob("gt.info"))
    assert infos and all((side / f).read_bytes() == (out / f).read_bytes() for f in infos)
    # made again: every scene is found made, nothing changes; a scene made before gt.info was
    # written (its gt.info missing) gets the same blocks from its stored fragments
    stamp = (out / "fragments" / "procedural-room-000" / "cloud_bin_0.npz").stat().st_mtime_ns
    first_info = (out / infos[0]).read_bytes()
    for f in infos:
        (out / f).unlink()
    again = make_scenes(data, out, seed=0, rescans=1, rooms=1, rooms_fragments=3, log=lambda m: None, motion=motion)
    assert [m["fragments"] for m in again] == [m["fragments"] for m in made]
    assert (out / "fragments" / "procedural-room-000" / "cloud_bin_0.npz").stat().st_mtime_ns == stamp
    assert (out / infos[0]).read_bytes() == first_info and all((out / f).exists() for f in infos)
    # and a (quick) training takes them in, the held-out scene's re-scan left out
    pytest.importorskip("torch")
    from yoho.train.trainer import TrainConfig, train

    lines = []
    result = train(TrainConfig(data_root=str(data), out=str(tmp_path / "w.npz"), val_scene=scene, quick=True,
                               batch_size=4, use_rgbd=False, use_bunny=False, generated=str(out)), lines.append)
    assert any(line.startswith("generated pairs: ") and "from 1 scenes" in line for line in lines)
    assert result["n_train_patch_pairs"] > 0 and (tmp_path / "w.npz").exists()
    # the weights name the scenes by what they hold (benchmarks/folds.py names the recipe by it)
    from yoho.train.generate import dataset_tag

    assert result["generated_tag"] == dataset_tag(out)
    # a pre-training stage on the procedural rooms alone (the real pairs only validate), and a
    # fine-tuning on the real pairs that starts from its checkpoint
    from yoho.train.trainer import checkpoint_path

    lines.clear()
    pre = tmp_path / "pre.npz"
    train(TrainConfig(data_root=str(data), out=str(pre), quick=True, batch_size=4, use_rgbd=False, use_bunny=False,
                      generated=str(out), generated_kinds=("room",), use_match=False), lines.append)
    assert any(line.startswith("3DMatch-layout pairs: 0 train, ") for line in lines)
    assert any(line.startswith("generated pairs: ") and "from 1 scenes" in line for line in lines)
    assert checkpoint_path(pre).exists()
    lines.clear()
    tuned = train(TrainConfig(data_root=str(data), out=str(tmp_path / "tuned.npz"), quick=True, batch_size=4,
                              use_rgbd=False, use_bunny=False, init=str(checkpoint_path(pre))),
                  lines.append)
    assert f"started from {checkpoint_path(pre)}" in lines and len(tuned["init_sha1"]) == 12


def test_the_fused_surface_lies_on_the_fragments():
    from yoho.train.rescan import fused_surface

    v, t, layout = make_room_mesh(2)
    starts = room_path(layout, 4, np.random.default_rng(0))
    res = scanner.scan_scene(scanner.raycasting_scene(v, t), starts, seed=0, motion=scanner.Handheld(frames=8),
                             min_points=500)
    verts, tris = fused_surface(res.fragments, res.T_world_fragment, depth=7)
    assert len(tris) > 100
    from scipy.spatial import cKDTree

    world = np.concatenate([f @ T[:3, :3].T + T[:3, 3] for f, T in zip(res.fragments, res.T_world_fragment)])
    used = verts[np.unique(tris)]
    d, _ = cKDTree(world).query(used)
    assert np.quantile(d, 0.95) < 0.06  # no invented surface: holes stay holes
    d, _ = cKDTree(used).query(world[::10])
    assert np.quantile(d, 0.9) < 0.06  # and the measured surface is all there


def test_look_at_cameras_see_the_room_from_inside():
    v, t, layout = make_room_mesh(5)
    X, Y, _ = layout["extent"]
    eye = np.array([X - 2.5, Y / 2, 1.5])  # 2.5 m from a wall, looking at it
    T = look_at(eye, eye + np.array([1.0, 0.0, -0.2]))
    depth = scanner.render_depth(scanner.raycasting_scene(v, t), T, scanner.Sensor(), np.random.default_rng(0))
    assert (depth > 0).mean() > 0.6  # walls, floor and furniture, some holes
    assert depth.max() <= scanner.Sensor().max_depth


def test_make_scenes_and_train_refuse_bad_folders_in_one_line(tmp_path, capsys):
    from yoho.cli import main

    assert main(["make-scenes", "--data", str(tmp_path), "--out", str(tmp_path / "o"), "--rooms", "-1"]) == 2
    assert "--rescans and --rooms must be >= 0" in capsys.readouterr().err
    assert main(["make-scenes", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o"), "--rooms", "0"]) == 2
    assert "no 3DMatch-layout data" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "w.npz"),
                 "--generated", str(tmp_path / "missing")]) == 2
    assert "not a yoho make-scenes folder" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "w.npz"), "--generated-only"]) == 2
    assert "--generated-only needs --generated" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "w.npz"),
                 "--init", str(tmp_path / "pre.pt")]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "w.npz"),
                 "--generated-pairs-per-scene", "24"]) == 2
    assert "--generated-pairs-per-scene needs --generated" in capsys.readouterr().err


def test_train_passes_the_schedule_and_the_generated_pair_cap_to_the_trainer(tmp_path, monkeypatch, capsys):
    """``--decay-every`` and ``--generated-pairs-per-scene`` reach ``TrainConfig`` (a recipe of
    benchmarks/recipes.json is a yoho train command), their defaults leave TrainConfig's (the
    more-pairs recipe's), one decay a stage reaches each stage, and a rate that never halves, or
    two decays for three stages, are refused."""
    pytest.importorskip("torch")
    import yoho.train.trainer as trainer
    from yoho.cli import main

    seen = []
    monkeypatch.setattr(trainer, "train", lambda cfg, log, resume=False, time_limit_s=None: seen.append(cfg) or {})
    (tmp_path / "scenes" / "fragments").mkdir(parents=True)
    base = ["train", "--data", str(tmp_path), "--out", str(tmp_path / "w.npz")]
    assert main(base) == 0
    assert main(base + ["--generated", str(tmp_path / "scenes"), "--generated-pairs-per-scene", "24",
                        "--decay-every", "1.0", "--epochs", "2", "2", "2"]) == 0
    assert main(base + ["--lr", "5e-4", "5e-4", "2e-3", "--descriptor-loss", "triplet"]) == 0
    assert main(base + ["--decay-every", "1.0", "2.0", "1.0", "--epochs", "2", "8", "2"]) == 0
    default, long, triplet, per_stage = seen
    assert (default.decay_every, default.generated_pairs_per_scene) == (trainer.TrainConfig.decay_every, 0)
    assert (default.lr, default.descriptor_loss) == (trainer.TrainConfig.lr, "paper")
    assert (long.decay_every, long.generated_pairs_per_scene, long.epochs) == (1.0, 24, (2, 2, 2))
    assert (triplet.lr, triplet.descriptor_loss) == ((5e-4, 5e-4, 2e-3), "triplet")
    assert (per_stage.decay_every, per_stage.epochs) == ((1.0, 2.0, 1.0), (2, 8, 2))
    assert [trainer.stage_decay(per_stage.decay_every, s) for s in range(3)] == [1.0, 2.0, 1.0]
    assert [trainer.stage_decay(long.decay_every, s) for s in range(3)] == [1.0, 1.0, 1.0]
    with pytest.raises(SystemExit):
        main(base + ["--decay-every", "0"])
    assert "must be a positive number" in capsys.readouterr().err
    assert main(base + ["--decay-every", "1.0", "2.0"]) == 2
    assert "--decay-every takes one value or three" in capsys.readouterr().err
    with pytest.raises(ValueError, match="decay_every"):
        trainer.TrainConfig(data_root="", out="", decay_every=[1.0, -2.0, 1.0])


def test_a_stage_under_way_may_be_cut_short_on_resuming(tmp_path):
    """A training of 2 embedder epochs stopped after its first, resumed as a training of 1 (the
    output moved), writes the weights of a 1-epoch training run through: the epochs before the
    stop are the same in both. Changing a finished stage's epochs, or any other setting, is
    refused."""
    pytest.importorskip("torch")
    import shutil

    from yoho.train.trainer import TrainConfig, continuation_change, resume_path, train

    data = tmp_path / "data"
    make_tiny_benchmark(data)

    def config(name, epochs, **kw):
        return TrainConfig(data_root=str(data), out=str(tmp_path / name), epochs=epochs, patches_per_pair=8,
                           val_patches_per_pair=8, batch_size=4, use_rgbd=False, use_bunny=False, **kw)

    short = train(config("short.npz", (1, 1, 1)), lambda m: None)
    for _ in range(2):  # backbone epoch 1, embedder epoch 1 of 2
        train(config("long.npz", (1, 2, 1)), lambda m: None, resume=True, time_limit_s=0.0)
    shutil.copy(resume_path(tmp_path / "long.npz"), resume_path(tmp_path / "cut.npz"))
    said = []
    cut = train(config("cut.npz", (1, 1, 1)), said.append, resume=True)
    assert any("epochs a stage [1, 2, 1] -> [1, 1, 1]" in m for m in said)
    assert [h["loss"] for h in cut["history"]] == [h["loss"] for h in short["history"]]
    with np.load(tmp_path / "short.npz") as a, np.load(tmp_path / "cut.npz") as b:
        assert all(np.array_equal(a[k], b[k]) for k in a.files if k != "config")
    base = {"epochs": [1, 2, 1], "lr": [1e-3, 1e-3, 1e-3], "out": "a.npz"}
    assert continuation_change(base, {**base, "out": "b.npz"}, (1, 1)) == ""
    assert continuation_change(base, {**base, "epochs": [1, 4, 3]}, (1, 1))
    assert continuation_change(base, {**base, "epochs": [2, 2, 1]}, (1, 1)) is None  # a finished stage
    assert continuation_change(base, {**base, "epochs": [1, 1, 1]}, (1, 2)) is None  # fewer than were run
    assert continuation_change(base, {**base, "lr": [1e-3, 5e-4, 1e-3]}, (1, 1)) is None


def test_a_training_stopped_and_resumed_equals_one_run_through(tmp_path):
    """A training stopped after every epoch (a time limit of 0 s: inside the first stage, then
    at a stage's end) and resumed from its state writes the same weights as one that ran
    through; the weights of a state exported part-way hold the stages trained so far; a missing init checkpoint, an unwritable output and no training pairs fail
    before any work."""
    pytest.importorskip("torch")
    from yoho.nn import YohoNetworks
    from yoho.train.trainer import TrainConfig, export_state, resume_path, train

    data = tmp_path / "data"
    make_tiny_benchmark(data)

    def config(name, **kw):
        return TrainConfig(data_root=str(data), out=str(tmp_path / name), epochs=(2, 1, 1), patches_per_pair=8,
                           val_patches_per_pair=8, batch_size=4, use_rgbd=False, use_bunny=False, **kw)

    whole = train(config("whole.npz"), lambda m: None)
    assert len(whole["history"]) == 4
    part = train(config("parts.npz"), lambda m: None, time_limit_s=0.0)
    assert part["stopped"] and len(part["history"]) == 1 and resume_path(tmp_path / "parts.npz").exists()
    for epochs_done in (2, 3):
        part = train(config("parts.npz"), lambda m: None, resume=True, time_limit_s=0.0)
        assert part["stopped"] and len(part["history"]) == epochs_done
    # the weights of the state after the embedder's epoch: its stages as the finished run has
    # them, the regressor untrained
    meta = export_state(resume_path(tmp_path / "parts.npz"), tmp_path / "after_embedder.npz")
    assert meta["stopped_after"] == {"stage": "embedder", "epoch": 1} and len(meta["history"]) == 3
    rest = train(config("parts.npz"), lambda m: None, resume=True)
    assert [h["loss"] for h in rest["history"]] == [h["loss"] for h in whole["history"]]
    with np.load(tmp_path / "whole.npz") as a, np.load(tmp_path / "parts.npz") as b:
        assert all(np.array_equal(a[k], b[k]) for k in a.files if k != "config")
    with np.load(tmp_path / "whole.npz") as a, np.load(tmp_path / "after_embedder.npz") as b:
        assert set(a.files) == set(b.files)
        trained = [k for k in a.files if k.startswith(("backbone.", "embedder."))]
        assert trained and all(np.array_equal(a[k], b[k]) for k in trained)
        assert not all(np.array_equal(a[k], b[k]) for k in a.files if k.startswith("regressor"))
    assert YohoNetworks.load(tmp_path / "after_embedder.npz").config["stopped_after"]["stage"] == "embedder"
    assert not resume_path(tmp_path / "parts.npz").exists()
    with pytest.raises(SystemExit, match="init checkpoint"):
        train(config("x.npz", init=str(tmp_path / "missing.pt")), lambda m: None)
    (tmp_path / "a_file").write_text("")
    with pytest.raises(SystemExit, match="cannot write to"):
        train(config("a_file/x.npz"), lambda m: None)
    with pytest.raises(ValueError, match="generated_kinds"):
        config("x.npz", generated_kinds=("castle",))
    with pytest.raises(SystemExit, match="no training pairs .* with synthetic-room held out"):
        train(config("x.npz", val_scene="synthetic-room"), lambda m: None)  # its only scene


def test_train_context_scale_is_the_two_scale_recipes_patch(tmp_path, monkeypatch, capsys):
    """``--context-scale 0.6 0.1`` gives TrainConfig the patch of the two-scale recipe of
    benchmarks/recipes.json (so its fold models and the weights of ``yoho train`` are one
    recipe); a coarse scale no wider than the patch, or a non-positive one, is refused in one line."""
    pytest.importorskip("torch")
    from pathlib import Path

    import yoho.train.trainer as trainer
    from yoho.cli import main

    seen = []
    monkeypatch.setattr(trainer, "train", lambda cfg, log, resume=False, time_limit_s=None: seen.append(cfg) or {})
    base = ["train", "--data", str(tmp_path), "--out", str(tmp_path / "w.npz")]
    assert main(base + ["--context-scale", "0.6", "0.1"]) == 0
    recipes = json.loads((Path(__file__).resolve().parents[1] / "benchmarks" / "recipes.json").read_text())
    assert seen[0].patch == recipes["two-scale-triplet-lr5e-4"]["set"]["patch"]
    assert main(base + ["--context-scale", "0.2", "0.1"]) == 2
    assert "--context-scale 0.2 0.1: the coarse scale needs a radius over" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(base + ["--context-scale", "0.6", "0"])
    assert "must be a positive number" in capsys.readouterr().err
