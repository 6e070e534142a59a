"""A procedural indoor scene and a virtual depth camera, for the demo and the tests.

The room is an inverted box with furniture-like boxes (yawed) and vertical cylinders. A
pinhole depth camera casts one ray per pixel analytically against every primitive, keeps the
nearest hit, and adds Kinect-like depth noise sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2 metres.
Fragments are returned in the camera frame, voxel-downsampled, like 3DMatch fragments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from yoho.geometry import invert_transform, make_transform
from yoho.pointops import voxel_downsample


@dataclass(frozen=True)
class Box:
    centre: NDArray  # (3,) metres
    half_size: NDArray  # (3,)
    yaw: float = 0.0  # radians about +z
    inside: bool = False  # True for the room shell (rays hit it from inside)


@dataclass(frozen=True)
class Cylinder:
    centre_xy: NDArray  # (2,)
    radius: float
    z_min: float
    z_max: float


def make_room(seed: int = 0) -> list[Box | Cylinder]:
    """A 5 x 4 x 2.6 m room with random furniture (boxes, a table, cylinders), seeded."""
    rng = np.random.default_rng(seed)
    prims: list[Box | Cylinder] = [Box(np.array([0.0, 0.0, 1.3]), np.array([2.5, 2.0, 1.3]), inside=True)]
    # Cabinets and boxes along the walls and on the floor.
    for _ in range(7):
        hs = rng.uniform([0.15, 0.15, 0.15], [0.6, 0.4, 0.8])
        xy = rng.uniform([-2.0, -1.6], [2.0, 1.6])
        prims.append(Box(np.array([xy[0], xy[1], hs[2]]), hs, yaw=float(rng.uniform(0, np.pi))))
    # A table: top and four legs.
    tx, ty, yaw = *rng.uniform([-1.0, -0.8], [1.0, 0.8]), float(rng.uniform(0, np.pi))
    prims.append(Box(np.array([tx, ty, 0.74]), np.array([0.6, 0.4, 0.02]), yaw=yaw))
    c, s = np.cos(yaw), np.sin(yaw)
    for sx in (-0.55, 0.55):
        for sy in (-0.35, 0.35):
            lx, ly = tx + c * sx - s * sy, ty + s * sx + c * sy
            prims.append(Box(np.array([lx, ly, 0.36]), np.array([0.025, 0.025, 0.36]), yaw=yaw))
    # Shelves on a wall.
    for k in range(3):
        prims.append(Box(np.array([-2.35, 0.8, 0.6 + 0.5 * k]), np.array([0.15, 0.5, 0.015])))
    for _ in range(4):
        xy = rng.uniform([-2.1, -1.7], [2.1, 1.7])
        prims.append(Cylinder(xy, float(rng.uniform(0.05, 0.25)), 0.0, float(rng.uniform(0.3, 1.6))))
    return prims


def _ray_box(origin: NDArray, dirs: NDArray, box: Box) -> NDArray:
    c, s = np.cos(-box.yaw), np.sin(-box.yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> box frame
    o = rot @ (origin - box.centre)
    d = dirs @ rot.T
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (-box.half_size - o) * inv
        t2 = (box.half_size - o) * inv
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = t_far >= np.maximum(t_near, 0.0)
    t = np.where(box.inside, t_far, np.where(t_near > 1e-6, t_near, np.inf))
    return np.where(hit, t, np.inf)


def _ray_cylinder(origin: NDArray, dirs: NDArray, cyl: Cylinder) -> NDArray:
    ox, oy = origin[0] - cyl.centre_xy[0], origin[1] - cyl.centre_xy[1]
    dx, dy, dz = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    a = dx * dx + dy * dy
    b = 2 * (ox * dx + oy * dy)
    cc = ox * ox + oy * oy - cyl.radius ** 2
    disc = b * b - 4 * a * cc
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / (2 * a)
    z_side = origin[2] + t_side * dz
    t_side = np.where((disc >= 0) & (t_side > 1e-6) & (z_side >= cyl.z_min) & (z_side <= cyl.z_max),
                      t_side, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_cap = (cyl.z_max - origin[2]) / dz
    px, py = ox + t_cap * dx, oy + t_cap * dy
    t_cap = np.where((t_cap > 1e-6) & (px * px + py * py <= cyl.radius ** 2), t_cap, np.inf)
    return np.minimum(t_side, t_cap)


def look_at(eye: NDArray, target: NDArray) -> NDArray[np.float64]:
    """Camera-to-world pose (4x4) of a camera at ``eye`` looking at ``target``.

    Camera axes follow the usual depth-camera convention: +z forward, +x right, +y down.
    """
    eye = np.asarray(eye, dtype=np.float64)
    fwd = np.asarray(target, dtype=np.float64) - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    return make_transform(np.stack([right, down, fwd], axis=1), eye)


def render_depth_scan(prims: list[Box | Cylinder], T_world_camera: NDArray, seed: int,
                      width: int = 160, height: int = 120, fov_deg: float = 62.0,
                      max_depth: float = 4.5) -> NDArray[np.float64]:
    """Cast one ray per pixel and return the noisy hit points (N, 3) in the camera frame."""
    rng = np.random.default_rng(seed)
    f = 0.5 * width / np.tan(np.deg2rad(fov_deg) / 2)
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays_cam = np.stack([(u.ravel() - width / 2) / f, (v.ravel() - height / 2) / f,
                         np.ones(u.size)], axis=1)  # z = 1: t is the depth
    rot, origin = T_world_camera[:3, :3], T_world_camera[:3, 3]
    rays_world = rays_cam @ rot.T
    depth = np.full(len(rays_cam), np.inf)
    for prim in prims:
        hit = _ray_box(origin, rays_world, prim) if isinstance(prim, Box) else _ray_cylinder(
            origin, rays_world, prim)
        depth = np.minimum(depth, hit)
    keep = np.isfinite(depth) & (depth < max_depth) & (depth > 0.3)
    z = depth[keep]
    z = z + rng.normal(size=z.shape) * (0.0012 + 0.0019 * (z - 0.4) ** 2)
    return rays_cam[keep] * z[:, None]


@dataclass(frozen=True)
class ExamplePair:
    """A synthetic registration problem: x_target = T_target_source @ x_source."""

    source: NDArray[np.float64]
    target: NDArray[np.float64]
    T_target_source: NDArray[np.float64]


def example_pair(seed: int = 0, voxel_size: float = 0.025, yaw_step_deg: float = 35.0) -> ExamplePair:
    """Two voxel-downsampled scans of the procedural room from nearby poses, with the GT."""
    rng = np.random.default_rng(seed)
    prims = make_room(seed)
    eye = np.array([*rng.uniform([-0.5, -0.4], [0.5, 0.4]), 1.5])
    yaw0 = rng.uniform(0, 2 * np.pi)
    poses = []
    for k, yaw in enumerate((yaw0, yaw0 + np.deg2rad(yaw_step_deg))):
        e = eye + np.array([0.15 * k, -0.1 * k, 0.05 * k])
        poses.append(look_at(e, e + np.array([np.cos(yaw), np.sin(yaw), -0.45])))
    scans = [voxel_downsample(render_depth_scan(prims, pose, seed=seed * 10 + k, width=240, height=180),
                              voxel_size) for k, pose in enumerate(poses)]
    T_target_source = invert_transform(poses[1]) @ poses[0]
    return ExamplePair(source=scans[0], target=scans[1], T_target_source=T_target_source)
