"""``yoho make-scenes``: the generated training scenes, made once into a cache folder.

Two kinds, both in the 3DMatch layout under ``OUT`` (fragments with world poses, gt.log pairs
of 3DMatch and 3DLoMatch overlap with their gt.info blocks, so that ``yoho benchmark`` scores RR
on them, a ``scene.json`` per scene recording what made it):

* re-scans (:mod:`yoho.train.rescan`): every development scene found under ``DATA``, scanned
  again ``rescans`` times along new trajectories; ``source_scene`` names the real scene, so a
  fold that holds that scene out leaves its re-scans out too;
* procedural rooms (:mod:`yoho.train.rooms`): ``rooms`` seeded rooms, ``source_scene`` null.

Each scene's seed comes from ``seed`` and the scene's name, so scenes can be made in any order
or in parts: one already made with the same settings is skipped (a make is resumable), and
the same seed gives the same scenes bit for bit.
"""

from __future__ import annotations

import hashlib
import json
import time
import zlib
from pathlib import Path

import numpy as np

from yoho.datasets import load_benchmark
from yoho.errors import InputError
from yoho.train.rescan import fused_surface, rescan
from yoho.train.rooms import make_room_mesh, room_path
from yoho.train.scanner import (Handheld, Sensor, raycasting_scene, scan_scene, settings, write_information,
                               write_layout)

SURFACE_CACHE = "surfaces"  # fused meshes of the real scenes, reused by every re-scan


def scene_seed(seed: int, name: str) -> int:
    return int(np.random.SeedSequence([seed, zlib.crc32(name.encode())]).generate_state(1)[0] >> 1)


def _settings_tag(extra: dict) -> str:
    return hashlib.sha1(json.dumps(extra, sort_keys=True, default=str).encode()).hexdigest()[:12]


def _done(out: Path, name: str, tag: str) -> bool:
    meta = out / "fragments" / name / "scene.json"
    return meta.exists() and json.loads(meta.read_text()).get("settings_tag") == tag


def dataset_tag(root: str | Path) -> str:
    """12 hex digits naming what a make-scenes folder holds: every scene's name and settings tag
    (seed, sensor, motion, kind), not where the folder is. Equal seeds and settings give equal
    tags on any machine; a recipe trained on generated scenes is named by it."""
    metas = sorted((p.parent.name, json.loads(p.read_text()).get("settings_tag", ""))
                   for p in Path(root).expanduser().glob("fragments/*/scene.json"))
    if not metas:
        raise InputError(f"{root}: not a yoho make-scenes folder (no fragments/*/scene.json)")
    return hashlib.sha1(json.dumps(metas).encode()).hexdigest()[:12]


def find_match_root(data: Path) -> Path:
    """The 3DMatch-layout folder at or directly under ``data``."""
    for p in [data, *sorted(q for q in data.iterdir() if q.is_dir())] if data.is_dir() else []:
        if (p / "fragments").is_dir():
            return p
    raise InputError(f"{data}: no 3DMatch-layout data (a folder with fragments/)")


def make_scenes(data: str | Path, out: str | Path, seed: int = 0, rescans: int = 3, rooms: int = 24,
                rooms_fragments: int = 30, scenes: list[str] | None = None, log=print,
                sensor: Sensor = Sensor(), motion: Handheld = Handheld(), workers: int = 1) -> list[dict]:
    """Make (or find made) every generated scene; returns one summary per scene, re-scans first
    (by real scene, then copy), then rooms. ``workers`` processes make scenes side by side (one
    task per real scene, whose copies share its fused surface, and one per room); every scene
    has its own seed, so the result does not depend on ``workers``."""
    from yoho.parallel import runner

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    if rescans > 0:
        root = find_match_root(Path(data))
        jobs += [(_rescan_task, (str(root), scene.name, rescans, seed, str(out), sensor, motion))
                 for scene in load_benchmark(root, "3DMatch").scenes if scenes is None or scene.name in scenes]
    jobs += [(_room_task, (r, seed, rooms_fragments, str(out), sensor, motion)) for r in range(rooms)]
    summaries = []
    with runner(workers) as run:
        for made in run.imap(_run_task, [(fn, a) for fn, a in jobs]):  # logged as they finish
            for summary, line in made:
                if line:
                    log(line)
                summaries.append(summary)
    return summaries


def _run_task(fn, args: tuple) -> list[tuple[dict, str]]:
    return fn(*args)


def _rescan_task(root: str, scene_name: str, rescans: int, seed: int, out: str, sensor: Sensor,
                 motion: Handheld) -> list[tuple[dict, str]]:
    """Every copy of one real scene's re-scans: (summary, log line; "" when found made)."""
    root, out = Path(root), Path(out)
    bench = load_benchmark(root, "3DMatch")
    scene = next(s for s in bench.scenes if s.name == scene_name)
    common = settings(sensor, motion)
    ids = sorted(set(scene.fragment_ids()) | _other_ids(root, scene.name))
    surface = frags = poses = None
    made = []
    for copy in range(rescans):
        name = f"{scene.name}.rescan{copy}"
        meta = {"kind": "rescan", "source_scene": scene.name, "copy": copy, "seed": seed, **common}
        tag = _settings_tag(meta)
        if _done(out, name, tag):
            write_information(out, name)  # a scene made before gt.info was written gets it
            made.append((json.loads((out / "fragments" / name / "scene.json").read_text()), ""))
            continue
        t0 = time.perf_counter()
        if frags is None:  # read once for all of the scene's copies
            frags = [bench.load_fragment(scene, k) for k in ids]
            poses = [bench.fragment_pose(scene, k) for k in ids]
        if any(p is None for p in poses):
            raise InputError(f"{scene.name}: re-scanning needs every fragment's world pose (cloud_bin_K.info.txt)")
        if surface is None:
            surface = _surface(out, scene.name, frags, poses)
        res = rescan(frags, poses, scene_seed(seed, name), sensor, motion, surface=surface)
        counts = write_layout(out, name, res, {**meta, "settings_tag": tag,
                                               "seconds": round(time.perf_counter() - t0, 1)})
        made.append(({**meta, **counts}, f"{name}: {counts} ({time.perf_counter() - t0:.0f} s)"))
    return made


def _room_task(r: int, seed: int, rooms_fragments: int, out: str, sensor: Sensor,
               motion: Handheld) -> list[tuple[dict, str]]:
    """One procedural room: [(summary, log line; "" when found made)]."""
    out = Path(out)
    name = f"procedural-room-{r:03d}"
    meta = {"kind": "room", "source_scene": None, "room": r, "seed": seed, "fragments_asked": rooms_fragments,
            **settings(sensor, motion)}
    tag = _settings_tag(meta)
    if _done(out, name, tag):
        write_information(out, name)
        return [(json.loads((out / "fragments" / name / "scene.json").read_text()), "")]
    t0 = time.perf_counter()
    s = scene_seed(seed, name)
    vertices, triangles, layout = make_room_mesh(s)
    rng = np.random.default_rng(s + 1)
    starts = room_path(layout, rooms_fragments, rng)
    res = scan_scene(raycasting_scene(vertices, triangles), starts, seed=int(rng.integers(1 << 31)),
                     sensor=sensor, motion=motion)
    counts = write_layout(out, name, res, {**meta, "layout": layout, "settings_tag": tag,
                                           "seconds": round(time.perf_counter() - t0, 1)})
    return [({**meta, **counts}, f"{name}: {counts} ({time.perf_counter() - t0:.0f} s)")]


def _other_ids(root: Path, scene: str) -> set[int]:
    """Fragment ids the 3DLoMatch pairs of ``scene`` name (beside the 3DMatch ones)."""
    try:
        lo = load_benchmark(root, "3DLoMatch")
    except InputError:
        return set()
    return {k for s in lo.scenes if s.name == scene for k in s.fragment_ids()}


def _surface(out: Path, name: str, frags, poses):
    """The fused surface of a real scene, made once and kept under ``out/surfaces``."""
    path = out / SURFACE_CACHE / f"{name}.npz"
    if path.exists():
        with np.load(path) as f:
            return f["vertices"], f["triangles"]
    vertices, triangles = fused_surface(frags, poses)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, vertices=vertices.astype(np.float32), triangles=triangles.astype(np.int32))
    with np.load(path) as f:  # the stored (float32) mesh, so that a rerun scans the same one
        return f["vertices"], f["triangles"]
