"""Beyond the indoor domain: the Stanford bunny's real range-scan pairs with ``--voxel-size auto``."""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial import cKDTree

from evidence.harness import Suite, fmt
from yoho.datasets import find_bunny_scans, load_bunny_scans
from yoho.geometry import apply_transform, invert_transform, transform_errors
from yoho.methods import make_method
from yoho.pipeline import register, resolve_voxel_size


def run(suite: Suite) -> dict:
    """Real bunny range-scan pairs with --voxel-size auto (RR: RMSE of the scan's points under the
    estimate against the truth within 8 voxels, the 3DMatch 0.2 m at 2.5 cm voxels)."""
    root = find_bunny_scans(suite.data)
    if root is None:
        return {"skipped": "no bunny scans found"}
    scans = load_bunny_scans(root)
    names = sorted(scans)
    pairs = []
    for a in names:
        for b in names:
            if a < b:
                T = invert_transform(scans[a][1]) @ scans[b][1]  # scan b -> scan a
                sub = scans[b][0][:: max(1, len(scans[b][0]) // 3000)]
                d, _ = cKDTree(scans[a][0]).query(apply_transform(T, sub))
                overlap = float(np.mean(d < 0.002))
                if overlap >= 0.3:
                    pairs.append((a, b, T, overlap))
    pairs = pairs[: suite.args.bunny_pairs]
    weights = suite.args.shipped
    rows: dict[str, list] = {"yoho-o": [], "yoho-c": [], "yoho-o + icp": [], "fpfh-ransac": []}
    for a, b, T_gt, overlap in pairs:
        src, tgt = scans[b][0], scans[a][0]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            v = resolve_voxel_size("auto", [src, tgt])
        sub = src[:: max(1, len(src) // 3000)]
        base = {"pair": f"{b}->{a}", "overlap": overlap, "voxel": v}
        for method, refine, label in (("yoho-o", "none", "yoho-o"), ("yoho-c", "none", "yoho-c"),
                                      ("yoho-o", "icp", "yoho-o + icp")):
            res = register(src, tgt, method, voxel_size=v, seed=0, weights=weights, refine=refine)
            rows[label].append({**base, **scores(res.T_target_source, T_gt, sub, v),
                                "confidence": res.confidence})
        fpfh = make_method("fpfh-ransac", voxel_size=2 * v)
        out = fpfh.register(fpfh.extract(src), fpfh.extract(tgt), seed=0)
        rows["fpfh-ransac"].append({**base, **scores(out.T_target_source, T_gt, sub, v)})
    summary = {}
    for label, rs in rows.items():
        ok = [r for r in rs if r["success"]]
        summary[label] = {"n_pairs": len(rs), "RR": float(np.mean([r["success"] for r in rs])) if rs else None,
                          "RRE_deg": float(np.mean([r["RRE_deg"] for r in ok])) if ok else None,
                          "RTE": float(np.mean([r["RTE"] for r in ok])) if ok else None}
    return {"summary": summary, "pairs": rows, "voxels": sorted({r["voxel"] for r in rows["yoho-o"]})}


def scores(T_est: np.ndarray, T_gt: np.ndarray, points: np.ndarray, voxel: float) -> dict:
    """RMSE of ``points`` (N, 3) under the estimate against the truth, success (within 8 voxels),
    RRE (degrees) and RTE (metres)."""
    rmse = float(np.sqrt(np.mean(np.sum((apply_transform(T_est, points) - apply_transform(T_gt, points)) ** 2, axis=1))))
    rre, rte = transform_errors(T_est, T_gt)
    return {"rmse": rmse, "success": rmse <= 8 * voxel, "RRE_deg": rre, "RTE": rte}


def render(part: dict, meta: dict) -> list[str]:
    if "summary" not in part:
        return []
    L = ["### Beyond the indoor domain: Stanford bunny range-scan pairs, `--voxel-size auto`", "",
         f"Pairs with >= 30 % overlap; voxel chosen by auto: {', '.join(f'{v:.4g}' for v in part['voxels'])} m. "
         "Success: RMSE of the scan's points under the estimate against the truth within 8 voxels "
         "(the 3DMatch 0.2 m at 2.5 cm). The bunny scans were among the training pairs (scaled x20).", "",
         "| method | pairs | RR | RRE deg | RTE mm |", "|---|---|---|---|---|"]
    for label, c in part["summary"].items():
        L.append(f"| {label} | {c['n_pairs']} | {fmt(c['RR'])} | {fmt(c['RRE_deg'], 2)} | "
                 f"{fmt(c['RTE'] * 1000 if c['RTE'] is not None else None, 2)} |")
    return L + [""]
