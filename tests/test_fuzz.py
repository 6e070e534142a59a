"""Bad input, tried for real: corrupted files and degenerate clouds get a one-line error or a
flagged result, never a traceback."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from yoho.cli import main
from yoho.errors import InputError
from yoho.io import read_point_cloud, validate_points, write_ply


def _valid_files(folder: Path) -> dict[str, bytes]:
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(60, 3))
    write_ply(folder / "a.ply", pts)
    write_ply(folder / "b.ply", pts, binary=False)
    np.save(folder / "c.npy", pts)
    np.savez(folder / "d.npz", points=pts)
    (folder / "e.xyz").write_text("\n".join(" ".join(f"{v:.5f}" for v in p) for p in pts))
    header = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
              f"WIDTH {len(pts)}\nHEIGHT 1\nPOINTS {len(pts)}\nDATA binary\n")
    (folder / "f.pcd").write_bytes(header.encode() + pts.astype(np.float32).tobytes())
    pts.astype(np.float32).repeat(4, axis=1)[:, :4].tofile(folder / "g.bin")
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return _valid_files(tmp_path_factory.mktemp("corpus"))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_corrupted_files_read_or_fail_clearly(corpus, tmp_path, data):
    name = data.draw(st.sampled_from(sorted(corpus)))
    raw = bytearray(corpus[name])
    mode = data.draw(st.sampled_from(["truncate", "flip", "garbage", "swap-suffix"]))
    if mode == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    elif mode == "flip":
        for _ in range(data.draw(st.integers(1, 20))):
            raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    elif mode == "garbage":
        raw = bytearray(data.draw(st.binary(max_size=400)))
    suffix = Path(name).suffix
    if mode == "swap-suffix":
        suffix = data.draw(st.sampled_from([".ply", ".pcd", ".npy", ".npz", ".xyz", ".bin", ".csv"]))
    path = tmp_path / f"x{suffix}"
    path.write_bytes(bytes(raw))
    try:
        pts = validate_points(read_point_cloud(path), str(path))
    except InputError as exc:
        assert str(path) in str(exc) or "x" in str(exc)
        assert "\n" not in str(exc)
        return
    assert pts.ndim == 2 and pts.shape[1] == 3 and np.isfinite(pts).all()


@pytest.mark.parametrize("make, match", [
    (lambda rng: np.zeros((0, 3)), "empty"),
    (lambda rng: np.zeros((1, 3)), "at least 3"),
    (lambda rng: np.zeros((5000, 3)), "remain after voxel"),  # duplicates of one point
    (lambda rng: np.full((200, 3), np.inf), "NaN or infinite"),
    (lambda rng: rng.uniform(-1, 1, (5000, 3)) * 1e30, "too large"),
])
def test_degenerate_clouds_through_the_cli(tmp_path, capsys, rng, make, match):
    np.save(tmp_path / "bad.npy", make(rng))
    np.save(tmp_path / "ok.npy", rng.uniform(-2, 2, (3000, 3)))
    code = main(["register", str(tmp_path / "bad.npy"), str(tmp_path / "ok.npy"), "--refine", "none"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err, err
    assert match in err and len([ln for ln in err.splitlines() if ln.startswith("yoho: error")]) == 1


def test_a_folder_or_a_missing_file_in_place_of_a_scan(tmp_path, capsys):
    (tmp_path / "dir.ply").mkdir()
    assert main(["merge", str(tmp_path / "dir.ply"), str(tmp_path / "nope.ply"), "--out", str(tmp_path / "m.ply")]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(["register", str(tmp_path / "nope.ply"), str(tmp_path / "nope.ply")]) == 2
    assert "no such file" in capsys.readouterr().err


@pytest.mark.parametrize("argv, option", [
    (["register", "a.ply", "b.ply", "--iters", "0"], "--iters"),
    (["register", "a.ply", "b.ply", "--keypoints", "-5"], "--keypoints"),
    (["merge", "a.ply", "b.ply", "--out", "m.ply", "--workers", "0"], "--workers"),
    (["benchmark", "--data", ".", "--max-pairs", "ten"], "--max-pairs"),
])
def test_counts_below_one_are_refused_in_one_line(argv, option, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert option in err[-1] and "Traceback" not in "".join(err)


def test_register_refuses_zero_iterations(rng):
    from yoho.pipeline import register

    pts = rng.uniform(-1, 1, size=(500, 3))
    with pytest.raises(InputError, match="iters must be at least 1"):
        register(pts, pts, iters=0)
