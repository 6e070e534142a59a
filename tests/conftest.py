import numpy as np
import pytest


@pytest.fixture
def rng():
    """A seeded generator so every test is reproducible."""
    return np.random.default_rng(1234)


def _write_log(path, records, size):
    with open(path, "w") as fh:
        for i, j, n, mat in records:
            fh.write(f"{i}\t {j}\t {n}\n")
            for row in mat.reshape(size, size):
                fh.write(" ".join(f"{v:.10e}" for v in row) + "\n")


def make_tiny_benchmark(root, layout="predator", n_fragments=4, seed=0):
    """Write a tiny 3DMatch-style dataset from the synthetic room; return {k: T_world_fragment}."""
    from pathlib import Path

    from yoho.geometry import invert_transform
    from yoho.io import write_ply
    from yoho.pointops import voxel_downsample
    from yoho.synthetic import look_at, make_room, render_depth_scan

    root = Path(root)
    prims = make_room(seed)
    poses = {}
    scene = "synthetic-room"
    if layout == "predator":
        frag_dir = root / "fragments" / scene
        gt_dirs = [root / "benchmarks" / b / scene for b in ("3DMatch", "3DLoMatch")]
    else:
        frag_dir = root / scene
        gt_dirs = [root / f"{scene}-evaluation"]
    frag_dir.mkdir(parents=True)
    for d in gt_dirs:
        d.mkdir(parents=True)
    for k in range(n_fragments):
        yaw = 0.45 * k
        eye = np.array([0.1 * k, -0.05 * k, 1.4])
        pose = look_at(eye, eye + np.array([np.cos(yaw), np.sin(yaw), -0.4]))
        pts = voxel_downsample(render_depth_scan(prims, pose, seed=k, width=96, height=72), 0.03)
        poses[k] = pose
        if layout == "predator":
            np.savez(frag_dir / f"cloud_bin_{k}.npz", points=pts.astype(np.float32))
        else:
            write_ply(frag_dir / f"cloud_bin_{k}.ply", pts)
    records, infos = [], []
    for i in range(n_fragments):
        for j in range(i + 1, n_fragments):
            records.append((i, j, n_fragments, invert_transform(poses[i]) @ poses[j]))
            infos.append((i, j, n_fragments, np.diag([1000.0, 1000, 1000, 300, 300, 300])))
    for d in gt_dirs:
        _write_log(d / "gt.log", records, 4)
        _write_log(d / "gt.info", infos, 6)
    return scene, poses
