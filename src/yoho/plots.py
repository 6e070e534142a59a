"""Pictures of registrations (``--plot out.png``): coloured orthographic views, headless.

Needs matplotlib (the ``plot`` extra); it is imported only here, with a clear error when missing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from yoho.errors import YohoError
from yoho.geometry import apply_transform

MAX_POINTS = 20000  # per cloud and panel; a seeded subsample keeps files small and fast


def pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise YohoError(f"--plot needs matplotlib: pip install 'yoho[plot]' ({exc})") from exc
    return plt


def _sub(points: NDArray, seed: int = 0) -> NDArray:
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) <= MAX_POINTS:
        return pts
    return pts[np.random.default_rng(seed).choice(len(pts), MAX_POINTS, replace=False)]


def _principal_frame(points: NDArray) -> tuple[NDArray, NDArray]:
    """Centre and axes (columns, largest spread first) of the target, so views face the data."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    return centre, vt.T


def plot_registration(path: str | Path, source: NDArray, target: NDArray, T_target_source: NDArray,
                      title: str = "") -> None:
    """Write a PNG: source (orange) and target (blue) before (left) and after (right) applying
    ``T_target_source``, each from the top and from the side of the target's principal axes."""
    plt = pyplot()
    tgt = _sub(target, 1)
    src = _sub(source, 2)
    centre, axes = _principal_frame(tgt)
    views = {"before": src, "after": apply_transform(T_target_source, src)}
    fig, grid = plt.subplots(2, 2, figsize=(10, 8))
    for col, (label, s) in enumerate(views.items()):
        for row, (a, b, name) in enumerate([(0, 1, "top"), (0, 2, "side")]):
            ax = grid[row, col]
            for pts, colour in ((tgt, "#2878e6"), (s, "#e6781e")):
                local = (pts - centre) @ axes
                ax.scatter(local[:, a], local[:, b], s=0.3, c=colour, linewidths=0, alpha=0.6)
            ax.set_aspect("equal")
            ax.set_title(f"{label} alignment, {name} view", fontsize=10)
            ax.tick_params(labelsize=7)
    fig.suptitle(title or "source (orange) onto target (blue)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_merge(path: str | Path, clouds: list[NDArray], T_world_scan: list[NDArray | None],
               names: list[str]) -> None:
    """Write a PNG: the placed scans from the top (one colour per scan) and each scan's sensor
    origin (its frame's origin) as a numbered marker; unplaced scans are listed in the title."""
    plt = pyplot()
    placed = [k for k, T in enumerate(T_world_scan) if T is not None]
    world = np.concatenate([apply_transform(T_world_scan[k], _sub(clouds[k], k)) for k in placed])
    centre, axes = _principal_frame(world)
    cmap = plt.get_cmap("tab20")
    fig, ax = plt.subplots(figsize=(9, 9))
    for n, k in enumerate(placed):
        local = (apply_transform(T_world_scan[k], _sub(clouds[k], k)) - centre) @ axes
        ax.scatter(local[:, 0], local[:, 1], s=0.6, color=cmap(n % 20), linewidths=0, alpha=0.8)
        origin = (T_world_scan[k][:3, 3] - centre) @ axes
        ax.plot(origin[0], origin[1], "k^", ms=6)
        ax.annotate(str(k), (origin[0], origin[1]), fontsize=8, xytext=(3, 3), textcoords="offset points")
    missing = [names[k] for k in range(len(clouds)) if T_world_scan[k] is None]
    ax.set_aspect("equal")
    ax.set_title(f"merged scene, top view: {len(placed)} of {len(clouds)} scans placed (triangles: scan origins)"
                 + (f"\nunplaced: {', '.join(missing)}" if missing else ""), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
