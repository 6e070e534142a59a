"""3DMatch trajectory files (gt.log, gt.info, estimated .log) and 4x4 transform files.

A 3DMatch ``.log`` record is a line ``i j n_fragments`` followed by four rows of a 4x4 matrix
T that maps points of fragment j into the frame of fragment i (x_i = T x_j), i.e.
T = T_i_j = T_target_source with source = j and target = i. A ``.info`` record is the same
header line followed by a 6x6 information matrix.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from yoho.errors import InputError


@dataclass(frozen=True)
class LogRecord:
    """One record of a .log/.info file: fragment ids and a square matrix."""

    i: int
    j: int
    n_fragments: int
    matrix: NDArray[np.float64]


def _read_records(path: str | Path, size: int) -> list[LogRecord]:
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    lines = [ln.split() for ln in p.read_text().splitlines() if ln.strip()]
    if len(lines) % (size + 1) != 0:
        raise InputError(
            f"{p}: expected records of 1 header line + {size} matrix rows, "
            f"but the file has {len(lines)} non-empty lines")
    records = []
    for k in range(0, len(lines), size + 1):
        head = lines[k]
        try:
            i, j, n = (int(float(v)) for v in head[:3])
            mat = np.array([[float(v) for v in row] for row in lines[k + 1:k + 1 + size]])
        except ValueError as exc:
            raise InputError(f"{p}: record at line {k + 1} is not numeric: {exc}") from exc
        if len(head) < 3 or mat.shape != (size, size):
            raise InputError(f"{p}: record at line {k + 1} is malformed "
                             f"(header {head}, matrix shape {mat.shape})")
        records.append(LogRecord(i, j, n, mat))
    return records


def read_log(path: str | Path) -> list[LogRecord]:
    """Read a 3DMatch .log file: records with 4x4 T_i_j (x_i = T x_j)."""
    return _read_records(path, 4)


def read_info(path: str | Path) -> list[LogRecord]:
    """Read a 3DMatch .info file: records with 6x6 information matrices."""
    return _read_records(path, 6)


def _write_records(path: str | Path, records: list[LogRecord]) -> None:
    with open(path, "w") as fh:
        for r in records:
            fh.write(f"{r.i}\t {r.j}\t {r.n_fragments}\t\n")
            for row in np.asarray(r.matrix):
                fh.write("\t ".join(f"{v:.8e}" for v in row) + "\t\n")


def write_log(path: str | Path, records: list[LogRecord]) -> None:
    """Write 4x4 records in the 3DMatch .log format (e.g. estimated transforms)."""
    for r in records:
        if np.asarray(r.matrix).shape != (4, 4):
            raise ValueError("write_log expects 4x4 matrices")
    _write_records(path, records)


def write_info(path: str | Path, records: list[LogRecord]) -> None:
    """Write 6x6 records in the 3DMatch .info format."""
    for r in records:
        if np.asarray(r.matrix).shape != (6, 6):
            raise ValueError("write_info expects 6x6 matrices")
    _write_records(path, records)


def read_transform(path: str | Path) -> NDArray[np.float64]:
    """Read a 4x4 transform from text (4 rows of 4 numbers, or 3 rows of 4) or JSON.

    JSON may be a 4x4 list or an object with a ``T_target_source`` (or ``transform``) entry.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    text = p.read_text()
    try:
        if p.suffix.lower() == ".json" or text.lstrip().startswith(("{", "[")):
            data = json.loads(text)
            if isinstance(data, dict):
                for key in ("T_target_source", "transform", "T"):
                    if key in data:
                        data = data[key]
                        break
            mat = np.asarray(data, dtype=np.float64)
        else:
            mat = np.array([[float(v) for v in ln.replace(",", " ").split()]
                            for ln in text.splitlines() if ln.strip() and not ln.startswith("#")])
    except (ValueError, TypeError) as exc:
        raise InputError(f"{p}: not a 4x4 transform: {exc}") from exc
    if mat.shape == (3, 4):
        mat = np.vstack([mat, [0, 0, 0, 1]])
    if mat.shape != (4, 4):
        raise InputError(f"{p}: expected a 4x4 transform, got shape {mat.shape}")
    return mat


def write_transform(path: str | Path, transform: NDArray) -> None:
    """Write a 4x4 transform as text (4 rows), or as JSON when the path ends in .json."""
    mat = np.asarray(transform, dtype=np.float64)
    if mat.shape != (4, 4):
        raise ValueError(f"expected a 4x4 transform, got shape {mat.shape}")
    p = Path(path)
    if p.suffix.lower() == ".json":
        p.write_text(json.dumps({"T_target_source": mat.tolist()}, indent=2) + "\n")
    else:
        p.write_text("\n".join(" ".join(f"{v:.10g}" for v in row) for row in mat) + "\n")
