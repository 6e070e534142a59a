"""A virtual handheld depth camera: new 3DMatch-style fragments of any triangle mesh.

The scanner raycasts a mesh (Open3D's ``RaycastingScene``) along a handheld trajectory, adds
the noise of a structured-light sensor (Kinect v1 class), fuses windows of consecutive frames
into fragments by TSDF integration (:func:`fuse`), as 3DMatch made its own, and writes them in the 3DMatch layout with their world poses and the pairs' ground truth,
so that :func:`yoho.train.sources.threedmatch_pairs` reads them like the real scenes.

Sensor model (:class:`Sensor`), per pixel of a ``width`` x ``height`` pinhole image:

* axial noise sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2 m (Nguyen, Izadi, Lovell 2012);
* lateral noise of ``lateral_px`` pixels, as a shift of the ray;
* disparity quantisation: the disparity f b / z (f at 640 px, b = 7.5 cm) is rounded to
  1/8 pixel, so depth steps grow as z^2;
* holes: at grazing incidence (none below ``grazing_start_deg``, all beyond
  ``grazing_end_deg``, linear between), on depth edges (a neighbour more than
  ``edge_jump`` of the depth nearer or farther, dilated by one pixel), and random dropout;
* the range limits ``min_depth`` .. ``max_depth``;
* the sensor's fixed error pattern: per window of frames, a field of Gaussian values on a grid
  of ``pattern_cells`` cells across the image (bilinearly interpolated) times
  ``pattern_noise`` x the axial sigma(z), added to every frame of the window. A structured-light
  sensor's error follows its projected pattern, which moves with the camera: the 50 frames of a
  fragment share it, and fusing them does not average it away as it does independent noise.

The fusion (:func:`fuse`) uses poses that drift from the true ones by a random walk of
``Handheld.fusion_error_deg`` / ``fusion_error_m`` per frame, as a real reconstruction's camera
poses do; the fragment's recorded pose stays the true pose of its first camera.

Everything random takes a seed; the same seed gives the same fragments bit for bit.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from yoho.errors import InputError
from yoho.geometry import apply_transform, invert_transform, make_transform
from yoho.pointops import voxel_downsample

FRAGMENT_VOXEL = 0.025  # metres: the Predator grid of the real fragments
FOCAL_FULL_PX = 585.0  # the 3DMatch cameras' focal length at 640 x 480
# The 3DMatch fusion volume (512 voxels of 6 mm a side) in front of the first camera, metres in
# its frame: the real fragments' points span exactly x, y in [-1.5, 1.5], z in [0.5, 3.5].
FRAGMENT_BOX = ((-1.5, -1.5, 0.5), (1.5, 1.5, 3.5))
BASELINE_M = 0.075


def open3d():
    """Open3D, or a one-line error naming the extra that brings it."""
    try:
        import open3d as o3d
    except ImportError as exc:
        raise InputError("making scanned scenes needs Open3D (pip install 'yoho[baselines]')") from exc
    return o3d


@dataclass(frozen=True)
class Sensor:
    """The virtual depth camera (see the module docstring for the noise)."""

    # a quarter of the Kinect's 640 x 480 pixels a side (as the RGB-D fusion of
    # yoho.train.sources.rgbd_fragments samples them): 1.7 cm a pixel at 2.5 m, finer than the
    # fragments' 2.5 cm grid, which the window's 50 frames fill
    width: int = 160
    height: int = 120
    fx: float = FOCAL_FULL_PX / 4
    fy: float = FOCAL_FULL_PX / 4
    min_depth: float = 0.4
    max_depth: float = 4.0
    lateral_px: float = 0.4
    quantisation_px: float = 1.0 / 8.0  # of disparity, at the full 640-pixel focal length
    grazing_start_deg: float = 65.0
    grazing_end_deg: float = 84.0
    edge_jump: float = 0.04  # a fraction of the depth
    dropout: float = 0.01
    # 2.5 sigma on a grid of 2 pixels, with the fusion drift of Handheld: the re-scans' surface
    # variation quartiles 0.009 / 0.033 / 0.103 against the real fragments' 0.011 / 0.034 / 0.093
    # (mit_lab; without them 0.004 / 0.013 / 0.041)
    pattern_noise: float = 2.5
    pattern_cells: int = 80

    @property
    def cx(self) -> float:
        return self.width / 2.0

    @property
    def cy(self) -> float:
        return self.height / 2.0


@dataclass(frozen=True)
class Handheld:
    """How a fragment's window of frames moves (a person sweeping a camera).

    Per window: a sweep of ``sweep_deg`` (uniform in the range) about the camera's up axis, a
    drift of ``drift_m`` along a random direction in the image plane, and jitter of
    ``jitter_deg`` / ``jitter_m`` per frame, accumulated as a random walk. The poses the
    window is fused with drift from the true ones by a random walk of ``fusion_error_deg`` /
    ``fusion_error_m`` per frame (:func:`fusion_poses`)."""

    frames: int = 50
    sweep_deg: tuple[float, float] = (5.0, 40.0)
    drift_m: tuple[float, float] = (0.05, 0.4)
    jitter_deg: float = 0.25
    jitter_m: float = 0.003
    fusion_error_deg: float = 0.05
    fusion_error_m: float = 0.001


@dataclass
class ScanResult:
    """Fragments of one scanned scene: points in each fragment's own frame (its first camera),
    the camera-to-world pose of that frame, and the pairs that overlap."""

    fragments: list[NDArray[np.float64]]
    T_world_fragment: list[NDArray[np.float64]]
    pairs: list[tuple[int, int, float]] = field(default_factory=list)  # (i, j, overlap of j on i)


def raycasting_scene(vertices: NDArray, triangles: NDArray):
    """An Open3D raycasting scene of a mesh ((V, 3) metres, (T, 3) indices)."""
    o3d = open3d()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(triangles, np.uint32)))
    return scene


def _rays_camera(sensor: Sensor, rng: np.random.Generator) -> NDArray[np.float32]:
    """(H*W, 3) ray directions in the camera frame (z = 1), each pixel shifted by lateral noise."""
    v, u = np.mgrid[0:sensor.height, 0:sensor.width].astype(np.float64) + 0.5
    u = u.ravel() + rng.normal(0.0, sensor.lateral_px, u.size)
    v = v.ravel() + rng.normal(0.0, sensor.lateral_px, v.size)
    return np.stack([(u - sensor.cx) / sensor.fx, (v - sensor.cy) / sensor.fy, np.ones(u.size)], axis=1)


def render_depth(scene, T_world_camera: NDArray, sensor: Sensor, rng: np.random.Generator,
                 pattern: NDArray | None = None) -> NDArray[np.float32]:
    """One noisy depth image (H, W) in metres, 0 where the sensor has no return; ``pattern``
    (H, W): the window's fixed error, in units of the axial sigma (:func:`error_pattern`)."""
    o3d = open3d()
    dirs_cam = _rays_camera(sensor, rng)
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    dirs = dirs_cam @ R.T
    rays = np.concatenate([np.broadcast_to(t, dirs.shape), dirs], axis=1).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t_hit = hit["t_hit"].numpy().astype(np.float64)  # along dirs, whose z (camera) is 1: the depth
    normals = hit["primitive_normals"].numpy().astype(np.float64)
    z = np.where(np.isfinite(t_hit), t_hit, 0.0)
    # grazing incidence
    unit = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    cos = np.abs(np.sum(unit * normals, axis=1))
    angle = np.rad2deg(np.arccos(np.clip(cos, 0.0, 1.0)))
    p_hole = np.clip((angle - sensor.grazing_start_deg) / (sensor.grazing_end_deg - sensor.grazing_start_deg), 0, 1)
    keep = (z > 0) & (rng.random(z.size) >= p_hole) & (rng.random(z.size) >= sensor.dropout)
    # axial noise, then disparity quantisation
    sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
    z = z + rng.normal(size=z.size) * sigma
    if pattern is not None:
        z = z + pattern.ravel() * sigma
    scale = FOCAL_FULL_PX * BASELINE_M
    with np.errstate(divide="ignore"):
        disparity = np.where(z > 0, scale / np.maximum(z, 1e-6), 0.0)
    q = sensor.quantisation_px
    disparity = np.round(disparity / q) * q
    with np.errstate(divide="ignore"):
        z = np.where(disparity > 0, scale / np.maximum(disparity, 1e-9), 0.0)
    keep &= (z >= sensor.min_depth) & (z <= sensor.max_depth)
    depth = np.where(keep, z, 0.0).reshape(sensor.height, sensor.width)
    # holes on depth edges: a neighbour far nearer or farther, dilated by one pixel
    raw = np.where(np.isfinite(t_hit), t_hit, 0.0).reshape(sensor.height, sensor.width)
    pad = np.pad(raw, 1, mode="edge")
    jump = np.zeros_like(raw, dtype=bool)
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        jump |= np.abs(pad[dy:dy + raw.shape[0], dx:dx + raw.shape[1]] - raw) > sensor.edge_jump * np.maximum(raw, 0.1)
    pad = np.pad(jump, 1)
    edge = np.zeros_like(jump)
    for dy in range(3):
        for dx in range(3):
            edge |= pad[dy:dy + jump.shape[0], dx:dx + jump.shape[1]]
    depth[edge] = 0.0
    return depth.astype(np.float32)


def error_pattern(sensor: Sensor, rng: np.random.Generator) -> NDArray[np.float64] | None:
    """(H, W) a window's fixed error in units of the axial sigma: ``sensor.pattern_noise`` x
    Gaussian values at the nodes of a grid of ``sensor.pattern_cells`` cells across the image,
    bilinearly interpolated between them; None without pattern noise (no draw)."""
    if sensor.pattern_noise <= 0:
        return None
    cells = max(1, sensor.pattern_cells)
    rows = max(1, int(np.ceil(cells * sensor.height / sensor.width)))
    nodes = rng.normal(size=(rows + 1, cells + 1))
    y = (np.arange(sensor.height) + 0.5) / sensor.height * rows
    x = (np.arange(sensor.width) + 0.5) / sensor.width * cells
    y0, x0 = np.minimum(y.astype(int), rows - 1), np.minimum(x.astype(int), cells - 1)
    fy, fx = (y - y0)[:, None], (x - x0)[None, :]
    return sensor.pattern_noise * ((1 - fy) * (1 - fx) * nodes[y0][:, x0] + (1 - fy) * fx * nodes[y0][:, x0 + 1]
                                   + fy * (1 - fx) * nodes[y0 + 1][:, x0] + fy * fx * nodes[y0 + 1][:, x0 + 1])


def fusion_poses(poses: list[NDArray], motion: Handheld, rng: np.random.Generator) -> list[NDArray]:
    """The poses a window is fused with: the true camera-to-world ``poses``, each after the
    first moved by a random walk of ``motion.fusion_error_deg`` / ``fusion_error_m`` per frame
    (in the first camera's frame), as the estimated poses of a real reconstruction drift."""
    if motion.fusion_error_deg <= 0 and motion.fusion_error_m <= 0:
        return list(poses)
    n = len(poses)
    rot = np.cumsum(rng.normal(0, np.deg2rad(motion.fusion_error_deg), (n, 3)), axis=0)
    pos = np.cumsum(rng.normal(0, motion.fusion_error_m, (n, 3)), axis=0)
    rot -= rot[0]
    pos -= pos[0]
    first = poses[0]
    return [first @ make_transform(Rotation.from_rotvec(rot[k]).as_matrix(), pos[k]) @ invert_transform(first) @ T
            for k, T in enumerate(poses)]


def window_poses(T_world_start: NDArray, motion: Handheld, rng: np.random.Generator) -> list[NDArray]:
    """Camera-to-world poses of one window of ``motion.frames`` frames, the first at
    ``T_world_start`` (camera convention: +z forward, +y down, so the up axis is -y)."""
    n = motion.frames
    sweep = np.deg2rad(rng.uniform(*motion.sweep_deg)) * rng.choice([-1.0, 1.0])
    drift_dir = np.array([*rng.normal(size=2), 0.0])
    drift_dir[1] *= 0.3  # mostly sideways
    drift = rng.uniform(*motion.drift_m) * drift_dir / max(np.linalg.norm(drift_dir), 1e-9)
    rot_walk = np.cumsum(rng.normal(0, np.deg2rad(motion.jitter_deg), (n, 3)), axis=0)
    pos_walk = np.cumsum(rng.normal(0, motion.jitter_m, (n, 3)), axis=0)
    rot_walk -= rot_walk[0]
    pos_walk -= pos_walk[0]
    out = []
    for k in range(n):
        s = k / max(1, n - 1)
        R_local = Rotation.from_rotvec(np.array([0.0, -sweep * s, 0.0]) + rot_walk[k]).as_matrix()
        T_start_k = make_transform(R_local, drift * s + pos_walk[k])
        out.append(T_world_start @ T_start_k)
    return out


def fuse(depths: list[NDArray], poses: list[NDArray], sensor: Sensor, voxel: float = 0.01, trunc: float = 0.04,
         min_weight: int = 3) -> NDArray[np.float64]:
    """TSDF-fuse depth images (H, W metres, 0 = no return) taken at camera-to-world ``poses``;
    the surface points (N, 3) in the frame of the first camera, on the fragments' 2.5 cm grid.

    Each return updates the voxels (edge ``voxel``) along its ray within ``trunc`` of the
    measured depth with the truncated signed distance (positive towards the camera); voxels with
    at least ``min_weight`` updates keep the mean. The surface is where the mean changes sign
    between two neighbouring voxels, linearly interpolated; those points are averaged on the
    2.5 cm grid, as Predator's files are. (Open3D's ``ScalableTSDFVolume`` extracts no surface
    in the 0.20 wheel here, even for a flat wall, and its uniform volume is about ten times
    slower.)"""
    first = invert_transform(poses[0])
    v, u = np.mgrid[0:sensor.height, 0:sensor.width].astype(np.float64) + 0.5
    steps = np.arange(-trunc, trunc + 1e-9, voxel)  # along the ray, towards the camera (+)
    keys, sdf = [], []
    for depth, pose in zip(depths, poses):
        z = np.asarray(depth, np.float64).ravel()
        ok = z > 0
        if not ok.any():
            continue
        cam = np.stack([(u.ravel()[ok] - sensor.cx) / sensor.fx * z[ok], (v.ravel()[ok] - sensor.cy) / sensor.fy * z[ok],
                        z[ok]], axis=1)
        T = first @ pose
        pts = apply_transform(T, cam)
        ray = T[:3, 3] - pts
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        samples = pts[:, None, :] + ray[:, None, :] * steps[None, :, None]  # (P, S, 3)
        keys.append(np.floor(samples.reshape(-1, 3) / voxel).astype(np.int64))
        sdf.append(np.broadcast_to(steps / trunc, (len(pts), len(steps))).reshape(-1))
    if not keys:
        return np.zeros((0, 3))
    cells = np.concatenate(keys)
    sdf = np.concatenate(sdf)
    base = cells.min(axis=0) - 1
    cells -= base
    span = cells.max(axis=0) + 2

    def pack(c):
        return (c[:, 0] * span[1] + c[:, 1]) * span[2] + c[:, 2]

    uniq, inverse = np.unique(pack(cells), return_inverse=True)
    weight = np.bincount(inverse)
    mean = np.bincount(inverse, weights=sdf) / weight
    good = weight >= min_weight
    uniq, mean = uniq[good], mean[good]
    coords = np.stack([uniq // (span[1] * span[2]), (uniq // span[2]) % span[1], uniq % span[2]], axis=1)
    surface = []
    for axis in range(3):
        step = np.zeros(3, np.int64)
        step[axis] = 1
        nkey = pack(coords + step)
        at = np.searchsorted(uniq, nkey)
        at = np.minimum(at, len(uniq) - 1)
        found = uniq[at] == nkey
        a, b = mean[found], mean[at[found]]
        cross = np.sign(a) * np.sign(b) < 0
        frac = a[cross] / (a[cross] - b[cross])
        centre = (coords[found][cross] + 0.5 + base) * voxel
        surface.append(centre + frac[:, None] * step * voxel)
    pts = np.concatenate(surface)
    return voxel_downsample(pts, FRAGMENT_VOXEL) if len(pts) else pts.reshape(0, 3)


def overlap(source: NDArray, target: NDArray, T_target_source: NDArray, distance: float = 0.0375,
            sample: int = 3000) -> float:
    """Fraction of (up to ``sample``, evenly strided) source points within ``distance`` of the
    target under the transform: the overlap measure of the 3DMatch tools."""
    if len(source) == 0 or len(target) == 0:
        return 0.0
    pts = source[:: max(1, len(source) // sample)]
    d, _ = cKDTree(target).query(apply_transform(T_target_source, pts))
    return float(np.mean(d < distance))


INFO_POINTS = 5000  # the most overlap points an information block is built from (3DMatch's gt.info: 5000)


def pair_information(source: NDArray, target: NDArray, T_target_source: NDArray, distance: float = 0.0375,
                     points: int = INFO_POINTS) -> NDArray[np.float64]:
    """The pair's gt.info block (6, 6): :func:`yoho.metrics.information_matrix` of the target
    points (N, 3) that the source covers within ``distance`` metres under the transform (up
    to ``points`` of them, evenly strided), in the target's frame. A block of zeros where the
    two do not overlap (no pair of the benchmark has one)."""
    from yoho.metrics import information_matrix

    if len(source) == 0 or len(target) == 0:
        return np.zeros((6, 6))
    d, _ = cKDTree(apply_transform(T_target_source, source)).query(target)
    near = target[d < distance]
    return information_matrix(near[:: max(1, -(-len(near) // points))])


def scan_scene(scene, starts: list[NDArray], seed: int, sensor: Sensor = Sensor(), motion: Handheld = Handheld(),
               min_points: int = 2000, min_overlap: float = 0.1) -> ScanResult:
    """Fragments of a raycasting ``scene``, one window from each start pose (camera-to-world),
    cropped to :data:`FRAGMENT_BOX` as 3DMatch's were, and the pairs (i < j) whose overlap (of
    j on i, :func:`overlap`) reaches ``min_overlap``.
    Fragments with fewer than ``min_points`` points on the 2.5 cm grid are dropped."""
    rng = np.random.default_rng(seed)
    frags, poses = [], []
    for start in starts:
        cams = window_poses(start, motion, rng)
        pattern = error_pattern(sensor, rng)
        depths = [render_depth(scene, T, sensor, rng, pattern) for T in cams]
        pts = fuse(depths, fusion_poses(cams, motion, rng), sensor)
        lo, hi = np.asarray(FRAGMENT_BOX[0]), np.asarray(FRAGMENT_BOX[1])
        pts = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
        if len(pts) >= min_points:
            frags.append(pts)
            poses.append(cams[0])
    pairs = []
    for i in range(len(frags)):
        for j in range(i + 1, len(frags)):
            T_i_j = invert_transform(poses[i]) @ poses[j]
            ov = overlap(frags[j], frags[i], T_i_j)
            if ov >= min_overlap:
                pairs.append((i, j, ov))
    return ScanResult(frags, poses, pairs)


def _write_log(path: Path, rows: list[tuple[int, int, int, NDArray]]) -> None:
    with open(path, "w") as fh:
        for i, j, n, T in rows:
            fh.write(f"{i}\t {j}\t {n}\n")
            for row in T:
                fh.write(" ".join(f"{v:.10e}" for v in row) + "\n")


def write_layout(root: Path, scene_name: str, result: ScanResult, meta: dict,
                 lo_match: tuple[float, float] = (0.1, 0.3)) -> dict:
    """Write a scanned scene in the 3DMatch layout under ``root``: fragments (npz + info.txt
    with the world pose), 3DMatch pairs (overlap > 0.3) and 3DLoMatch pairs (``lo_match``),
    each with its gt.info (:func:`write_information`), and ``scene.json`` with ``meta`` (what
    was scanned, the seed, the settings). Returns the counts."""
    frag_dir = root / "fragments" / scene_name
    frag_dir.mkdir(parents=True, exist_ok=True)
    for k, (pts, pose) in enumerate(zip(result.fragments, result.T_world_fragment)):
        np.savez(frag_dir / f"cloud_bin_{k}.npz", points=pts.astype(np.float32))
        with open(frag_dir / f"cloud_bin_{k}.info.txt", "w") as fh:
            fh.write(f"{scene_name} seq-00 {k} {k}\n")
            for row in pose:
                fh.write(" ".join(f"{v:.10e}" for v in row) + "\n")
    n = len(result.fragments)
    groups = {"3DMatch": [(i, j, ov) for i, j, ov in result.pairs if ov > lo_match[1]],
              "3DLoMatch": [(i, j, ov) for i, j, ov in result.pairs if lo_match[0] <= ov <= lo_match[1]]}
    for bench, rows in groups.items():
        d = root / "benchmarks" / bench / scene_name
        d.mkdir(parents=True, exist_ok=True)
        _write_log(d / "gt.log", [(i, j, n, invert_transform(result.T_world_fragment[i]) @ result.T_world_fragment[j])
                                  for i, j, _ in rows])
        (d / "gt_overlap.log").write_text("".join(f"{i},{j},{ov:.4f}\n" for i, j, ov in rows))
        (d / "gt.info").unlink(missing_ok=True)  # a scene made again over an old one: its blocks are stale
    write_information(root, scene_name)  # from the stored (float32) fragments, as a later back-fill reads them
    counts = {"fragments": n, **{f"{b}_pairs": len(r) for b, r in groups.items()}}
    (frag_dir / "scene.json").write_text(json.dumps({**meta, **counts}, indent=1, default=str) + "\n")
    return counts


def write_information(root: Path, scene_name: str) -> int:
    """Write the gt.info beside each gt.log of a scene written by :func:`write_layout` that has
    none (:func:`pair_information` of every pair, from the stored fragments; 3DMatch's RR test
    needs it). Returns how many files it wrote (0: all there)."""
    from yoho.io.logs import LogRecord, read_log, write_info

    todo = [d for d in (Path(root) / "benchmarks" / b / scene_name for b in ("3DMatch", "3DLoMatch"))
            if (d / "gt.log").exists() and not (d / "gt.info").exists()]
    fragments = []
    if todo:
        frag_dir = Path(root) / "fragments" / scene_name
        count = len(list(frag_dir.glob("cloud_bin_*.npz")))
        for k in range(count):
            with np.load(frag_dir / f"cloud_bin_{k}.npz") as f:
                fragments.append(f["points"].astype(np.float64))
    for d in todo:
        records = [LogRecord(r.i, r.j, r.n_fragments, pair_information(fragments[r.j], fragments[r.i], r.matrix))
                   for r in read_log(d / "gt.log")]
        tmp = d / "gt.info.tmp"
        write_info(tmp, records)
        tmp.replace(d / "gt.info")  # a stopped make leaves no half-written file
    return len(todo)


def settings(sensor: Sensor, motion: Handheld) -> dict:
    """The scanner's settings as JSON-ready values (recorded with every scanned scene)."""
    return {"sensor": asdict(sensor), "motion": asdict(motion), "box": FRAGMENT_BOX}
