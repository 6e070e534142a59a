"""``yoho register`` (two clouds in, T_target_source out) and ``yoho demo`` (the built-in example)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from yoho.cli.options import (add_matching_option, add_method_options, add_picture_options, add_refine_option,
                              add_second_weights_option, add_voxel_option, check_outputs, load_clouds,
                              positive_int, show)


def _print_result(res, as_json: bool) -> None:
    if as_json:
        print(json.dumps(res.to_dict(), indent=2))
        return
    print(f"method {res.method}, seed {res.seed}, refine {res.refine}: {res.num_inliers} inliers of "
          f"{res.num_correspondences} correspondences (ratio {res.inlier_ratio:.3f}); "
          + (f"confidence {res.confidence:.2f} ({'confident' if res.confident else 'LOW'})"
             if np.isfinite(res.confidence) else "confidence n/a (no calibrated confidence for this method)"))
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


def _cmd_register(args) -> int:
    from yoho.io import write_transform
    from yoho.pipeline import register

    check_outputs(args, "out", "save_merged", "plot")
    (source, target), voxel_size = load_clouds([args.source, args.target], args.voxel_size)
    res = register(source, target, method=args.method, voxel_size=voxel_size,
                   iters=args.iters, seed=args.seed, num_keypoints=args.keypoints,
                   weights=args.weights, refine=args.refine, matching=args.matching,
                   free_space=args.free_space, second_weights=args.second_weights)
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
                          + (f"{res.confidence:.2f}" if np.isfinite(res.confidence) else "n/a"))
        print(f"wrote {args.plot}")
    if args.show:
        show([res.T_target_source, np.eye(4)], [source, target])
    return 0 if res.confident else 3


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


def add_parser(sub) -> None:
    p = sub.add_parser("register", help="register SRC onto TGT and print T_target_source",
                       description="Estimate the rigid transform that maps SRC into TGT's frame. "
                                   "Formats: .ply .pcd .npy .npz .xyz .txt .csv .pts, KITTI .bin. "
                                   "Exit code 3 means a low-confidence result (always for the peers, "
                                   "which have no calibrated confidence).")
    p.add_argument("source", help="source point cloud (SRC)")
    p.add_argument("target", help="target point cloud (TGT)")
    add_method_options(p)
    add_second_weights_option(p)
    add_voxel_option(p)
    p.add_argument("--keypoints", type=positive_int, default=5000)
    add_matching_option(p)
    add_refine_option(p, "icp")
    p.add_argument("--free-space", action=argparse.BooleanOptionalAction, default=True,
                   help="score RANSAC's hypotheses and the confidence by the free space each cloud's sensor saw "
                        "through, taking the sensor at the origin of its file's frame, as for depth cameras, 3DMatch "
                        "fragments and LiDAR sweeps (default on; --no-free-space for clouds whose frame origin is not "
                        "where they were taken from, such as a map)")
    p.add_argument("--out", default=None, help="write T_target_source here (.txt or .json)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--save-merged", default=None, help="write SRC (moved, orange) + TGT (blue) as .ply")
    add_picture_options(p)
    p.set_defaults(handler=_cmd_register)

    p = sub.add_parser("demo", help="register the built-in synthetic example pair")
    add_method_options(p)
    p.add_argument("--json", action="store_true", help="print the result and its errors as JSON")
    p.add_argument("--save-merged", default=None, help="write the aligned pair as .ply")
    p.set_defaults(handler=_cmd_demo)
