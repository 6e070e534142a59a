"""Robustness (the paper's appendix figure): patch-pair matching of yoho, a PCA-LRF-canonicalised
backbone and FPFH under a random rotation with points dropped or noise points added."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from evidence.harness import Suite, fmt
from yoho.datasets import load_benchmark
from yoho.features import pca_local_frames
from yoho.geometry import apply_transform, invert_transform, random_rotations
from yoho.nn import YohoNetworks
from yoho.pipeline import REFERENCE_VOXEL, YohoConfig, YohoExtractor
from yoho.plots import pyplot
from yoho.pointops import voxel_downsample

DESCRIPTORS = ("yoho", "pca-lrf backbone", "fpfh")


def _fpfh_at(points: np.ndarray, keypoints: np.ndarray, voxel: float = 0.05) -> np.ndarray:
    """Open3D FPFH (the fpfh-ransac recipe) of ``points`` voxelised at ``voxel``, at the keypoints."""
    import open3d as o3d

    down = voxel_downsample(points, voxel)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate([keypoints, down])))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    feat = o3d.pipelines.registration.compute_fpfh_feature(
        cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
    return np.asarray(feat.data).T[: len(keypoints)].astype(np.float32)


def top1(d_src: np.ndarray, d_tgt: np.ndarray) -> float:
    """Fraction of source rows whose nearest target row (Euclidean) is their own partner."""
    nn = cKDTree(d_tgt).query(d_src, k=1)[1]
    return float(np.mean(nn == np.arange(len(d_src))))


def _descriptor_sets(extractor: YohoExtractor, points: np.ndarray, keypoints: np.ndarray) -> dict:
    """yoho's invariant descriptor, the backbone on PCA-LRF-canonicalised patches (its identity
    row, so invariance comes from the LRF alone) and FPFH, all at ``keypoints``."""
    patches = extractor.patches_at(points, keypoints)
    _, _, d = extractor.encode(patches)
    canon = patches.rotated(pca_local_frames(patches))
    f0 = extractor.networks.backbone(extractor.histograms(canon))[:, 0, :]
    return {"yoho": d, "pca-lrf backbone": f0 / np.maximum(np.linalg.norm(f0, axis=1, keepdims=True), 1e-12),
            "fpfh": _fpfh_at(points, keypoints)}


def run(suite: Suite) -> dict:
    """Patch-pair matching under rotation, point dropping and noise points (appendix figure)."""
    args = suite.args
    bench = load_benchmark(suite.reg_root, "3DMatch")
    scenes = {s.name: s for s in bench.scenes}
    drops = [1.0, 0.8, 0.6, 0.4, 0.2]
    noises = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    conditions = [("drop", r) for r in drops] + [("noise", r) for r in noises[1:]]
    scores = {c: {name: [] for name in DESCRIPTORS} for c in conditions}
    for fold in suite.folds:
        extractor = YohoExtractor(YohoNetworks.load(fold.weights), YohoConfig())
        names = [fold.scene] if fold.scene else sorted(scenes)
        for scene_name in names:
            scene = scenes[scene_name]
            for pair in scene.pairs[: args.robust_pairs]:
                rng = np.random.default_rng([pair.i, pair.j, len(scene_name)])
                src_pts, tgt_pts = bench.load_fragment(scene, pair.j), bench.load_fragment(scene, pair.i)
                T = pair.T_target_source
                tgt_down = voxel_downsample(tgt_pts, REFERENCE_VOXEL)
                d, _ = cKDTree(apply_transform(T, voxel_downsample(src_pts, REFERENCE_VOXEL))).query(tgt_down)
                overlap = tgt_down[d < REFERENCE_VOXEL]
                if len(overlap) < args.robust_keypoints:
                    continue
                q = overlap[rng.choice(len(overlap), args.robust_keypoints, replace=False)]
                p = apply_transform(invert_transform(T), q)
                tgt_desc = _descriptor_sets(extractor, tgt_pts, q)
                for kind, ratio in conditions:
                    R = random_rotations(1, rng)[0]
                    pts = src_pts
                    if kind == "drop" and ratio < 1.0:
                        pts = pts[rng.random(len(pts)) < ratio]
                    if kind == "noise":
                        lo, hi = pts.min(axis=0), pts.max(axis=0)
                        pts = np.concatenate([pts, rng.uniform(lo, hi, size=(int(ratio * len(pts)), 3))])
                    src_desc = _descriptor_sets(extractor, pts @ R.T, p @ R.T)
                    for name in src_desc:
                        scores[(kind, ratio)][name].append(top1(src_desc[name], tgt_desc[name]))
    out = {f"{kind}|{ratio}": {name: float(np.mean(v)) if v else None for name, v in per.items()}
           for (kind, ratio), per in scores.items()}
    out["n_patch_sets"] = len(scores[("drop", 1.0)]["yoho"])
    out["keypoints_per_set"] = args.robust_keypoints
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, (kind, values, label) in zip(axes, [("drop", drops, "retained ratio"), ("noise", noises, "noise ratio")]):
        for name in DESCRIPTORS:
            ys = [out[f"{kind}|{v}"][name] if v != 0.0 else out["drop|1.0"][name] for v in values]
            ax.plot(values, ys, "o-", label=name)
        ax.set(xlabel=label, title=f"random rotation + {kind}", ylim=(0, 1))
        if kind == "drop":
            ax.invert_xaxis()
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"correctly matched patch pairs (top-1 of {args.robust_keypoints})")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(suite.figures / "robustness.png", dpi=110)
    plt.close(fig)
    return out


def render(part: dict, meta: dict) -> list[str]:
    L = [f"### Robustness (appendix figure): correctly matched patch pairs (top-1 of {part['keypoints_per_set']}, "
         f"{part['n_patch_sets']} fragment pairs), source randomly rotated", "",
         f"Figure: `{meta['figures_dir']}/robustness.png`.", "", "| condition | yoho | pca-lrf backbone | fpfh |",
         "|---|---|---|---|"]
    for key, c in part.items():
        if "|" in key:
            L.append(f"| {key.replace('|', ' ')} | " + " | ".join(fmt(c[name]) for name in DESCRIPTORS) + " |")
    return L + [""]
