import numpy as np
import pytest
from scipy.spatial import cKDTree

from conftest import make_tiny_benchmark
from yoho.datasets import load_benchmark
from yoho.errors import InputError
from yoho.geometry import apply_transform
from yoho.metrics import transformation_rmse_sq


@pytest.mark.parametrize("layout", ["predator", "official"])
def test_both_layouts_are_found_by_listing(tmp_path, layout):
    scene, _ = make_tiny_benchmark(tmp_path, layout=layout, n_fragments=3)
    bench = load_benchmark(tmp_path, "3DMatch")
    assert [s.name for s in bench.scenes] == [scene]
    s = bench.scenes[0]
    assert [(p.i, p.j) for p in s.pairs] == [(0, 1), (0, 2), (1, 2)]
    assert s.pairs[0].information.shape == (6, 6)
    assert bench.load_fragment(s, 1).shape[1] == 3


def _median_alignment_error(bench, scene, pair):
    T, _ = bench.pair_ground_truth(pair)
    src = bench.load_fragment(scene, pair.j)
    tgt = bench.load_fragment(scene, pair.i)
    d, _ = cKDTree(tgt).query(apply_transform(T, src))
    return np.median(d)


def test_rotated_variant_keeps_ground_truth_consistent(tmp_path):
    make_tiny_benchmark(tmp_path, n_fragments=3)
    plain = load_benchmark(tmp_path, "3DMatch")
    rotated = load_benchmark(tmp_path, "3DMatch", rotation_seed=5)
    s_plain, s_rot = plain.scenes[0], rotated.scenes[0]
    p_plain, p_rot = s_plain.pairs[0], s_rot.pairs[0]
    assert not np.allclose(plain.load_fragment(s_plain, 0), rotated.load_fragment(s_rot, 0))
    assert _median_alignment_error(rotated, s_rot, p_rot) == pytest.approx(
        _median_alignment_error(plain, s_plain, p_plain), abs=1e-9)
    # The same estimate error (a 5 cm shift in the source frame) scores the same RMSE.
    T_plain, info_plain = plain.pair_ground_truth(p_plain)
    T_rot, info_rot = rotated.pair_ground_truth(p_rot)
    shift = np.eye(4)
    shift[:3, 3] = [0.05, 0.0, 0.0]
    r_j = rotated.fragment_rotation(s_rot.name, p_rot.j)
    shift_rot = np.eye(4)
    shift_rot[:3, 3] = r_j @ shift[:3, 3]
    assert transformation_rmse_sq(T_rot @ shift_rot, T_rot, info_rot) == pytest.approx(
        transformation_rmse_sq(T_plain @ shift, T_plain, info_plain))


def test_missing_or_empty_dataset_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_benchmark(tmp_path / "nope")
    with pytest.raises(InputError, match="found no 3DMatch scene"):
        load_benchmark(tmp_path)
    with pytest.raises(InputError, match="unknown benchmark"):
        load_benchmark(tmp_path, "KITTI")


def test_bunny_scans_read_with_their_poses(tmp_path):
    from yoho.datasets import find_bunny_scans, load_bunny_scans

    scans = tmp_path / "bunny" / "scans"
    scans.mkdir(parents=True)
    pose = np.eye(4)
    pose[:3, 3] = [0.1, 0.2, 0.3]
    rows = "\n".join(" ".join(str(v) for v in row) for row in pose)
    (scans / "poses_scan_to_world.txt").write_text(f"a\n{rows}\nmissing\n{rows}\n")
    np.savez(scans / "a.npz", points=np.arange(30, dtype=np.float32).reshape(10, 3))
    assert find_bunny_scans(tmp_path) == tmp_path / "bunny"
    loaded = load_bunny_scans(tmp_path / "bunny")
    assert list(loaded) == ["a"]  # a scan without its file is left out
    points, T = loaded["a"]
    assert points.shape == (10, 3) and np.array_equal(T, pose)
    (scans / "poses_scan_to_world.txt").write_text("a\n1 2 3\n")
    with pytest.raises(InputError, match="4x4"):
        load_bunny_scans(tmp_path / "bunny")
    with pytest.raises(InputError, match="poses_scan_to_world"):
        load_bunny_scans(tmp_path)
    assert find_bunny_scans(tmp_path / "nowhere") is None
