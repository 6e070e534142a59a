"""Options and helpers every command shares: argument types, the common option groups, the
pre-flight check of outputs and extras, cloud loading and the viewer."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from yoho.errors import InputError


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (counts: iterations, keypoints, workers, pairs, epochs)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got '{text}'") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (voxel sizes in metres, epochs)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got '{text}'") from None
    if not np.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def voxel_size_arg(text: str) -> float | str:
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        import argparse

        raise argparse.ArgumentTypeError(f"expected a length or 'auto', got '{text}'") from None


def add_voxel_option(p) -> None:
    p.add_argument("--voxel-size", type=voxel_size_arg, default=0.025,
                   help="keypoint grid in the data's units (default 0.025, i.e. 2.5 cm for metres); "
                        "'auto' derives it from the clouds' extent and point spacing (an explicit "
                        "value always wins)")


def add_parallel_options(p) -> None:
    p.add_argument("--workers", type=positive_int, default=1,
                   help="local worker processes for features and registrations (default 1); the "
                        "result equals the sequential one")
    p.add_argument("--scheduler", default=None,
                   help="address of a Dask distributed scheduler (tcp://host:8786) to run on instead "
                        "(the distributed extra)")


def add_refine_option(p, default: str) -> None:
    """The one ``--refine`` option of register, merge and benchmark."""
    from yoho.icp import REFINE_CHOICES

    p.add_argument("--refine", default=default, choices=REFINE_CHOICES,
                   help="final alignment: icp = robust coarse-to-fine point-to-plane ICP on the "
                        f"voxelised clouds, from the RANSAC estimate; none = the RANSAC estimate "
                        f"(default {default})")


METHODS_HELP = ("yoho-o: one correspondence per hypothesis; yoho-c: triplets sharing a coarse rotation; "
                "yoho-ransac: yoho descriptors with classic 3-point RANSAC; the peers fpfh-ransac (Open3D "
                "FPFH + RANSAC, the baselines extra) and kiss-matcher (the kiss extra), which register at twice "
                "--voxel-size (their 3DMatch recipe) and have no calibrated confidence; merge takes the yoho "
                "methods only")
"""The one description of the method table (:data:`yoho.methods.BUILTIN_METHODS`) in every command."""


def add_method_options(p) -> None:
    from yoho.methods import available_methods

    p.add_argument("--method", default="yoho-o", choices=available_methods(),
                   help=METHODS_HELP + " (default yoho-o)")
    p.add_argument("--iters", type=positive_int, default=None,
                   help="RANSAC iterations (default: the method's own, 1000 for yoho methods, 50000 for "
                        "fpfh-ransac; kiss-matcher has none)")
    p.add_argument("--seed", type=int, default=0, help="seed for keypoints and RANSAC (default 0)")
    p.add_argument("--weights", default=None, help="weights .npz (default: the shipped ones)")


def add_second_weights_option(p) -> None:
    """The ``--second-weights`` option of register and benchmark (the merge has not measured it)."""
    p.add_argument("--second-weights", default=None, metavar="NPZ",
                   help="a second network's weights .npz, or 'shipped' for the shipped two-scale one (yoho-o, "
                        "mutual matching): it describes the same keypoints and RANSAC gets both networks' "
                        "matches, at about 2.7 times the feature time (3.8 s a fragment against 1.4 s)")


def add_matching_option(p) -> None:
    """The one ``--matching`` option of register and benchmark (merge keeps mutual: its joins
    were measured with it)."""
    from yoho.matching import MATCHINGS

    p.add_argument("--matching", default="mutual", choices=MATCHINGS,
                   help="putative correspondences of the yoho methods: mutual = keypoints that are each "
                        "other's nearest descriptor (default); union = every keypoint's nearest neighbour "
                        "both ways: more pairs registered, 1.35-2 times the matching and RANSAC time")


def add_picture_options(p) -> None:
    p.add_argument("--plot", default=None, help="write a PNG of the result (needs matplotlib, the plot extra)")
    p.add_argument("--show", action="store_true", help="open Open3D's interactive viewer (baselines extra)")


def check_outputs(args, *names: str) -> None:
    """Before any work: every output option among ``names`` that is set can be written, and
    the optional extras that ``--plot`` (matplotlib) and ``--show`` (Open3D) need are there."""
    from yoho.io import check_writable

    for name in names:
        path = getattr(args, name, None)
        if path:
            check_writable(path, "--" + name.replace("_", "-"))
    if getattr(args, "plot", None):
        from yoho.plots import pyplot

        pyplot()  # a YohoError naming the extra when matplotlib is missing
    if getattr(args, "show", False):
        _open3d_for_show()


def _open3d_for_show():
    """Open3D, or the one-line error that ``--show`` needs it."""
    try:
        import open3d
    except ImportError as exc:
        raise InputError(f"--show needs Open3D: pip install 'yoho[baselines]' ({exc})") from None
    return open3d


def load_clouds(paths: list[str], voxel_size: float | str) -> tuple[list[np.ndarray], float | str]:
    """Read the clouds. One with at least ``LARGE_CLOUD_POINTS`` points (a .npy or binary .ply)
    is read in chunks and voxelised at half the voxel size as it is read, so that no float64
    copy of the whole cloud is ever held; "auto" is then resolved on strided samples of it.
    Returns the clouds and the voxel size to use."""
    from yoho.io import LARGE_CLOUD_POINTS, count_points, iter_point_chunks, read_point_cloud, read_voxelised
    from yoho.pipeline import resolve_voxel_size

    counts = [count_points(p) or 0 for p in paths]
    large = [c >= LARGE_CLOUD_POINTS for c in counts]
    if not any(large):
        return [read_point_cloud(p) for p in paths], voxel_size
    if voxel_size == "auto":
        samples = [np.concatenate(list(iter_point_chunks(p, stride=max(1, c // 1_000_000)))) if big
                   else read_point_cloud(p) for p, c, big in zip(paths, counts, large)]
        voxel_size = resolve_voxel_size("auto", samples)
    voxel = float(voxel_size)
    clouds = []
    for p, c, big in zip(paths, counts, large):
        if big:
            print(f"{p}: {c} points, read in chunks and voxelised at {voxel / 2:g} as read", file=sys.stderr)
            clouds.append(read_voxelised(p, voxel / 2))
        else:
            clouds.append(read_point_cloud(p))
    return clouds, voxel


def show(transforms, clouds) -> None:
    """Open Open3D's viewer on the clouds moved by their transforms, one colour each."""
    o3d = _open3d_for_show()
    palette = np.array([[0.9, 0.47, 0.12], [0.16, 0.47, 0.9], [0.2, 0.7, 0.3], [0.7, 0.2, 0.7]])
    geoms = []
    for k, (T, pts) in enumerate(zip(transforms, clouds)):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(pts, np.float64)))
        pcd.transform(T)
        pcd.paint_uniform_color(palette[k % len(palette)])
        geoms.append(pcd)
    o3d.visualization.draw_geometries(geoms)


def json_rows(obj) -> str:
    """Indented JSON with every list of numbers (a matrix row) on one line."""
    import re

    text = json.dumps(obj, indent=1)
    return re.sub(r"\[\s+([-0-9.eE+]+(?:,\s+[-0-9.eE+]+)*)\s+\]",
                  lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]", text)
