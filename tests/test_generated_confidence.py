"""benchmarks/screens/generated_confidence_pairs.py: which generated pairs, with which model."""

import json
import sys
from pathlib import Path

import numpy as np

from yoho.datasets import load_benchmark
from yoho.geometry import make_transform
from yoho.train.scanner import ScanResult, write_layout

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "screens"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import generated_confidence_pairs as gcp  # noqa: E402


def _scene(root: Path, name: str, source: str | None, n: int = 6) -> None:
    """A made scene of ``n`` overlapping fragments of one plane-and-box, each shifted 5 cm."""
    rng = np.random.default_rng(len(name))
    world = np.concatenate([np.c_[rng.uniform(0, 2, (4000, 2)), np.zeros(4000)],
                            np.c_[rng.uniform(0.5, 1.0, (1500, 2)), rng.uniform(0, 0.5, 1500)]])
    poses = [make_transform(np.eye(3), [0.05 * k, 0.0, 0.0]) for k in range(n)]
    frags = [world - pose[:3, 3] for pose in poses]
    pairs = [(i, j, 0.9 - 0.1 * (j - i)) for i in range(n) for j in range(i + 1, n)]
    write_layout(root, name, ScanResult(frags, poses, pairs), {"kind": "room" if source is None else "rescan",
                                                               "source_scene": source})


def test_one_copy_of_each_rescan_and_every_room():
    homes = {"k.rescan0": "k", "k.rescan1": "k", "h.rescan1": "h", "h.rescan0": "h", "procedural-room-000": "",
             "procedural-room-001": ""}
    assert gcp.one_copy_each(homes) == {"k.rescan0", "h.rescan0", "procedural-room-000", "procedural-room-001"}


def test_rescans_go_to_the_model_that_held_out_their_scene_and_rooms_take_turns():
    homes = {"k.rescan0": "k", "h.rescan0": "h", "z.rescan0": "z", "room-0": "", "room-1": "", "room-2": ""}
    got = gcp.assign_models(homes, {"h": "H.npz", "k": "K.npz"})
    assert got == {"H.npz": ["h.rescan0", "room-0", "room-2"], "K.npz": ["k.rescan0", "room-1"]}  # z: no model


def test_the_subset_keeps_strided_rr_pairs_with_their_blocks(tmp_path):
    made = tmp_path / "scenes"
    _scene(made, "k.rescan0", "k")
    _scene(made, "k.rescan1", "k")
    _scene(made, "procedural-room-000", None)
    homes = {"k.rescan0": "k", "k.rescan1": "k", "procedural-room-000": ""}
    kept = gcp.write_subset(made, tmp_path / "subset", 3, gcp.one_copy_each(homes))
    assert kept == {"k.rescan0": 3, "procedural-room-000": 3}  # all 3DMatch here (overlap > 0.3)
    bench = load_benchmark(tmp_path / "subset", "3DMatch")
    full = {s.name: s for s in load_benchmark(made, "3DMatch").scenes}
    for scene in bench.scenes:
        rr = [p for p in full[scene.name].pairs if p.j - p.i > 1]
        assert [(p.i, p.j) for p in scene.pairs] == [(p.i, p.j) for p in gcp.strided(rr, 3)]
        for p, q in zip(scene.pairs, gcp.strided(rr, 3)):
            np.testing.assert_allclose(p.information, q.information, rtol=1e-7)
        assert len(bench.load_fragment(scene, scene.pairs[0].j)) > 0  # through the link
    for info in made.glob("benchmarks/*/*/gt.info"):
        info.unlink()
    try:
        gcp.write_subset(made, tmp_path / "again", 3, {"procedural-room-000"})
    except gcp.InputError as exc:
        assert "no gt.info" in str(exc)
    else:
        raise AssertionError("a scene without gt.info must be refused")


def test_strided_spreads_and_keeps_order():
    assert gcp.strided(list(range(10)), 4) == [0, 2, 5, 7]
    assert gcp.strided([1, 2], 5) == [1, 2]
    assert json.dumps(gcp.strided([], 3)) == "[]"
