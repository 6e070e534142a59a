"""Procedural rooms for training: walls with doors and windows, furniture, clutter.

After Infinigen Indoors and ProcTHOR, in miniature: a seeded generator lays out a room
(3-7 m by 3-6 m, 2.4-3 m high) with a floor, a ceiling and four walls cut by doors and
windows (recessed, with sills and frames), then places furniture along the walls and in the
middle (tables and desks on legs, chairs with backs, sofas with round arms and cushions,
bookcases with shelves and books, cabinets, beds, lamps, plants) and clutter of many shapes
on the surfaces (boxes, bottles, cups, bowls, balls, cones). Every part is an Open3D primitive
mesh (box, cylinder, sphere, cone, torus), so the room is one triangle mesh in metres with
z up.

A camera path for :func:`yoho.train.scanner.scan_scene` walks a loop through the free middle
of the room at eye height, looking across it, so that consecutive fragments overlap.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from yoho.geometry import make_transform
from yoho.synthetic import look_at
from yoho.train.scanner import open3d


class _Mesh:
    """Accumulates primitive meshes into one (vertices, triangles)."""

    def __init__(self):
        self.vertices: list[NDArray] = []
        self.triangles: list[NDArray] = []
        self.count = 0

    def add(self, mesh, T: NDArray | None = None) -> None:
        v = np.asarray(mesh.vertices, dtype=np.float64)
        if T is not None:
            v = v @ T[:3, :3].T + T[:3, 3]
        self.vertices.append(v)
        self.triangles.append(np.asarray(mesh.triangles, dtype=np.int64) + self.count)
        self.count += len(v)

    def box(self, lo, hi, yaw: float = 0.0, pivot=None) -> None:
        """An axis-aligned box from corner ``lo`` to ``hi`` (metres), turned by ``yaw`` about
        the vertical axis through ``pivot`` (default: its centre)."""
        o3d = open3d()
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        size = np.maximum(hi - lo, 1e-3)
        m = o3d.geometry.TriangleMesh.create_box(*size)
        pivot = (lo + hi) / 2 if pivot is None else np.asarray(pivot, float)
        self.add(m, _yaw_about(yaw, pivot) @ make_transform(np.eye(3), lo))

    def cylinder(self, centre, radius: float, height: float, axis: str = "z", yaw: float = 0.0, pivot=None,
                 resolution: int = 24) -> None:
        """A cylinder centred at ``centre`` along ``axis`` (before ``yaw``)."""
        o3d = open3d()
        m = o3d.geometry.TriangleMesh.create_cylinder(radius, height, resolution=resolution, split=2)
        R = {"z": np.eye(3), "x": _rot_y(np.pi / 2), "y": _rot_x(np.pi / 2)}[axis]
        pivot = np.asarray(centre, float) if pivot is None else np.asarray(pivot, float)
        self.add(m, _yaw_about(yaw, pivot) @ make_transform(R, np.asarray(centre, float)))

    def sphere(self, centre, radius: float, scale=(1.0, 1.0, 1.0)) -> None:
        o3d = open3d()
        m = o3d.geometry.TriangleMesh.create_sphere(radius, resolution=16)
        T = make_transform(np.diag(scale), np.asarray(centre, float))
        self.add(m, T)

    def cone(self, base_centre, radius: float, height: float) -> None:
        o3d = open3d()
        self.add(o3d.geometry.TriangleMesh.create_cone(radius, height, resolution=20),
                 make_transform(np.eye(3), np.asarray(base_centre, float)))

    def torus(self, centre, ring: float, tube: float) -> None:
        o3d = open3d()
        self.add(o3d.geometry.TriangleMesh.create_torus(ring, tube, radial_resolution=24, tubular_resolution=10),
                 make_transform(np.eye(3), np.asarray(centre, float)))

    def arrays(self) -> tuple[NDArray, NDArray]:
        return np.concatenate(self.vertices), np.concatenate(self.triangles)


def _rot_x(a: float) -> NDArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], float)


def _rot_y(a: float) -> NDArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], float)


def _rot_z(a: float) -> NDArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], float)


def _yaw_about(yaw: float, pivot: NDArray) -> NDArray:
    return make_transform(np.eye(3), pivot) @ make_transform(_rot_z(yaw), np.zeros(3)) @ make_transform(np.eye(3), -pivot)


# ----------------------------------------------------------------------------- the shell

def _wall(m: _Mesh, length: float, height: float, openings: list[tuple[float, float, float, float]],
          T: NDArray, thickness: float = 0.1) -> None:
    """A wall along +x from 0 to ``length`` in its own frame, its inner face at y = 0 (the room
    at y > 0, the wall behind), with rectangular ``openings`` (x0, x1, z0, z1) cut through, each
    given a frame and, for windows (z0 > 0), a sill and a pane set back. ``T`` places the wall
    frame in the room."""
    sub = _Mesh()
    xs = sorted({0.0, length, *[o[0] for o in openings], *[o[1] for o in openings]})
    for x0, x1 in zip(xs[:-1], xs[1:]):
        mid = (x0 + x1) / 2
        cuts = sorted((o[2], o[3]) for o in openings if o[0] <= mid <= o[1])
        z = 0.0
        for z0, z1 in cuts + [(height, height)]:
            if z0 > z + 1e-6:
                sub.box([x0, -thickness, z], [x1, 0.0, z0])
            z = max(z, z1)
    back = -thickness
    for x0, x1, z0, z1 in openings:
        w = 0.05
        sub.box([x0 - w, back, z0], [x0, 0.02, z1])  # jambs
        sub.box([x1, back, z0], [x1 + w, 0.02, z1])
        sub.box([x0 - w, back, z1], [x1 + w, 0.02, z1 + w])  # head
        if z0 > 0:  # a window: sill, pane and mullion
            sub.box([x0 - 0.08, back, z0 - 0.03], [x1 + 0.08, 0.12, z0])
            sub.box([x0, back + 0.02, z0], [x1, back + 0.03, z1])
            sub.box([(x0 + x1) / 2 - 0.02, back + 0.02, z0], [(x0 + x1) / 2 + 0.02, back + 0.05, z1])
    v, t = sub.arrays()
    m.vertices.append(v @ T[:3, :3].T + T[:3, 3])
    m.triangles.append(t + m.count)
    m.count += len(v)


def _shell(m: _Mesh, rng: np.random.Generator, X: float, Y: float, H: float) -> None:
    m.box([-0.1, -0.1, -0.1], [X + 0.1, Y + 0.1, 0.0])  # floor
    m.box([-0.1, -0.1, H], [X + 0.1, Y + 0.1, H + 0.1])  # ceiling
    if rng.random() < 0.5:  # a skirting board all round
        for lo, hi in (([0, 0, 0], [X, 0.015, 0.08]), ([0, Y - 0.015, 0], [X, Y, 0.08]),
                       ([0, 0, 0], [0.015, Y, 0.08]), ([X - 0.015, 0, 0], [X, Y, 0.08])):
            m.box(lo, hi)
    # each wall's frame: x along the wall, y into the room (counter-clockwise round the room)
    walls = [(X, make_transform(np.eye(3), np.array([0.0, 0.0, 0.0]))),
             (Y, make_transform(_rot_z(np.pi / 2), np.array([X, 0.0, 0.0]))),
             (X, make_transform(_rot_z(np.pi), np.array([X, Y, 0.0]))),
             (Y, make_transform(_rot_z(-np.pi / 2), np.array([0.0, Y, 0.0])))]
    door_wall = int(rng.integers(4))
    for k, (length, T) in enumerate(walls):
        openings = []
        if k == door_wall:
            x0 = rng.uniform(0.3, length - 1.3)
            openings.append((x0, x0 + rng.uniform(0.8, 1.0), 0.0, rng.uniform(2.0, min(2.2, H - 0.2))))
        for _ in range(int(rng.integers(0, 3))):
            w = rng.uniform(0.6, 1.6)
            x0 = rng.uniform(0.3, max(0.31, length - w - 0.3))
            if all(x0 > o[1] + 0.2 or x0 + w < o[0] - 0.2 for o in openings):
                z0 = rng.uniform(0.7, 1.1)
                openings.append((x0, x0 + w, z0, min(H - 0.25, z0 + rng.uniform(0.8, 1.4))))
        _wall(m, length, H, openings, T)


# ----------------------------------------------------------------------------- furniture

def _table(m, rng, x, y, yaw, top_z, size, round_top=False):
    w, d = size
    if round_top:
        m.cylinder([x, y, top_z - 0.015], w / 2, 0.03)
        m.cylinder([x, y, (top_z - 0.03) / 2], 0.04, top_z - 0.03)
        m.cylinder([x, y, 0.015], 0.25, 0.03)
        return [(x - w / 3, x + w / 3, y - w / 3, y + w / 3, top_z)]
    m.box([x - w / 2, y - d / 2, top_z - 0.03], [x + w / 2, y + d / 2, top_z], yaw, [x, y, 0])
    leg = rng.uniform(0.02, 0.04)
    for sx in (-1, 1):
        for sy in (-1, 1):
            lx, ly = x + sx * (w / 2 - 0.06), y + sy * (d / 2 - 0.06)
            if rng.random() < 0.5:
                m.box([lx - leg, ly - leg, 0], [lx + leg, ly + leg, top_z - 0.03], yaw, [x, y, 0])
            else:
                m.cylinder([lx, ly, (top_z - 0.03) / 2], leg, top_z - 0.03, yaw=yaw, pivot=[x, y, 0])
    if rng.random() < 0.4:  # a stretcher or a drawer block
        m.box([x - w / 2 + 0.06, y - d / 2 + 0.05, top_z - 0.18], [x - w / 2 + 0.5, y + d / 2 - 0.05, top_z - 0.03],
              yaw, [x, y, 0])
    return [(x - w / 3, x + w / 3, y - d / 3, y + d / 3, top_z)] if yaw == 0 else [(x - 0.15, x + 0.15, y - 0.15, y + 0.15, top_z)]


def _chair(m, rng, x, y, yaw):
    s, h = rng.uniform(0.4, 0.5), rng.uniform(0.42, 0.48)
    m.box([x - s / 2, y - s / 2, h - 0.04], [x + s / 2, y + s / 2, h], yaw, [x, y, 0])
    for sx in (-1, 1):
        for sy in (-1, 1):
            m.cylinder([x + sx * (s / 2 - 0.03), y + sy * (s / 2 - 0.03), (h - 0.04) / 2], 0.015, h - 0.04,
                       yaw=yaw, pivot=[x, y, 0])
    back = rng.uniform(0.35, 0.5)
    m.box([x - s / 2, y + s / 2 - 0.03, h], [x + s / 2, y + s / 2, h + back], yaw, [x, y, 0])


def _sofa(m, rng, x, y, yaw, length):
    d, seat = rng.uniform(0.8, 0.95), rng.uniform(0.4, 0.45)
    m.box([x - length / 2, y - d / 2, 0.08], [x + length / 2, y + d / 2, seat - 0.1], yaw, [x, y, 0])
    m.box([x - length / 2, y + d / 2 - 0.2, 0.08], [x + length / 2, y + d / 2, seat + 0.4], yaw, [x, y, 0])
    for sx in (-1, 1):  # round arms
        cx = x + sx * (length / 2 - 0.1)
        m.box([cx - 0.1, y - d / 2, 0.08], [cx + 0.1, y + d / 2, seat + 0.1], yaw, [x, y, 0])
        m.cylinder([cx, y, seat + 0.1], 0.1, d, axis="y", yaw=yaw, pivot=[x, y, 0])
    n = max(1, int(length // 0.7))
    for k in range(n):  # cushions
        cx = x - length / 2 + 0.2 + (k + 0.5) * (length - 0.4) / n
        m.sphere(_turn([cx, y - 0.05, seat], yaw, [x, y, 0]), 1.0, scale=(0.3, 0.3, 0.08))
    for sx in (-1, 1):
        for sy in (-1, 1):
            m.cylinder([x + sx * (length / 2 - 0.08), y + sy * (d / 2 - 0.08), 0.04], 0.025, 0.08, yaw=yaw,
                       pivot=[x, y, 0])


def _bookcase(m, rng, x, y, yaw, width, height, depth=0.32):
    t = 0.02
    piv = [x, y, 0]
    m.box([x - width / 2, y - depth / 2, 0], [x - width / 2 + t, y + depth / 2, height], yaw, piv)
    m.box([x + width / 2 - t, y - depth / 2, 0], [x + width / 2, y + depth / 2, height], yaw, piv)
    m.box([x - width / 2, y + depth / 2 - t, 0], [x + width / 2, y + depth / 2, height], yaw, piv)
    shelves = int(rng.integers(3, 6))
    for k in range(shelves + 1):
        z = k * (height - t) / shelves
        m.box([x - width / 2, y - depth / 2, z], [x + width / 2, y + depth / 2, z + t], yaw, piv)
        if k == shelves:
            break
        bx = x - width / 2 + t
        while bx < x + width / 2 - 0.1:  # books, some leaning
            if rng.random() < 0.25:
                bx += rng.uniform(0.05, 0.2)
                continue
            bw, bh = rng.uniform(0.02, 0.06), rng.uniform(0.15, min(0.3, (height - t) / shelves - 0.03))
            m.box([bx, y - depth / 2 + rng.uniform(0.02, 0.08), z + t], [bx + bw, y + depth / 2 - t, z + t + bh], yaw, piv)
            bx += bw + 0.003


def _cabinet(m, rng, x, y, yaw, width, height, depth):
    piv = [x, y, 0]
    m.box([x - width / 2, y - depth / 2, 0.06], [x + width / 2, y + depth / 2, height], yaw, piv)
    m.box([x - width / 2 + 0.03, y - depth / 2 + 0.03, 0], [x + width / 2 - 0.03, y + depth / 2, 0.06], yaw, piv)
    doors = max(1, int(width // 0.45))
    for k in range(doors):  # door fronts and handles
        x0 = x - width / 2 + k * width / doors
        m.box([x0 + 0.005, y - depth / 2 - 0.018, 0.08], [x0 + width / doors - 0.005, y - depth / 2, height - 0.02], yaw, piv)
        m.cylinder([x0 + width / doors - 0.05, y - depth / 2 - 0.04, height * 0.6], 0.008, 0.12, yaw=yaw, pivot=piv)


def _bed(m, rng, x, y, yaw):
    w, length = rng.choice([0.9, 1.4, 1.6]), 2.0
    piv = [x, y, 0]
    m.box([x - w / 2, y - length / 2, 0.05], [x + w / 2, y + length / 2, 0.3], yaw, piv)
    m.box([x - w / 2 + 0.02, y - length / 2 + 0.02, 0.3], [x + w / 2 - 0.02, y + length / 2 - 0.02, 0.5], yaw, piv)
    m.box([x - w / 2, y + length / 2, 0.0], [x + w / 2, y + length / 2 + 0.06, 1.0], yaw, piv)
    m.sphere(_turn([x, y + length / 2 - 0.3, 0.56], yaw, piv), 1.0, scale=(w / 2 - 0.1, 0.18, 0.07))


def _lamp(m, rng, x, y):
    h = rng.uniform(1.3, 1.7)
    m.cylinder([x, y, 0.015], 0.15, 0.03)
    m.cylinder([x, y, h / 2], 0.015, h)
    m.cone([x, y, h - 0.1], rng.uniform(0.15, 0.22), 0.25)


def _plant(m, rng, x, y, z=0.0):
    pot = rng.uniform(0.1, 0.2)
    m.cylinder([x, y, z + pot], pot * 0.8, 2 * pot)
    m.cylinder([x, y, z + 2 * pot + 0.15], 0.015, 0.3)
    for _ in range(int(rng.integers(3, 7))):
        m.sphere([x + rng.normal(0, 0.1), y + rng.normal(0, 0.1), z + 2 * pot + 0.3 + rng.uniform(0, 0.3)],
                 rng.uniform(0.06, 0.15))


def _clutter(m, rng, region):
    """A few small objects on a surface region (x0, x1, y0, y1, z)."""
    x0, x1, y0, y1, z = region
    for _ in range(int(rng.integers(1, 5))):
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        kind = rng.integers(6)
        if kind == 0:
            s = rng.uniform(0.05, 0.25, 3)
            m.box([x, y, z], [x + s[0], y + s[1], z + s[2]], float(rng.uniform(0, np.pi)))
        elif kind == 1:  # bottle
            r, h = rng.uniform(0.03, 0.05), rng.uniform(0.15, 0.3)
            m.cylinder([x, y, z + h / 2], r, h)
            m.cylinder([x, y, z + h + 0.04], r / 3, 0.08)
        elif kind == 2:  # cup
            m.cylinder([x, y, z + 0.05], 0.04, 0.1)
            m.torus([x + 0.045, y, z + 0.05], 0.025, 0.006)
        elif kind == 3:  # bowl
            m.sphere([x, y, z + 0.06], 1.0, scale=(0.1, 0.1, 0.05))
        elif kind == 4:
            m.sphere([x, y, z + 0.1], rng.uniform(0.05, 0.12))
        else:
            m.cone([x, y, z], rng.uniform(0.04, 0.1), rng.uniform(0.1, 0.3))


def _turn(p, yaw, pivot):
    p, pivot = np.asarray(p, float), np.asarray(pivot, float)
    return _rot_z(yaw) @ (p - pivot) + pivot


def make_room_mesh(seed: int) -> tuple[NDArray, NDArray, dict]:
    """A seeded procedural room: (vertices (V, 3) metres, triangles (T, 3), layout) where the
    layout gives the room's size ``extent`` (X, Y, H; the room spans [0, X] x [0, Y] x [0, H])."""
    rng = np.random.default_rng(seed)
    X, Y, H = rng.uniform(3.0, 7.0), rng.uniform(3.0, 6.0), rng.uniform(2.4, 3.0)
    m = _Mesh()
    _shell(m, rng, X, Y, H)
    surfaces = []
    # along the walls: each wall gets pieces at random positions (skipping overlaps)
    placed: list[tuple[float, float, float, float]] = []

    def free(x0, x1, y0, y1):
        ok = all(x1 < a or x0 > b or y1 < c or y0 > d for a, b, c, d in placed)
        if ok:
            placed.append((x0 - 0.1, x1 + 0.1, y0 - 0.1, y1 + 0.1))
        return ok

    for _ in range(int(rng.integers(4, 9))):
        wall = int(rng.integers(4))
        kind = rng.choice(["bookcase", "cabinet", "sofa", "bed", "desk", "plant", "lamp"])
        w = {"bookcase": rng.uniform(0.6, 1.2), "cabinet": rng.uniform(0.5, 1.6), "sofa": rng.uniform(1.4, 2.2),
             "bed": 2.0, "desk": rng.uniform(1.0, 1.6), "plant": 0.4, "lamp": 0.4}[kind]
        d = {"bookcase": 0.32, "cabinet": rng.uniform(0.4, 0.6), "sofa": 0.9, "bed": 2.1, "desk": 0.7,
             "plant": 0.4, "lamp": 0.4}[kind]
        L = X if wall % 2 == 0 else Y
        if L < w + 0.4:
            continue
        u = rng.uniform(0.2 + w / 2, L - 0.2 - w / 2)
        gap = 0.02 + d / 2
        x, y, yaw = {0: (u, gap, np.pi), 1: (X - gap, u, -np.pi / 2), 2: (u, Y - gap, 0.0), 3: (gap, u, np.pi / 2)}[wall]
        hx, hy = (w / 2, d / 2) if wall % 2 == 0 else (d / 2, w / 2)
        if not free(x - hx, x + hx, y - hy, y + hy):
            continue
        # the pieces' backs face +y in their own frame: turned so the back is on the wall
        if kind == "bookcase":
            _bookcase(m, rng, x, y, yaw, w, rng.uniform(1.2, min(2.2, H - 0.2)))
        elif kind == "cabinet":
            hgt = rng.uniform(0.7, 1.0)
            _cabinet(m, rng, x, y, yaw, w, hgt, d)
            surfaces.append((x - hx * 0.8, x + hx * 0.8, y - hy * 0.8, y + hy * 0.8, hgt))
        elif kind == "sofa":
            _sofa(m, rng, x, y, yaw, w)
        elif kind == "bed":
            _bed(m, rng, x, y, yaw)
        elif kind == "desk":
            surfaces += _table(m, rng, x, y, yaw, 0.74, (w, d))
            if rng.random() < 0.6:  # a monitor
                m.box([x - 0.25, y - 0.02, 0.9], [x + 0.25, y + 0.02, 1.2], yaw)
                m.cylinder([x, y, 0.82], 0.015, 0.16)
            _chair(m, rng, *_turn([x, y - 0.6, 0], yaw, [x, y, 0])[:2], yaw + np.pi)  # its back to the room
        elif kind == "plant":
            _plant(m, rng, x, y)
        else:
            _lamp(m, rng, x, y)
    # the middle: a table with chairs, or a rug-level coffee table, or nothing
    cx, cy = X / 2 + rng.uniform(-0.4, 0.4), Y / 2 + rng.uniform(-0.4, 0.4)
    choice = rng.random()
    if choice < 0.5 and free(cx - 0.8, cx + 0.8, cy - 0.6, cy + 0.6):
        round_top = rng.random() < 0.3
        size = (rng.uniform(0.8, 1.4), rng.uniform(0.7, 0.9))
        surfaces += _table(m, rng, cx, cy, 0.0, rng.uniform(0.72, 0.76), size, round_top)
        for k in range(int(rng.integers(2, 5))):
            a = k * np.pi / 2 + rng.uniform(-0.2, 0.2)
            _chair(m, rng, cx + 0.75 * np.sin(a), cy - 0.75 * np.cos(a), a + np.pi)
    elif choice < 0.8 and free(cx - 0.5, cx + 0.5, cy - 0.3, cy + 0.3):
        surfaces += _table(m, rng, cx, cy, 0.0, 0.42, (rng.uniform(0.8, 1.1), 0.5))
    for region in surfaces:
        _clutter(m, rng, region)
    for _ in range(int(rng.integers(2, 6))):  # things on the floor
        x, y = rng.uniform(0.3, X - 0.3), rng.uniform(0.3, Y - 0.3)
        if free(x - 0.15, x + 0.15, y - 0.15, y + 0.15):
            _clutter(m, rng, (x - 0.05, x + 0.05, y - 0.05, y + 0.05, 0.0))
    v, t = m.arrays()
    return v, t, {"extent": [float(X), float(Y), float(H)], "seed": seed}


def room_path(layout: dict, n: int, rng: np.random.Generator) -> list[NDArray]:
    """``n`` start poses (camera-to-world) along a loop through the room's middle at eye
    height, each looking across the room (yaw turning with the loop, a little pitch down)."""
    X, Y, H = layout["extent"]
    a0 = rng.uniform(0, 2 * np.pi)
    rx, ry = 0.25 * X, 0.25 * Y
    out = []
    for k in range(n):
        a = a0 + 2 * np.pi * k / n + rng.normal(0, 0.05)
        eye = np.array([X / 2 + rx * np.cos(a), Y / 2 + ry * np.sin(a), rng.uniform(1.2, min(1.8, H - 0.4))])
        look = a + np.pi + rng.uniform(-0.9, 0.9)  # across the room, off the centre
        target = eye + np.array([np.cos(look), np.sin(look), rng.uniform(-0.6, -0.1)])
        out.append(look_at(eye, target))
    return out
