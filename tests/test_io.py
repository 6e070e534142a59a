import json
import struct

import numpy as np
import pytest

from yoho.errors import InputError
from yoho.io import (LogRecord, read_info, read_log, read_point_cloud, read_transform,
                     validate_points, write_info, write_log, write_ply, write_transform)


@pytest.fixture
def points(rng):
    return rng.normal(size=(25, 3)).astype(np.float32).astype(np.float64)


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path, points, binary):
    p = tmp_path / "a.ply"
    write_ply(p, points, binary=binary)
    np.testing.assert_allclose(read_point_cloud(p), points, atol=1e-6)


def test_ply_with_extra_properties_and_faces(tmp_path):
    text = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            "property float z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\n"
            "end_header\n0 0 0 255\n1 0 0 0\n0 1 0 9\n3 0 1 2\n")
    p = tmp_path / "m.ply"
    p.write_text(text)
    np.testing.assert_allclose(read_point_cloud(p), [[0, 0, 0], [1, 0, 0], [0, 1, 0]])


def _pcd_header(n, data):
    return (f"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\n"
            f"COUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n")


def test_pcd_ascii(tmp_path, points):
    p = tmp_path / "a.pcd"
    body = "\n".join(" ".join(f"{v:.7f}" for v in row) + " 0.5" for row in points)
    p.write_text(_pcd_header(len(points), "ascii") + body + "\n")
    np.testing.assert_allclose(read_point_cloud(p), points, atol=1e-6)


def test_pcd_binary(tmp_path, points):
    p = tmp_path / "b.pcd"
    payload = b"".join(struct.pack("<4f", *row, 1.0) for row in points)
    p.write_bytes(_pcd_header(len(points), "binary").encode() + payload)
    np.testing.assert_allclose(read_point_cloud(p), points, atol=1e-6)


def test_pcd_truncated_and_compressed_give_clear_errors(tmp_path, points):
    p = tmp_path / "t.pcd"
    p.write_bytes(_pcd_header(len(points), "binary").encode() + b"\0" * 10)
    with pytest.raises(InputError, match="truncated"):
        read_point_cloud(p)
    p.write_bytes(_pcd_header(len(points), "binary_compressed").encode() + b"\0" * 10)
    with pytest.raises(InputError, match="binary_compressed"):
        read_point_cloud(p)


def test_numpy_text_and_kitti(tmp_path, points):
    np.save(tmp_path / "a.npy", points)
    np.savez(tmp_path / "a.npz", points=points)
    np.savez(tmp_path / "b.npz", whatever=np.hstack([points, points]))
    (tmp_path / "a.xyz").write_text("x y z\n" + "\n".join(" ".join(repr(float(v)) for v in r) for r in points))
    (tmp_path / "a.csv").write_text("\n".join(",".join(repr(float(v)) for v in r) for r in points))
    np.hstack([points, np.ones((len(points), 1))]).astype("<f4").tofile(tmp_path / "a.bin")
    for name in ("a.npy", "a.npz", "b.npz", "a.xyz", "a.csv"):
        np.testing.assert_allclose(read_point_cloud(tmp_path / name), points, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(read_point_cloud(tmp_path / "a.bin"), points, atol=1e-6)


def test_read_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_point_cloud(tmp_path / "missing.ply")
    (tmp_path / "a.obj").write_text("v 0 0 0\n")
    with pytest.raises(InputError, match="unknown point cloud format"):
        read_point_cloud(tmp_path / "a.obj")
    (tmp_path / "bad.ply").write_text("not a ply\n")
    with pytest.raises(InputError, match="bad.ply"):
        read_point_cloud(tmp_path / "bad.ply")
    (tmp_path / "bad.bin").write_bytes(b"\0" * 10)
    with pytest.raises(InputError, match="multiple of 16"):
        read_point_cloud(tmp_path / "bad.bin")
    np.save(tmp_path / "flat.npy", np.zeros(5))
    with pytest.raises(InputError, match="N x 3"):
        read_point_cloud(tmp_path / "flat.npy")


def test_validate_points():
    with pytest.raises(InputError, match="empty"):
        validate_points(np.zeros((0, 3)))
    with pytest.raises(InputError, match="NaN"):
        validate_points(np.full((5, 3), np.nan))
    with pytest.raises(InputError, match="at least"):
        validate_points(np.zeros((2, 3)), min_points=10)
    with pytest.warns(UserWarning, match="dropped 1"):
        out = validate_points(np.array([[0, 0, 0], [np.nan, 0, 0], [1, 1, 1], [2, 2, 2.0]]))
    assert out.shape == (3, 3)


def test_log_and_info_round_trip(tmp_path, rng):
    recs = [LogRecord(0, k + 2, 10, np.vstack([rng.normal(size=(3, 4)), [0, 0, 0, 1]])) for k in range(3)]
    write_log(tmp_path / "a.log", recs)
    back = read_log(tmp_path / "a.log")
    assert [(r.i, r.j, r.n_fragments) for r in back] == [(0, 2, 10), (0, 3, 10), (0, 4, 10)]
    for a, b in zip(recs, back):
        np.testing.assert_allclose(a.matrix, b.matrix, rtol=1e-8)
    infos = [LogRecord(1, 2, 10, rng.normal(size=(6, 6)))]
    write_info(tmp_path / "a.info", infos)
    np.testing.assert_allclose(read_info(tmp_path / "a.info")[0].matrix, infos[0].matrix, rtol=1e-8)
    (tmp_path / "broken.log").write_text("0 1 2\n1 0 0 0\n")
    with pytest.raises(InputError, match="broken.log"):
        read_log(tmp_path / "broken.log")


def test_transform_text_and_json(tmp_path, rng):
    T = np.vstack([rng.normal(size=(3, 4)), [0, 0, 0, 1]])
    write_transform(tmp_path / "T.txt", T)
    write_transform(tmp_path / "T.json", T)
    np.testing.assert_allclose(read_transform(tmp_path / "T.txt"), T, rtol=1e-9)
    np.testing.assert_allclose(read_transform(tmp_path / "T.json"), T)
    assert "T_target_source" in json.loads((tmp_path / "T.json").read_text())
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    with pytest.raises(InputError, match="4x4"):
        read_transform(tmp_path / "bad.txt")


def test_chunked_voxelising_equals_the_one_array_result(tmp_path, rng):
    from yoho.io import count_points, read_voxelised
    from yoho.io.pointclouds import iter_point_chunks
    from yoho.pointops import voxel_downsample, voxel_downsample_chunks

    pts = rng.uniform(-1, 1, size=(12_345, 3))
    whole = voxel_downsample(pts, 0.1)
    np.testing.assert_array_equal(voxel_downsample_chunks([pts], 0.1), whole)
    np.testing.assert_allclose(voxel_downsample_chunks(np.array_split(pts, 7), 0.1), whole, atol=1e-12)
    np.save(tmp_path / "a.npy", pts.astype(np.float32))
    write_ply(tmp_path / "a.ply", pts.astype(np.float32), binary=True)
    ref = voxel_downsample(pts.astype(np.float32).astype(np.float64), 0.1)
    for name in ("a.npy", "a.ply"):
        assert count_points(tmp_path / name) == len(pts)
        chunks = list(iter_point_chunks(tmp_path / name, chunk=1000))
        assert len(chunks) == 13 and all(c.dtype == np.float64 for c in chunks)
        np.testing.assert_allclose(read_voxelised(tmp_path / name, 0.1, chunk=1000), ref, atol=1e-9)
        strided = np.concatenate(list(iter_point_chunks(tmp_path / name, chunk=1000, stride=10)))
        np.testing.assert_array_equal(strided, pts.astype(np.float32)[::10])
    np.savetxt(tmp_path / "a.xyz", pts)
    assert count_points(tmp_path / "a.xyz") is None  # text: no header count, read whole


def test_chunked_reading_drops_nan_points_and_rejects_all_nan(tmp_path):
    from yoho.errors import InputError
    from yoho.io import read_voxelised

    pts = np.array([[0.0, 0, 0], [np.nan, 0, 0], [1, 1, 1], [np.inf, 2, 2]])
    np.save(tmp_path / "b.npy", pts)
    with pytest.warns(UserWarning, match="dropped 2 of 4 points"):
        out = read_voxelised(tmp_path / "b.npy", 0.5, chunk=2)
    assert len(out) == 2
    np.save(tmp_path / "c.npy", np.full((5, 3), np.nan))
    with pytest.warns(UserWarning), pytest.raises(InputError, match="no point with finite"):
        read_voxelised(tmp_path / "c.npy", 0.5)
    np.save(tmp_path / "d.npy", np.zeros((5, 2)))
    with pytest.raises(InputError, match="N x 3"):
        read_voxelised(tmp_path / "d.npy", 0.5)


def test_large_clouds_are_read_voxelised_by_the_command_line(tmp_path, rng, monkeypatch):
    import yoho.io
    from yoho.cli.options import load_clouds as _load_clouds

    pts = rng.uniform(0, 3, size=(20_000, 3))
    np.save(tmp_path / "big.npy", pts)
    np.save(tmp_path / "small.npy", pts[:5000])
    monkeypatch.setattr(yoho.io, "LARGE_CLOUD_POINTS", 10_000)
    (big, small), voxel = _load_clouds([str(tmp_path / "big.npy"), str(tmp_path / "small.npy")], 0.1)
    assert voxel == 0.1 and len(small) == 5000 and len(big) < len(pts)
    from yoho.pointops import voxel_downsample

    np.testing.assert_allclose(big, voxel_downsample(pts, 0.05), atol=1e-12)  # at half the voxel
    with pytest.warns(UserWarning, match="auto"):
        (_, _), auto = _load_clouds([str(tmp_path / "big.npy"), str(tmp_path / "small.npy")], "auto")
    assert isinstance(auto, float) and auto > 0


def _write_las(path, xyz, offset, scale=0.001, compressed=False):
    laspy = pytest.importorskip("laspy")
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.offsets = np.asarray(offset, dtype=np.float64)
    header.scales = np.array([scale] * 3)
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.write(str(path))


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_and_laz_keep_large_coordinates_in_float64(tmp_path, rng, suffix):
    """UTM-sized coordinates: the header's scale and offset are applied in float64, so points
    come back to the file's 1 mm resolution (float32 would round them to decimetres)."""
    laspy = pytest.importorskip("laspy")
    if suffix == ".laz" and not laspy.LazBackend.detect_available():
        pytest.skip("no LAZ backend")
    from yoho.io import count_points, iter_point_chunks, read_voxelised

    origin = np.array([512345.0, 4123456.0, 250.0])
    xyz = origin + rng.uniform(0, 20, size=(5000, 3))
    p = tmp_path / f"scan{suffix}"
    _write_las(p, xyz, origin)
    back = read_point_cloud(p)
    assert back.dtype == np.float64 and back.shape == (5000, 3)
    np.testing.assert_allclose(back, xyz, atol=6e-4, rtol=0)
    assert count_points(p) == 5000
    chunks = list(iter_point_chunks(p, chunk=1200))
    assert [len(c) for c in chunks] == [1200] * 4 + [200]
    np.testing.assert_allclose(np.concatenate(chunks), back)
    assert len(np.concatenate(list(iter_point_chunks(p, chunk=1000, stride=5)))) == 1000
    vox = read_voxelised(p, 1.0, chunk=700)
    assert len(vox) < 5000 and np.all(np.abs(vox - origin - 10) <= 10.5)


def test_las_without_laspy_names_the_extra(tmp_path, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_laspy(name, *a, **k):
        if name == "laspy":
            raise ImportError("no laspy")
        return real(name, *a, **k)

    (tmp_path / "a.las").write_bytes(b"LASF" + bytes(300))
    monkeypatch.setattr(builtins, "__import__", no_laspy)
    with pytest.raises(InputError, match=r"yoho\[las\]"):
        read_point_cloud(tmp_path / "a.las")


def test_not_a_las_file_is_one_line(tmp_path):
    pytest.importorskip("laspy")
    (tmp_path / "bad.las").write_bytes(b"nonsense" * 20)
    with pytest.raises(InputError, match="bad.las"):
        read_point_cloud(tmp_path / "bad.las")


def test_write_ply_keeps_large_coordinates(tmp_path):
    pts = np.array([[512345.123, 4123456.789, 250.5], [512346.001, 4123457.002, 251.0]])
    write_ply(tmp_path / "g.ply", pts)
    np.testing.assert_allclose(read_point_cloud(tmp_path / "g.ply"), pts, atol=1e-6)


def test_output_folders_are_made_or_refused_in_one_line(tmp_path):
    """make_folder makes a missing folder and its parents; check_writable with make_parent
    makes a file's folder; a path under a plain file, or a folder as a file name, is an
    InputError naming the flag, before any work."""
    from yoho.io import check_writable, make_folder

    made = make_folder(tmp_path / "a" / "b", "--out")
    assert made.is_dir()
    check_writable(tmp_path / "c" / "d" / "report.json", "--report", make_parent=True)
    assert (tmp_path / "c" / "d").is_dir()
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    with pytest.raises(InputError, match=r"^--out .*file\.txt/sub: cannot make it"):
        make_folder(blocker / "sub", "--out")
    with pytest.raises(InputError, match=r"^--report .*: cannot make its folder"):
        check_writable(blocker / "sub" / "r.json", "--report", make_parent=True)
    with pytest.raises(InputError, match="does not exist"):  # without make_parent nothing is made
        check_writable(tmp_path / "e" / "r.json", "--report")
    assert not (tmp_path / "e").exists()
    with pytest.raises(InputError, match="is a folder"):
        check_writable(made, "--report", make_parent=True)
    with pytest.raises(InputError, match="a file is there, not a folder"):  # a file where the folder should be
        make_folder(blocker, "--out")
    with pytest.raises(InputError, match=r"file\.txt is a file, not a folder"):
        check_writable(blocker / "r.json", "--report", make_parent=True)
