"""Re-solve kept multiview registrations and say what limits each scene (no registration).

Reads the registrations ``benchmarks/multiview.py --pairs-dir DIR`` kept, re-assesses their
confidence with today's model, solves the pose graph with today's rules
(``yoho.multiway.place_scans``, with the free-space test unless ``--no-free-space``) and
prints per scene: the scans placed and the components, the multiview RR of both benchmarks
(as multiview.py scores it), the registrations counted right against the fragments' recorded
poses (within 5 degrees and 0.2 m) by confidence, the components that the right registrations
alone form (the ceiling of the largest component) and, per component, the scans whose pose is
wrong against the recorded poses (a group joined turned shows as a run of ~180-degree
errors). To compare two versions of the rules, run it from both commits on the same DIR.

    python benchmarks/screens/multiview_solve.py --data ../shared/data/3dmatch_test_predator \
        --pairs-dir /tmp/mv2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: multiview.py
from multiview import score_pairs  # noqa: E402
from yoho.confidence import Evidence, assess  # noqa: E402
from yoho.datasets import BENCHMARKS, load_benchmark  # noqa: E402
from yoho.geometry import invert_transform, transform_errors  # noqa: E402
from yoho.multiway import PairRecord, place_scans  # noqa: E402
from yoho.pipeline import REFERENCE_VOXEL  # noqa: E402

RIGHT = (5.0, 0.2)  # degrees, metres


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="the 3DMatch-layout root the registrations came from")
    ap.add_argument("--pairs-dir", required=True, help="multiview.py --pairs-dir")
    ap.add_argument("--no-free-space", action="store_true", help="solve without the free-space test")
    args = ap.parse_args(argv)
    benches = {b: load_benchmark(args.data, b) for b in BENCHMARKS}
    files = sorted(Path(args.pairs_dir).glob("*.json"))
    if not files:
        ap.error(f"{args.pairs_dir}: no kept registrations (*.json)")
    for path in files:
        kept = json.loads(path.read_text())
        name, ids = kept["scene"], kept["fragments"]
        scene = next(s for s in benches["3DMatch"].scenes if s.name == name)
        pairs = [PairRecord.from_dict(p) for p in kept["pairs"]]
        for p in pairs:
            verdict = assess(Evidence(**p.evidence), REFERENCE_VOXEL)
            p.confidence, p.confident = verdict.confidence, verdict.confident
        truth = [benches["3DMatch"].fragment_pose(scene, k) for k in ids]
        right = np.array([all(np.array(transform_errors(p.T_a_b, invert_transform(truth[p.a]) @ truth[p.b])) < RIGHT)
                          for p in pairs])
        conf = np.array([p.confidence for p in pairs])
        n = len(ids)
        clouds = [benches["3DMatch"].load_fragment(scene, k) for k in ids]
        res = place_scans(clouds, pairs, REFERENCE_VOXEL, free_space=not args.no_free_space)
        rr = {}
        for b in BENCHMARKS:
            view = type("One", (), {"scenes": [s for s in benches[b].scenes if s.name == name],
                                    "pair_ground_truth": benches[b].pair_ground_truth})
            s = score_pairs(res, ids, view)
            rr[b] = f"{s['RR']:.3f} (lost {s['lost_unplaced']} unplaced + {s['lost_split']} split)"
        adj = np.zeros((n, n))
        for p, r in zip(pairs, right):
            if r:
                adj[p.a, p.b] = adj[p.b, p.a] = 1
        ceiling = sorted(np.bincount(connected_components(csr_matrix(adj), directed=False)[1]), reverse=True)
        print(f"{name}: {n} scans, placed {np.mean([c == 0 for c in res.component]):.2f} in the scene, "
              f"{len(res.anchors)} components; multiview RR 3DMatch {rr['3DMatch']}, 3DLoMatch {rr['3DLoMatch']}")
        print(f"  registrations right / all: {right.sum()} / {len(pairs)}; right by confidence >= 0.8 / 0.5-0.8 / < 0.5: "
              f"{(right & (conf >= .8)).sum()} / {(right & (conf >= .5) & (conf < .8)).sum()} / {(right & (conf < .5)).sum()}; "
              f"wrong >= 0.8 / 0.5-0.8: {(~right & (conf >= .8)).sum()} / {(~right & (conf >= .5) & (conf < .8)).sum()}")
        print(f"  groups the right registrations form (the ceiling): {[int(c) for c in ceiling if c > 1]}")
        for c, anchor in enumerate(res.anchors):
            members = [k for k in range(n) if res.component[k] == c]
            wrong = []
            for k in members:
                rre, rte = transform_errors(res.T_component_scan[k], invert_transform(truth[anchor]) @ truth[k])
                if rre > RIGHT[0] or rte > RIGHT[1]:
                    wrong.append(f"{k} ({rre:.0f} deg, {rte:.2f} m)")
            print(f"  component {c} (anchor {anchor}, {len(members)} scans): wrong against the recorded poses: "
                  f"{', '.join(wrong) or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
