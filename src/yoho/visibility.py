"""Free space: what a scan's sensor saw through, and whether another scan's surface lies there.

A scan taken by a depth camera or a LiDAR holds, along every ray from its sensor, the first
surface the ray met: the space in front of it is empty. A second scan placed by a wrong
registration, for example a room taken 180 degrees turned, puts surface into that empty
space, even where its points happen to fit the first scan's walls. The test assumes the
sensor sits at the origin of the scan's frame, as it does for 3DMatch fragments (the frame of
their first camera), RGB-D frames and LiDAR sweeps.

A :class:`RangeImage` bins the scan's directions on a cube map (six faces of ``cells`` x
``cells`` cells, about 90 / ``cells`` degrees each) and keeps, per cell, the nearest range. A
point of another scan violates free space when it lies nearer the sensor than that range by
more than a margin in its cell and in the eight cells around it (so an occluding edge, where
neighbouring cells see far and near surfaces, claims nothing). Cells no point fell in claim
nothing either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import minimum_filter

from yoho.geometry import apply_transform, invert_transform

CUBE_CELLS = 64
"""Cells along a cube-map face's side: about 1.4 degrees a cell."""
MARGIN_VOXELS = 4.0
"""A point this much (in voxels) nearer a sensor than the surface it saw lies in its free space."""


def _cube_cells(directions: NDArray, cells: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """(face (N,), row (N,), column (N,)) of unit-free ``directions`` (N, 3) on the cube map.
    The face is 2 x the major axis + (1 if its component is negative); rows and columns grid
    the other two components divided by the major one, in [-1, 1]."""
    major = np.argmax(np.abs(directions), axis=1)
    idx = np.arange(len(directions))
    m = directions[idx, major]
    face = 2 * major + (m < 0)
    u = directions[idx, (major + 1) % 3] / np.abs(m)
    v = directions[idx, (major + 2) % 3] / np.abs(m)
    row = np.clip(((u + 1) * 0.5 * cells).astype(np.int64), 0, cells - 1)
    col = np.clip(((v + 1) * 0.5 * cells).astype(np.int64), 0, cells - 1)
    return face, row, col


@dataclass
class RangeImage:
    """The free space a scan's sensor (at its frame's origin) saw.

    Attributes:
        claimed: (6, cells, cells) per cube-map cell, the range (data units) in front of which
            the cell and its eight neighbours saw nothing; 0 where it claims nothing.
        cells: cells along a face's side.
    """

    claimed: NDArray[np.float64]
    cells: int

    @classmethod
    def of_scan(cls, points: NDArray, cells: int = CUBE_CELLS) -> "RangeImage":
        """The range image of ``points`` (N, 3), in the scan's own frame (sensor at the origin)."""
        pts = np.asarray(points, dtype=np.float64)
        rng = np.linalg.norm(pts, axis=1)
        keep = rng > 0
        nearest = np.full((6, cells, cells), np.inf)
        face, row, col = _cube_cells(pts[keep], cells)
        np.minimum.at(nearest, (face, row, col), rng[keep])
        nearest[np.isinf(nearest)] = 0.0  # empty cells claim nothing
        claimed = np.stack([minimum_filter(f, size=3, mode="constant", cval=0.0) for f in nearest])
        return cls(claimed, cells)

    def violations(self, points: NDArray, margin: float) -> tuple[int, int]:
        """(points in claimed cells, those nearer than the claimed range by more than ``margin``)
        for ``points`` (M, 3) in this scan's frame."""
        pts = np.asarray(points, dtype=np.float64)
        rng = np.linalg.norm(pts, axis=1)
        keep = rng > 0
        face, row, col = _cube_cells(pts[keep], self.cells)
        claimed = self.claimed[face, row, col]
        inside = claimed > 0
        return int(inside.sum()), int(np.sum(rng[keep][inside] < claimed[inside] - margin))


def sensor_is_plausible(points: NDArray, sensor: NDArray) -> bool:
    """Whether ``sensor`` (3,) may be where ``points`` (N, 3) were taken from: within one
    bounding-box diagonal of their box (a georeferenced cloud's frame origin is not)."""
    if len(points) == 0:
        return False
    lo, hi = points.min(axis=0), points.max(axis=0)
    gap = np.linalg.norm(np.maximum(0.0, np.maximum(lo - sensor, sensor - hi)))
    return bool(gap <= np.linalg.norm(hi - lo))


def free_space_conflict(image_a: RangeImage, points_a: NDArray, image_b: RangeImage, points_b: NDArray,
                        T_a_b: NDArray, margin: float) -> tuple[int, int]:
    """Both ways, (points of either scan in the other's claimed cells, those in its free space)
    when ``T_a_b`` (4, 4) maps scan b's frame into scan a's. ``points_*`` are in their own
    frames; ``margin`` in data units."""
    seen_ab, bad_ab = image_a.violations(apply_transform(T_a_b, points_b), margin)
    T_b_a = invert_transform(T_a_b)
    seen_ba, bad_ba = image_b.violations(apply_transform(T_b_a, points_a), margin)
    return seen_ab + seen_ba, bad_ab + bad_ba
