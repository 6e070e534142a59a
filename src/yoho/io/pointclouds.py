"""Read and write point clouds: .ply, .pcd, .npy, .npz, .xyz/.txt/.csv, KITTI .bin and LAS/LAZ.

Every reader returns an (N, 3) float64 array of x, y, z (other fields are dropped). Errors are
:class:`yoho.errors.InputError` with a message that names the file and says what is wrong.
``.las`` / ``.laz`` go through laspy (the ``las`` extra; LAZ through its lazrs backend), with
the header's scale and offset applied in float64, since LiDAR coordinates are large.
"""

from __future__ import annotations

import os

import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from yoho.errors import InputError

SUPPORTED_SUFFIXES = (".ply", ".pcd", ".npy", ".npz", ".xyz", ".txt", ".csv", ".pts", ".bin", ".las", ".laz")
LAS_SUFFIXES = (".las", ".laz")
LARGE_CLOUD_POINTS = 5_000_000
"""From this many points on, the command line reads a cloud in chunks, voxelised as it goes."""
CHUNK_POINTS = 2_000_000


def read_point_cloud(path: str | Path) -> NDArray[np.float64]:
    """Read the x, y, z coordinates of a point cloud file, choosing the reader by suffix.

    Args:
        path: file path; the suffix picks the format (see ``SUPPORTED_SUFFIXES``).
    Returns:
        (N, 3) float64 points in the file's units.
    Raises:
        InputError: missing file, unknown suffix, unreadable content or no x/y/z fields.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.is_dir():
        raise InputError(f"{p}: is a folder, expected a point cloud file")
    suffix = p.suffix.lower()
    readers = {
        ".ply": _read_ply,
        ".pcd": _read_pcd,
        ".npy": _read_npy,
        ".npz": _read_npz,
        ".xyz": _read_text,
        ".txt": _read_text,
        ".csv": _read_text,
        ".pts": _read_text,
        ".bin": _read_kitti_bin,
        ".las": _read_las,
        ".laz": _read_las,
    }
    if suffix not in readers:
        raise InputError(
            f"{p}: unknown point cloud format '{suffix}'; supported: {', '.join(SUPPORTED_SUFFIXES)}"
        )
    try:
        points = readers[suffix](p)
    except InputError:
        raise
    except Exception as exc:  # a parser's own error: report it with the file name
        raise InputError(f"{p}: could not read as {suffix[1:]}: {exc}") from exc
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"{p}: expected N x 3 coordinates, got shape {points.shape}")
    return points


def _mapped_xyz(path: Path):
    """The x, y, z columns of a .npy or binary .ply file, memory-mapped (not read), as a
    function from a row slice to a (n, 3) array; with the row count. None for other files."""
    suffix = path.suffix.lower()
    if suffix == ".npy":
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
        if arr.ndim != 2 or arr.shape[1] < 3:
            raise InputError(f"{path}: expected an N x 3 array, got shape {arr.shape}")
        return (lambda sl: arr[sl, :3]), len(arr)
    if suffix == ".ply":
        from plyfile import PlyData

        with open(path, "rb") as fh:
            if fh.read(3) != b"ply":
                raise InputError(f"{path}: not a PLY file (missing 'ply' magic line)")
        ply = PlyData.read(str(path), mmap="r")
        if "vertex" not in ply or ply.text:
            return None
        vertex = ply["vertex"].data
        if not all(n in (vertex.dtype.names or ()) for n in ("x", "y", "z")):
            raise InputError(f"{path}: PLY vertex element lacks x, y, z properties")
        return (lambda sl: np.stack([vertex["x"][sl], vertex["y"][sl], vertex["z"][sl]], axis=1)), len(vertex)
    return None


def _laspy(path: Path):
    """laspy, or a one-line error naming the extra."""
    try:
        import laspy
    except ImportError:
        raise InputError(f"{path}: reading {path.suffix} needs laspy: pip install 'yoho[las]'") from None
    return laspy


def _las_error(path: Path, exc: Exception, what: str) -> InputError:
    """The one-line error for a laspy failure: the missing LAZ backend, or ``what`` failed."""
    if "backend" in str(exc).lower():
        return InputError(f"{path}: reading .laz needs the lazrs backend: pip install 'yoho[las]'")
    return InputError(f"{path}: {what} ({exc})")


def _open_las(path: Path):
    laspy = _laspy(path)
    try:
        return laspy.open(str(path))
    except laspy.errors.LaspyException as exc:
        raise _las_error(path, exc, "not a readable LAS/LAZ file") from None


def _las_chunks(path: Path, chunk: int, stride: int = 1) -> Iterator[NDArray[np.float64]]:
    """(n, 3) float64 chunks of a LAS/LAZ file, scale and offset applied; every ``stride``-th point."""
    laspy = _laspy(path)
    with _open_las(path) as reader:
        try:
            for pts in reader.chunk_iterator(max(1, chunk)):
                xyz = np.stack([np.asarray(pts.x, np.float64), np.asarray(pts.y, np.float64),
                                np.asarray(pts.z, np.float64)], axis=1)
                yield xyz[::stride] if stride > 1 else xyz
        except laspy.errors.LaspyException as exc:
            raise _las_error(path, exc, "could not read LAS points") from None


def _read_las(path: Path) -> NDArray:
    chunks = list(_las_chunks(path, CHUNK_POINTS))
    return np.concatenate(chunks) if chunks else np.zeros((0, 3))


def count_points(path: str | Path) -> int | None:
    """The number of points of a .npy, binary .ply or LAS/LAZ file, from its header (None for
    others)."""
    p = Path(path)
    if not p.is_file():
        return None
    if p.suffix.lower() in LAS_SUFFIXES:
        with _open_las(p) as reader:
            return int(reader.header.point_count)
    try:
        mapped = _mapped_xyz(p)
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{p}: could not read as {p.suffix[1:]}: {exc}") from exc
    return None if mapped is None else mapped[1]


def iter_point_chunks(path: str | Path, chunk: int = CHUNK_POINTS, stride: int = 1) -> Iterator[NDArray[np.float64]]:
    """The cloud's points as (n, 3) float64 chunks of at most ``chunk`` rows, every ``stride``-th
    point. A .npy or binary .ply file is memory-mapped and a LAS/LAZ file read chunk by chunk,
    so only one chunk is ever held; other formats are read whole (and yielded as one chunk)."""
    p = Path(path)
    if p.is_file() and p.suffix.lower() in LAS_SUFFIXES:
        yield from _las_chunks(p, chunk * stride, stride)
        return
    mapped = _mapped_xyz(p) if p.is_file() else None
    if mapped is None:
        yield read_point_cloud(p)[::stride]
        return
    rows, n = mapped
    for s in range(0, n, chunk * stride):
        yield np.asarray(rows(slice(s, min(n, s + chunk * stride), stride)), dtype=np.float64)


def read_voxelised(path: str | Path, voxel_size: float, chunk: int = CHUNK_POINTS) -> NDArray[np.float64]:
    """A cloud read in chunks and voxelised at ``voxel_size`` as it is read
    (:func:`yoho.pointops.voxel_downsample_chunks`); points with NaN or infinite coordinates
    are dropped, with a warning. Peak memory stays near a few chunks plus the voxel sums.

    Raises:
        InputError: as :func:`read_point_cloud`, or when no finite point is left.
    """
    from yoho.pointops import voxel_downsample_chunks

    p = Path(path)
    dropped = [0, 0]

    def finite():
        for c in iter_point_chunks(p, chunk):
            ok = np.isfinite(c).all(axis=1)
            dropped[0] += int((~ok).sum())
            dropped[1] += len(c)
            yield c[ok]

    try:
        out = voxel_downsample_chunks(finite(), voxel_size)
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{p}: could not read as {p.suffix[1:]}: {exc}") from exc
    if dropped[0]:
        warnings.warn(f"{p}: dropped {dropped[0]} of {dropped[1]} points with NaN or infinite coordinates")
    if not len(out):
        raise InputError(f"{p}: no point with finite coordinates")
    return out


def _read_ply(path: Path) -> NDArray:
    from plyfile import PlyData

    with open(path, "rb") as fh:
        if fh.read(3) != b"ply":
            raise InputError(f"{path}: not a PLY file (missing 'ply' magic line)")
    ply = PlyData.read(str(path))
    if "vertex" not in ply:
        raise InputError(f"{path}: PLY file has no 'vertex' element")
    vertex = ply["vertex"].data
    names = vertex.dtype.names or ()
    if not all(n in names for n in ("x", "y", "z")):
        raise InputError(f"{path}: PLY vertex element lacks x, y, z properties (has {names})")
    return np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1)


_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4",
              ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def _read_pcd(path: Path) -> NDArray:
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    offset = 0
    while True:
        end = raw.find(b"\n", offset)
        if end < 0:
            raise InputError(f"{path}: PCD header has no DATA line")
        line = raw[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        header[key.upper()] = values
        if key.upper() == "DATA":
            break
    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        n_points = int(header["POINTS"][0]) if "POINTS" in header else (
            int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0]))
    except (KeyError, ValueError, IndexError) as exc:
        raise InputError(f"{path}: malformed PCD header ({exc})") from exc
    if not all(f in fields for f in ("x", "y", "z")):
        raise InputError(f"{path}: PCD file lacks x, y, z fields (has {fields})")
    mode = header["DATA"][0].lower()
    columns = []  # (name, dtype, count)
    for name, size, typ, count in zip(fields, sizes, types, counts):
        if (typ.upper(), size) not in _PCD_TYPES:
            raise InputError(f"{path}: unsupported PCD field type {typ}{size} for '{name}'")
        columns.append((name, _PCD_TYPES[(typ.upper(), size)], count))
    if mode == "ascii":
        table = np.loadtxt(raw[offset:].decode("ascii").splitlines(), ndmin=2)
        starts = np.cumsum([0] + [c for _, _, c in columns])
        idx = [int(starts[fields.index(f)]) for f in ("x", "y", "z")]
        return table[:n_points, idx]
    if mode == "binary":
        dtype = np.dtype([(f"{n}_{i}", dt, (c,)) if c > 1 else (f"{n}_{i}", dt)
                          for i, (n, dt, c) in enumerate(columns)]).newbyteorder("<")
        need = dtype.itemsize * n_points
        if len(raw) - offset < need:
            raise InputError(f"{path}: PCD binary data is truncated ({len(raw) - offset} of {need} bytes)")
        data = np.frombuffer(raw, dtype=dtype, count=n_points, offset=offset)
        return np.stack([data[f"{f}_{fields.index(f)}"] for f in ("x", "y", "z")], axis=1)
    raise InputError(
        f"{path}: PCD DATA '{mode}' is not supported (ascii and binary are); "
        "convert it, e.g. with Open3D, to binary PCD or PLY")


def _points_from_array(path: Path, arr: NDArray) -> NDArray:
    arr = np.asarray(arr)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise InputError(f"{path}: expected an N x 3 (or wider) array, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number):
        raise InputError(f"{path}: array is not numeric (dtype {arr.dtype})")
    return arr[:, :3]


def _read_npy(path: Path) -> NDArray:
    return _points_from_array(path, np.load(path, allow_pickle=False))


def _read_npz(path: Path) -> NDArray:
    with np.load(path, allow_pickle=False) as data:
        for key in ("points", "xyz", "pcd", "coords"):
            if key in data:
                return _points_from_array(path, data[key])
        keys = list(data.keys())
        for key in keys:
            arr = data[key]
            if arr.ndim == 2 and arr.shape[1] >= 3:
                return _points_from_array(path, arr)
    raise InputError(f"{path}: no N x 3 array in npz (keys: {keys}); store it under 'points'")


def _read_text(path: Path) -> NDArray:
    text = path.read_text(errors="replace").replace(",", " ")
    rows = []
    for line in text.splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#") or parts[0].startswith("//"):
            continue
        try:
            rows.append([float(v) for v in parts[:3]])
        except ValueError:
            if rows:
                raise InputError(f"{path}: non-numeric line after data: {line[:60]!r}")
            continue  # a header line before the data
        if len(rows[-1]) < 3:
            raise InputError(f"{path}: line with fewer than 3 values: {line[:60]!r}")
    return np.asarray(rows, dtype=np.float64).reshape(-1, 3)


def _read_kitti_bin(path: Path) -> NDArray:
    size = path.stat().st_size
    if size % 16 != 0:
        raise InputError(f"{path}: KITTI .bin must hold float32 x,y,z,intensity records "
                         f"(size {size} is not a multiple of 16 bytes)")
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)[:, :3]


FLOAT64_FROM = 1e4
"""write_ply stores coordinates as float64 from this magnitude on (float32 keeps ~1 mm there)."""


def write_ply(path: str | Path, points: NDArray, colors: NDArray | None = None,
              binary: bool = True) -> None:
    """Write (N, 3) points, optionally with (N, 3) uint8 colours, to a PLY file: float32
    coordinates, or float64 where they reach ``FLOAT64_FROM`` (georeferenced scans, where
    float32 would round to decimetres)."""
    from plyfile import PlyData, PlyElement

    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{path}: write_ply expects N x 3 points, got shape {pts.shape}")
    kind = "f8" if len(pts) and np.abs(pts).max() >= FLOAT64_FROM else "f4"
    fields = [("x", kind), ("y", kind), ("z", kind)]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertex = np.empty(len(pts), dtype=fields)
    vertex["x"], vertex["y"], vertex["z"] = pts.T
    if colors is not None:
        c = np.asarray(colors, dtype=np.uint8)
        vertex["red"], vertex["green"], vertex["blue"] = c.T
    PlyData([PlyElement.describe(vertex, "vertex")], text=not binary).write(str(path))


def validate_points(points: NDArray, name: str = "points", min_points: int = 3) -> NDArray[np.float64]:
    """Check an (N, 3) array is usable and return it as float64.

    Raises:
        InputError: wrong shape, empty, too few points, or NaN/inf coordinates.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{name}: expected an N x 3 array of coordinates, got shape {pts.shape}")
    if len(pts) == 0:
        raise InputError(f"{name}: the point cloud is empty")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.all():
        raise InputError(f"{name}: every point has a NaN or infinite coordinate")
    if bad.any():
        warnings.warn(f"{name}: dropped {int(bad.sum())} points with NaN or infinite coordinates")
        pts = pts[~bad]
    if len(pts) < min_points:
        raise InputError(f"{name}: only {len(pts)} valid points; at least {min_points} are needed")
    return pts


def _make_dir(folder: Path, a_file_there: str, cannot: str) -> None:
    """mkdir -p ``folder``; InputError ``a_file_there`` when a file holds its place, ``cannot``
    with the system's reason when it cannot be made."""
    if folder.exists() and not folder.is_dir():
        raise InputError(a_file_there)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{cannot} ({exc.strerror or exc})") from exc


def make_folder(path: str | Path, what: str = "output folder") -> Path:
    """Make the folder ``path`` (and its parents) and raise InputError, with the reason in one
    line, unless it then exists and is writable. Called before any work. Returns it as a Path."""
    p = Path(path)
    _make_dir(p, f"{what} {p}: a file is there, not a folder", f"{what} {p}: cannot make it")
    if not os.access(p, os.W_OK):
        raise InputError(f"{what} {p}: not writable")
    return p


def check_writable(path: str | Path, what: str = "output", make_parent: bool = False) -> None:
    """Raise InputError unless ``path`` can be written: its folder exists and is writable, and
    it is not a folder itself; with ``make_parent`` the folder is made first (a one-line error
    when it cannot be). Called before any work, so that a long run never ends in a failed
    write."""
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if make_parent:
        _make_dir(parent, f"{what} {p}: {parent} is a file, not a folder", f"{what} {p}: cannot make its folder")
    if p.is_dir():
        raise InputError(f"{what} {p} is a folder; give a file name")
    if not parent.is_dir():
        raise InputError(f"{what} {p}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise InputError(f"{what} {p}: not writable")
