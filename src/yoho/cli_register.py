"""CLI sub-commands that register clouds: ``register``, ``merge``, ``demo`` and ``train``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from yoho.errors import InputError, YohoError


def _print_result(res, as_json: bool) -> None:
    if as_json:
        print(json.dumps(res.to_dict(), indent=2))
        return
    print(f"method {res.method}, seed {res.seed}, refine {res.refine}: {res.num_inliers} inliers of "
          f"{res.num_correspondences} correspondences (ratio {res.inlier_ratio:.3f}); "
          f"confidence {res.confidence:.2f} ({'confident' if res.confident else 'LOW'})")
    print("T_target_source (maps source points into the target frame):")
    for row in res.T_target_source:
        print("  " + " ".join(f"{v:12.6f}" for v in row))
    rmse = "n/a" if res.icp_rmse is None or res.icp_rmse != res.icp_rmse else f"{res.icp_rmse:.4g}"
    print(f"alignment: fitness {res.icp_fitness:.3f}, point-to-plane RMSE {rmse}, overlap conditioning "
          f"{res.overlap_conditioning:.3g}" + (" (DEGENERATE)" if res.degenerate else ""))
    t = res.timings
    print("time: " + ", ".join(f"{k[:-2]} {v:.2f} s" for k, v in t.items()))


def _save_aligned_pair(path: str, T_target_source, source, target) -> None:
    """Write the source moved into the target frame (orange) and the target (blue) as one .ply."""
    from yoho.geometry import apply_transform
    from yoho.io import write_ply

    moved = apply_transform(T_target_source, source)
    colors = np.vstack([np.tile([230, 120, 30], (len(moved), 1)), np.tile([40, 120, 230], (len(target), 1))])
    write_ply(path, np.vstack([moved, target]), colors=colors)


def _show(transforms, clouds) -> None:
    """Open Open3D's viewer on the clouds moved by their transforms, one colour each."""
    try:
        import open3d as o3d
    except ImportError as exc:
        raise InputError(f"--show needs Open3D: pip install 'yoho[baselines]' ({exc})") from exc
    palette = np.array([[0.9, 0.47, 0.12], [0.16, 0.47, 0.9], [0.2, 0.7, 0.3], [0.7, 0.2, 0.7]])
    geoms = []
    for k, (T, pts) in enumerate(zip(transforms, clouds)):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(pts, np.float64)))
        pcd.transform(T)
        pcd.paint_uniform_color(palette[k % len(palette)])
        geoms.append(pcd)
    o3d.visualization.draw_geometries(geoms)


def _add_picture_options(p) -> None:
    p.add_argument("--plot", default=None, help="write a PNG of the result (needs matplotlib, the plot extra)")
    p.add_argument("--show", action="store_true", help="open Open3D's interactive viewer (baselines extra)")


def _load_clouds(paths: list[str], voxel_size: float | str) -> tuple[list[np.ndarray], float | str]:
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


def _cmd_register(args) -> int:
    from yoho.io import write_transform
    from yoho.pipeline import register

    check_outputs(args, "out", "save_merged", "plot")
    (source, target), voxel_size = _load_clouds([args.source, args.target], args.voxel_size)
    res = register(source, target, method=args.method, voxel_size=voxel_size,
                   iters=args.iters, seed=args.seed, num_keypoints=args.keypoints,
                   weights=args.weights, refine=args.refine)
    _print_result(res, args.json)
    if res.message:
        print(f"warning: {res.message}", file=sys.stderr)
    if args.out:
        write_transform(args.out, res.T_target_source)
    if args.save_merged:
        _save_aligned_pair(args.save_merged, res.T_target_source, source, target)
    if args.plot:
        from yoho.plots import plot_registration

        plot_registration(args.plot, source, target, res.T_target_source,
                          f"{Path(args.source).name} onto {Path(args.target).name}: confidence "
                          f"{res.confidence:.2f}")
        print(f"wrote {args.plot}")
    if args.show:
        _show([res.T_target_source, np.eye(4)], [source, target])
    return 0 if res.confident else 3


def _json_rows(obj) -> str:
    """Indented JSON with every list of numbers (a matrix row) on one line."""
    import re

    text = json.dumps(obj, indent=1)
    return re.sub(r"\[\s+([-0-9.eE+]+(?:,\s+[-0-9.eE+]+)*)\s+\]",
                  lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]", text)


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

        try:
            pyplot()
        except YohoError as exc:
            raise InputError(str(exc)) from None
    if getattr(args, "show", False):
        try:
            import open3d  # noqa: F401
        except ImportError as exc:
            raise InputError(f"--show needs Open3D: pip install 'yoho[baselines]' ({exc})") from None


def poses_document(merged, names: list[str]) -> dict:
    """The poses.json of a merge: the scene's poses with each scan's component, support,
    weak flag and rough uncertainty, the further components, and the reason for every scan
    left out."""
    scans = {}
    for k, name in enumerate(names):
        c = merged.component[k]
        if c is None:
            continue
        rot, trans = merged.uncertainty[k]
        scans[name] = {"component": c, "T_component_scan": merged.T_component_scan[k].tolist(),
                       "support": merged.support[k], "weakly_supported": merged.weak[k],
                       "uncertainty": {"rotation_deg": round(rot, 3), "translation": round(trans, 4)}}
    anchors = merged.anchors
    return {"frame": (f"{names[anchors[0]]} (the first scan of the largest consistent component) is the world "
                      "frame" if anchors else "no scan could be placed"),
            "T_world_scan": {names[k]: T.tolist() for k, T in enumerate(merged.T_world_scan) if T is not None},
            "scans": scans,
            "components": [{"frame": names[a], "scans": [names[k] for k, c in enumerate(merged.component) if c == i]}
                           for i, a in enumerate(anchors)],
            "unplaced": {names[k]: why for k, why in merged.unplaced.items()},
            "pairs_registered": len(merged.pairs), "edges_used": len(merged.edges_used),
            "edges_rejected": len(merged.edges_rejected)}


def _cmd_merge(args) -> int:
    from yoho.io import write_ply
    from yoho.multiway import check_solver, merge_scans

    check_outputs(args, "out", "poses", "plot")
    check_solver(args.solver)
    clouds, voxel_size = _load_clouds(args.scans, args.voxel_size)
    merged = merge_scans(clouds, method=args.method, voxel_size=voxel_size, iters=args.iters,
                         seed=args.seed, weights=args.weights, refine=args.refine, solver=args.solver,
                         progress=True, workers=args.workers, scheduler=args.scheduler)
    names = [Path(p).name for p in args.scans]
    if len(set(names)) < len(names):
        names = [str(p) for p in args.scans]  # base names collide: key by the path as given
    poses = poses_document(merged, names)
    say = (lambda *a, **k: print(*a, **k, file=sys.stderr)) if args.json else print
    outside = merged.not_in_scene()
    for k, name in enumerate(names):
        if k in outside:
            say(f"{name}: NOT IN THE SCENE: {outside[k]}")
        else:
            say(f"{name}: placed ({merged.support[k]} agreeing registrations"
                + (", weakly supported" if merged.weak[k] else "") + ")")
    if args.json:
        print(_json_rows(poses))
    if args.poses:
        Path(args.poses).write_text(_json_rows(poses) + "\n")
        say(f"wrote {args.poses}")
    write_ply(args.out, merged.points)
    if args.plot:
        from yoho.plots import plot_merge

        plot_merge(args.plot, clouds, merged.T_world_scan, names)
        say(f"wrote {args.plot}")
    if args.show:
        placed = [k for k, T in enumerate(merged.T_world_scan) if T is not None]
        _show([merged.T_world_scan[k] for k in placed], [clouds[k] for k in placed])
    placed = sum(merged.connected)
    say(f"wrote {args.out} ({len(merged.points)} points; {placed} of {len(clouds)} scans in the scene; "
        f"{len(merged.pairs)} pairs registered, {len(merged.edges_used)} agree, "
        f"{len(merged.edges_rejected)} rejected)")
    return 0 if not outside else 3


def _cmd_demo(args) -> int:
    from yoho.geometry import transform_errors
    from yoho.pipeline import register
    from yoho.synthetic import example_pair

    check_outputs(args, "save_merged")
    ex = example_pair(seed=args.seed)
    if not args.json:
        print(f"built-in example: a procedural room scanned from two poses "
              f"({len(ex.source)} and {len(ex.target)} points, 2.5 cm grid, Kinect-like noise)")
    res = register(ex.source, ex.target, method=args.method, iters=args.iters, seed=args.seed)
    rre, rte = transform_errors(res.T_target_source, ex.T_target_source)
    ok = rre < 5.0 and rte < 0.1
    if args.json:
        print(json.dumps({**res.to_dict(), "RRE_deg": rre, "RTE_m": rte, "success": ok}, indent=2))
    else:
        _print_result(res, False)
        print(f"error against the known ground truth: rotation {rre:.2f} deg, translation {rte * 100:.1f} cm"
              f" -> {'success' if ok else 'FAILED'}")
    if args.save_merged:
        _save_aligned_pair(args.save_merged, res.T_target_source, ex.source, ex.target)
        print(f"wrote {args.save_merged}")
    return 0 if ok else 1


def _cmd_train(args) -> int:
    try:
        from yoho.train.trainer import TrainConfig, train
    except ImportError as exc:
        raise InputError(f"training needs the train extra (pip install 'yoho[train]'): {exc}") from exc
    cfg = TrainConfig(data_root=args.data, out=args.out, val_scene=args.val_scene, seed=args.seed,
                      quick=args.quick)
    if args.epochs:
        cfg.epochs = tuple(args.epochs)
    log_file = open(args.log, "w") if args.log else None

    def log(msg: str) -> None:
        print(msg, flush=True, file=sys.stderr if args.json else sys.stdout)
        if log_file:
            log_file.write(msg + "\n")
            log_file.flush()

    result = train(cfg, log)
    if args.json:
        print(json.dumps({k: v for k, v in result.items() if k != "history"}, indent=1))
    if args.log:
        log_file.close()
        Path(args.log).with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    return 0


def _voxel_size(text: str) -> float | str:
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        import argparse

        raise argparse.ArgumentTypeError(f"expected a length or 'auto', got '{text}'") from None


def add_voxel_option(p) -> None:
    p.add_argument("--voxel-size", type=_voxel_size, default=0.025,
                   help="keypoint grid in the data's units (default 0.025, i.e. 2.5 cm for metres); "
                        "'auto' derives it from the clouds' extent and point spacing (an explicit "
                        "value always wins)")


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
    """argparse type: a finite length > 0 (voxel sizes)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a length, got '{text}'") from None
    if not np.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive length, got {text}")
    return value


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


def _common(p, iters_default=1000) -> None:
    p.add_argument("--method", default="yoho-o", choices=["yoho-o", "yoho-c", "ransac"],
                   help="yoho-o: one correspondence per hypothesis; yoho-c: triplets sharing a coarse "
                        "rotation; ransac: classic 3-point (default yoho-o)")
    p.add_argument("--iters", type=positive_int, default=iters_default, help="RANSAC iterations (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed for keypoints and RANSAC (default 0)")
    p.add_argument("--weights", default=None, help="weights .npz (default: the shipped ones)")


def add_commands(sub) -> None:
    p = sub.add_parser("register", help="register SRC onto TGT and print T_target_source",
                       description="Estimate the rigid transform that maps SRC into TGT's frame. "
                                   "Formats: .ply .pcd .npy .npz .xyz .txt .csv .pts, KITTI .bin. "
                                   "Exit code 3 means a low-confidence result.")
    p.add_argument("source", help="source point cloud (SRC)")
    p.add_argument("target", help="target point cloud (TGT)")
    _common(p)
    add_voxel_option(p)
    p.add_argument("--keypoints", type=positive_int, default=5000)
    add_refine_option(p, "icp")
    p.add_argument("--out", default=None, help="write T_target_source here (.txt or .json)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--save-merged", default=None, help="write SRC (moved, orange) + TGT (blue) as .ply")
    _add_picture_options(p)
    p.set_defaults(handler=_cmd_register)

    p = sub.add_parser("merge", help="register many scans into one cloud",
                       description="Extract descriptors once per scan, register candidate pairs "
                                   "(all pairs for up to 40 scans, else each scan's most similar ones), "
                                   "solve a multiview pose graph over every registration, weighted by its "
                                   "confidence, that rejects wrong ones by cycle consistency, and write the "
                                   "largest consistent component as the merged cloud. Exit code 3: some "
                                   "scans are not in it.")
    p.add_argument("scans", nargs="+")
    _common(p)
    add_voxel_option(p)
    p.add_argument("--out", required=True, help="merged .ply")
    p.add_argument("--poses", default=None,
                   help="write poses.json: each input's base name -> its 4x4 T_world_scan (the first "
                        "scan of the largest consistent component is the world frame), each placed "
                        "scan's component, support and uncertainty, and the unplaced scans with the reason")
    p.add_argument("--json", action="store_true", help="print the poses JSON on stdout (messages go to stderr)")
    add_parallel_options(p)
    from yoho.posegraph import SOLVERS

    p.add_argument("--solver", default="irls", choices=SOLVERS,
                   help="refinement of the multiview pose graph: irls (iteratively reweighted least "
                        "squares, numpy) or open3d (Open3D's global optimisation, baselines extra); "
                        "default irls")
    _add_picture_options(p)
    add_refine_option(p, "icp")
    p.set_defaults(handler=_cmd_merge)

    p = sub.add_parser("demo", help="register the built-in synthetic example pair")
    _common(p)
    p.add_argument("--json", action="store_true", help="print the result and its errors as JSON")
    p.add_argument("--save-merged", default=None, help="write the aligned pair as .ply")
    p.set_defaults(handler=_cmd_demo)

    p = sub.add_parser("train", help="train the YOHO networks (needs the train extra)",
                       description="Train backbone, embedder and regressor in turn on the real data "
                                   "under DATA (3DMatch-layout fragments, fused RGB-D frames, bunny scans).")
    p.add_argument("--data", required=True, help="folder holding the datasets (e.g. ../shared/data)")
    p.add_argument("--out", required=True, help="output weights .npz")
    p.add_argument("--val-scene", default=None, help="3DMatch scene held out for validation")
    p.add_argument("--epochs", type=positive_int, nargs=3, default=None, help="epochs per stage")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="a tiny run (about a minute), for tests")
    p.add_argument("--log", default=None, help="write the log here (and a .json summary beside it)")
    p.add_argument("--json", action="store_true", help="print the final summary as JSON")
    p.set_defaults(handler=_cmd_train)
