"""A very large scan registers within 4 GB: fuse development fragments into one ~50M-point scene
(.npy, binary .ply, and a georeferenced .las with the scene moved to UTM-sized coordinates),
register one fragment onto it with ``yoho register``, and report the time, the peak memory and
the error against the fragment's known world pose (for the LAS file, the RMS distance between
the fragment's points moved by the estimate and by the truth, since far from the origin a
transform's translation says little).

    python benchmarks/large_scan.py --data ../shared/data/3dmatch_test_predator --points 50000000 \
        --out benchmarks/results/large_scan.json

The scan is the chosen fragment's neighbourhood in the first scene found: the fragments within
``--span`` of it (by index; not the fragment itself), moved to the world frame by their poses (``cloud_bin_K.info.txt``)
and repeated with a seeded 3 mm jitter until it has ``--points`` points, written in chunks (the
script never holds the whole cloud either). A region, like one terrestrial scan, rather than the
whole scene: 5000 keypoints spread over a whole building leave too few in the fragment's part.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from common import write_report
from yoho.datasets import load_benchmark
from yoho.geometry import apply_transform, transform_errors


GEO_OFFSET = np.array([512000.0, 4123000.0, 250.0])
"""Where the LAS copy of the scene lies: UTM-sized coordinates, far beyond float32's reach."""


def _write_las(path: Path, points: np.ndarray, chunk: int = 2_000_000) -> None:
    """The scene moved by GEO_OFFSET as LAS 1.2 (point format 3, 1 mm scale), written in chunks."""
    import laspy

    header = laspy.LasHeader(point_format=3, version="1.2")
    header.offsets = GEO_OFFSET
    header.scales = np.array([0.001, 0.001, 0.001])
    with laspy.open(str(path), mode="w", header=header) as writer:
        for s in range(0, len(points), chunk):
            block = np.asarray(points[s:s + chunk], dtype=np.float64) + GEO_OFFSET
            rec = laspy.ScaleAwarePointRecord.zeros(len(block), header=header)
            rec.x, rec.y, rec.z = block[:, 0], block[:, 1], block[:, 2]
            writer.write_points(rec)


def fuse(data: str, n_points: int, out_dir: Path, span: int = 2, seed: int = 0, with_las: bool = True
         ) -> tuple[Path, Path, Path, np.ndarray, str]:
    """Write the fused scene as .npy and binary .ply (and, ``with_las``, as georeferenced .las
    beside them), and the source fragment as .npy. Returns (npy, ply, fragment,
    T_world_fragment, scene name)."""
    bench = load_benchmark(data, "3DMatch")
    scene = bench.scenes[0]
    all_ids = scene.fragment_ids()
    k = all_ids[len(all_ids) // 2]
    ids = [i for i in all_ids if 0 < abs(i - k) <= span]  # its neighbours, not itself
    if any(bench.fragment_pose(scene, k) is None for k in ids):
        raise SystemExit(f"{scene.name}: every fragment needs its world pose (cloud_bin_K.info.txt)")
    world = [apply_transform(bench.fragment_pose(scene, k), bench.load_fragment(scene, k)).astype(np.float32)
             for k in ids]
    base = np.concatenate(world)
    rng = np.random.default_rng(seed)
    npy, ply = out_dir / "large_scene.npy", out_dir / "large_scene.ply"
    arr = np.lib.format.open_memmap(npy, mode="w+", dtype=np.float32, shape=(n_points, 3))
    with open(ply, "wb") as fh:
        fh.write(f"ply\nformat binary_little_endian 1.0\nelement vertex {n_points}\nproperty float x\n"
                 f"property float y\nproperty float z\nend_header\n".encode())
        for s in range(0, n_points, len(base)):
            m = min(len(base), n_points - s)
            block = base[:m] + rng.normal(scale=0.003, size=(m, 3)).astype(np.float32)
            arr[s:s + m] = block
            fh.write(block.astype("<f4").tobytes())
    arr.flush()
    del arr
    if with_las:
        _write_las(out_dir / "large_scene.las", np.load(npy, mmap_mode="r"))
    frag = out_dir / "large_scene_fragment.npy"
    np.save(frag, bench.load_fragment(scene, k))
    return npy, ply, frag, bench.fragment_pose(scene, k), scene.name


_CHILD = """import json, resource, sys
from yoho.cli import main
rc = main(sys.argv[1:])
print("PEAK_RSS_MB " + json.dumps(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0), file=sys.stderr)
sys.exit(rc)
"""


def register(source: Path, target: Path) -> dict:
    """Run ``yoho register source target --json`` in a fresh process: its result, wall time and
    the process's own peak RSS."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, "register", str(source), str(target), "--json"],
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 3):
        raise SystemExit(f"yoho register failed ({proc.returncode}): {proc.stderr[-2000:]}")
    peak = [float(line.split()[1]) for line in proc.stderr.splitlines() if line.startswith("PEAK_RSS_MB")]
    return {"result": json.loads(proc.stdout), "wall_s": wall, "peak_rss_mb": peak[-1],
            "stderr_tail": proc.stderr[-500:]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="3DMatch-layout dataset root")
    ap.add_argument("--points", type=int, default=50_000_000)
    ap.add_argument("--span", type=int, default=2, help="fragments either side of the registered one")
    ap.add_argument("--work-dir", default="/tmp/yoho_large_scan")
    ap.add_argument("--no-las", action="store_true", help="skip the georeferenced LAS copy (no las extra)")
    ap.add_argument("--out", default="benchmarks/results/large_scan.json")
    args = ap.parse_args(argv)
    work = Path(args.work_dir)
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    npy, ply, frag, T_world_frag, scene = fuse(args.data, args.points, work, args.span, with_las=not args.no_las)
    report = {"scene": scene, "points": args.points, "span": args.span, "fuse_s": time.perf_counter() - t0,
              "target_limits": {"peak_rss_mb": 4096}, "runs": {}}
    print(f"fused {args.points} points of {scene} in {report['fuse_s']:.0f} s", flush=True)
    frag_points = np.load(frag)
    targets = [("ply", ply, np.zeros(3)), ("npy", npy, np.zeros(3))]
    if not args.no_las:
        targets.append(("las", work / "large_scene.las", GEO_OFFSET))
    for name, big, offset in targets:
        run = register(frag, big)
        T = np.array(run["result"]["T_target_source"])
        T_gt = np.eye(4)
        T_gt[:3, 3] = offset
        T_gt = T_gt @ T_world_frag
        run["RRE_deg"], run["RTE_m"] = transform_errors(T, T_gt)
        moved = apply_transform(T, frag_points) - apply_transform(T_gt, frag_points)
        run["point_rms_m"] = float(np.sqrt(np.mean(np.sum(moved ** 2, axis=1))))
        report["runs"][name] = run
        print(f"{name}: {run['wall_s']:.0f} s, peak RSS {run['peak_rss_mb']:.0f} MB, RRE {run['RRE_deg']:.2f} deg, "
              f"point RMS {run['point_rms_m']:.3f} m, confidence {run['result']['confidence']:.2f}", flush=True)
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
