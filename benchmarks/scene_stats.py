"""How much the generated training scenes resemble the real fragments.

For the real development fragments and each kind of generated scene (re-scans, procedural
rooms) it reports the distributions of: points per fragment (on the 2.5 cm grid), the
fragment's extent (the sorted side lengths of its bounding box), the depth (median distance
along the camera's z), the overlap of the benchmark pairs, the normals' incidence (the angle
between a point's normal and its viewing ray) and the surface variation (the smallest
eigenvalue of the 30-neighbour covariance over their sum: 0 on a plane, 1/3 at most). It
writes the figures as JSON and a picture of histograms side by side, plus one fragment of each
kind seen from its camera.

    python benchmarks/scene_stats.py --real ../shared/data/3dmatch_test_predator \
        --generated ~/.cache/yoho/scenes --out benchmarks/results/scene_stats.json \
        --plot benchmarks/figures/scene_stats.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from common import write_report
from yoho.datasets import load_benchmark
from yoho.errors import InputError

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


def local_shape(points: np.ndarray, k: int = 30, sample: int = 2000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(incidence in degrees, surface variation) at up to ``sample`` points of a fragment in its
    camera frame (the viewing ray of a point p is p itself)."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(points), size=min(sample, len(points)), replace=False)
    _, nb = cKDTree(points).query(points[idx], k=min(k, len(points)))
    nbh = points[nb] - points[nb].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nbh, nbh) / nb.shape[1]
    w, v = np.linalg.eigh(cov)
    normal = v[:, :, 0]
    ray = points[idx] / np.maximum(np.linalg.norm(points[idx], axis=1, keepdims=True), 1e-9)
    incidence = np.rad2deg(np.arccos(np.clip(np.abs(np.sum(normal * ray, axis=1)), 0, 1)))
    variation = w[:, 0] / np.maximum(w.sum(axis=1), 1e-12)
    return incidence, variation


def overlaps(root: Path, scenes: list[str], max_pairs: int) -> list[float]:
    """The overlap of (up to ``max_pairs``, evenly spread) benchmark pairs of both benchmarks,
    measured alike for every kind (:func:`yoho.train.scanner.overlap`: the fraction of the
    source within 3.75 cm of the target under the ground truth)."""
    from yoho.train.scanner import overlap

    pairs = []
    for name in ("3DMatch", "3DLoMatch"):
        try:
            bench = load_benchmark(root, name)
        except InputError:
            continue
        pairs += [(bench, s, p) for s in bench.scenes if s.name in scenes for p in s.pairs]
    step = max(1, len(pairs) // max_pairs)
    cache: dict = {}

    def frag(bench, scene, k):
        if (scene.name, k) not in cache:
            cache[(scene.name, k)] = bench.load_fragment(scene, k)
        return cache[(scene.name, k)]

    return [overlap(frag(b, s, p.j), frag(b, s, p.i), p.T_target_source) for b, s, p in pairs[::step]]


def collect(root: Path, scenes: list[str] | None, max_fragments: int, seed: int) -> dict:
    """The per-fragment and per-point figures of the fragments under ``root`` (those of
    ``scenes``, or all), from at most ``max_fragments`` fragments (evenly spread)."""
    bench = load_benchmark(root, "3DMatch")
    chosen = [s for s in bench.scenes if scenes is None or s.name in scenes]
    frags = [(s, k) for s in chosen for k in s.fragment_ids()]
    step = max(1, len(frags) // max_fragments)
    counts, extents, depth, incidence, variation = [], [], [], [], []
    example = None
    for n, (scene, k) in enumerate(frags[::step]):
        pts = bench.load_fragment(scene, k)
        counts.append(len(pts))
        extents.append(sorted((pts.max(axis=0) - pts.min(axis=0)).tolist()))
        depth.append(float(np.median(pts[:, 2])))
        inc, var = local_shape(pts, seed=seed + n)
        incidence += inc.tolist()
        variation += var.tolist()
        if example is None:
            example = pts
    ov = overlaps(root, [s.name for s in chosen], 4 * max_fragments)
    return {"n_scenes": len(chosen), "n_fragments": len(frags), "n_sampled": len(counts), "points": counts,
            "extent_sorted": extents, "median_depth": depth, "overlap": ov, "incidence_deg": incidence,
            "surface_variation": variation, "example": example}


def summary(values) -> dict:
    v = np.asarray(values, dtype=np.float64)
    if v.ndim > 1:
        return {f"side{d}": summary(v[:, d]) for d in range(v.shape[1])}
    return {"n": int(len(v)), "mean": float(v.mean()) if len(v) else None,
            **{f"q{int(q * 100)}": float(np.quantile(v, q)) if len(v) else None for q in QUANTILES}}


def plot(path: Path, groups: dict[str, dict]) -> None:
    from yoho.plots import pyplot

    plt = pyplot()
    keys = [("points", "points per fragment", None), ("median_depth", "median depth (m)", None),
            ("overlap", "pair overlap", None), ("incidence_deg", "normal incidence (deg)", None),
            ("surface_variation", "surface variation", (0, 0.2))]
    fig, ax = plt.subplots(2, 4, figsize=(16, 7.5))
    flat = ax.ravel()
    for a, (key, label, rng) in zip(flat, keys):
        data = [np.asarray(g[key]) for g in groups.values()]
        lo = min(float(np.min(d)) for d in data if len(d)) if rng is None else rng[0]
        hi = max(float(np.max(d)) for d in data if len(d)) if rng is None else rng[1]
        for name, d in zip(groups, data):
            if len(d):
                a.hist(d, bins=30, range=(lo, hi), density=True, histtype="step", lw=1.5, label=name)
        a.set(title=label)
    flat[0].legend(fontsize=8)
    ext = flat[len(keys)]
    for name, g in groups.items():
        e = np.asarray(g["extent_sorted"])
        ext.scatter(e[:, 2], e[:, 1], s=8, label=name, alpha=0.6)
    ext.set(title="fragment extent: longest vs middle side (m)", xlabel="longest", ylabel="middle")
    for a, (name, g) in zip(flat[len(keys) + 1:], list(groups.items())[:2]):
        p = g["example"]
        a.scatter(p[:, 0], -p[:, 1], c=p[:, 2], s=0.3, cmap="viridis")
        a.set(title=f"{name}: a fragment seen from its camera", aspect="equal")
        a.set_xticks([])
        a.set_yticks([])
    if len(groups) > 2:
        fig2 = flat[-1]
        name, g = list(groups.items())[2]
        p = g["example"]
        fig2.scatter(p[:, 0], -p[:, 1], c=p[:, 2], s=0.3, cmap="viridis")
        fig2.set(title=f"{name}: a fragment seen from its camera", aspect="equal")
        fig2.set_xticks([])
        fig2.set_yticks([])
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real", required=True, help="the real fragments (a 3DMatch-layout root)")
    ap.add_argument("--generated", required=True, help="a yoho make-scenes folder")
    ap.add_argument("--max-fragments", type=int, default=120, help="fragments sampled per kind")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--plot", default=None)
    args = ap.parse_args(argv)
    gen = Path(args.generated)
    metas = {p.parent.name: json.loads(p.read_text()) for p in sorted((gen / "fragments").glob("*/scene.json"))}
    if not metas:
        ap.error(f"{gen}: no generated scenes (fragments/*/scene.json)")
    kinds = {"real": (Path(args.real), None)}
    for kind in ("rescan", "room"):
        names = [n for n, m in metas.items() if m.get("kind") == kind]
        if names:
            kinds[kind] = (gen, names)
    try:
        groups = {name: collect(root, scenes, args.max_fragments, args.seed) for name, (root, scenes) in kinds.items()}
    except InputError as exc:
        ap.error(str(exc))
    report = {name: {"n_scenes": g["n_scenes"], "n_fragments": g["n_fragments"], "n_sampled": g["n_sampled"],
                     **{k: summary(g[k]) for k in ("points", "extent_sorted", "median_depth", "overlap",
                                                    "incidence_deg", "surface_variation")}}
              for name, g in groups.items()}
    for name, r in report.items():
        print(f"{name:7s} {r['n_scenes']:3d} scenes {r['n_fragments']:5d} fragments: points median "
              f"{r['points']['q50']:.0f} (5-95 % {r['points']['q5']:.0f}-{r['points']['q95']:.0f}), depth "
              f"{r['median_depth']['q50']:.2f} m, longest side {r['extent_sorted']['side2']['q50']:.2f} m, overlap "
              f"median {r['overlap']['q50']:.2f} ({r['overlap']['n']} pairs), incidence median "
              f"{r['incidence_deg']['q50']:.0f} deg, surface variation median {r['surface_variation']['q50']:.4f}")
    if args.plot:
        plot(Path(args.plot), groups)
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
