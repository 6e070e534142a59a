"""Issue 41's pairwise figure: among confident registrations, how many are gross failures.

The RR pairs of the fold models' records (``benchmarks/folds.py``: each development scene
registered by the fold model that held it out, ``--refine icp``), each scene's confidences
predicted by the model fitted on the other scenes (``fit_confidence.leave_scene_out``, the
shipped features, no negatives of other scenes or without overlap: those need registering;
``fit_confidence.py``'s report counts them). At the shipped threshold: precision and recall by
the RR test, and the wrong confident registrations split into near misses (at most 10 degrees
and 0.5 m from the truth) and gross failures (beyond either), pooled and by scene. The same with
the shipped model itself (fitted on these pairs: in-sample, for comparison), and with the
confidence each record was judged by when it was registered (``as_recorded``: e.g. a model
fitted on one network's registrations, judging two networks' ones).

    python benchmarks/screens/confidence_gross.py --data ../shared/data/3dmatch_test_predator \
        --pairs benchmarks/results/folds/0502bb83c7e6/*.seed0.jsonl.gz \
        --out benchmarks/screens/results/confidence_gross_2026-12-23.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: common.py, fit_confidence.py
from common import write_report  # noqa: E402
from fit_confidence import VOXEL, _records, leave_scene_out  # noqa: E402
from yoho.confidence import FEATURES, Evidence, feature_vector, shipped_model  # noqa: E402
from yoho.errors import InputError  # noqa: E402
from yoho.io import check_writable  # noqa: E402

GROSS = (10.0, 0.5)
"""Degrees, metres: a wrong registration beyond either is a gross failure (issue 41)."""


def rows_of(paths: list[str], method: str = "yoho-o") -> list[dict]:
    """The RR pairs of the records files that carry their evidence: scene, label (RR test after
    ICP), rotation and translation errors, feature vector (``yoho.confidence.FEATURES``)."""
    rows = []
    for path in paths:
        for r in _records(path):
            if r.get("method") != method or "success" not in r or "evidence" not in r:
                continue
            rows.append({"scene": r["scene"], "label": int(r["success"]), "rre": float(r["RRE_deg"]),
                         "rte": float(r["RTE_m"]), "recorded": float(r.get("confidence", np.nan)),
                         "x": feature_vector(Evidence(**r["evidence"]), VOXEL, FEATURES)})
    return rows


def split(called: np.ndarray, rows: list[dict]) -> dict:
    """Precision, recall and the confident wrong ones as near misses and gross failures."""
    y = np.array([r["label"] for r in rows], dtype=bool)
    gross = np.array([not r["label"] and (r["rre"] > GROSS[0] or r["rte"] > GROSS[1]) for r in rows])
    near = ~y & ~gross
    n = int(called.sum())
    return {"pairs": len(rows), "right": int(y.sum()), "confident": n,
            "precision": float((called & y).sum() / n) if n else float("nan"),
            "recall": float((called & y).sum() / y.sum()) if y.any() else float("nan"),
            "near_misses": int((called & near).sum()), "gross": int((called & gross).sum()),
            "gross_share": float((called & gross).sum() / n) if n else float("nan")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="the 3DMatch-layout root the records were scored on")
    ap.add_argument("--pairs", nargs="+", required=True, help="benchmarks/folds.py records files (.jsonl.gz)")
    ap.add_argument("--threshold", type=float, default=None, help="default: the shipped model's")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    try:
        check_writable(args.out, "--out", make_parent=True)
        missing = [p for p in args.pairs if not Path(p).is_file()]
        if missing:
            raise InputError(f"--pairs: no such file: {missing[0]}")
    except InputError as exc:
        ap.error(str(exc))
    rows = rows_of(args.pairs)
    if len({r["scene"] for r in rows}) < 2:
        ap.error("--pairs: the records hold fewer than two scenes with evidence; leaving one out needs two")
    model = shipped_model()
    t = model.threshold if args.threshold is None else args.threshold
    x = np.stack([r["x"] for r in rows])
    y = np.array([r["label"] for r in rows])
    scene = np.array([r["scene"] for r in rows])
    held = leave_scene_out(x, y, scene, FEATURES)
    ok = np.isfinite(held)
    shipped = model.predict(x)
    report = {"threshold": t, "gross_limits": {"rre_deg": GROSS[0], "rte_m": GROSS[1]}, "pairs_files": args.pairs,
              "held_out": split(held[ok] >= t, [r for r, k in zip(rows, ok) if k]),
              "held_out_by_scene": {s: split(held[scene == s] >= t, [r for r in rows if r["scene"] == s])
                                    for s in sorted(set(scene.tolist()))},
              "shipped_in_sample": split(shipped >= t, rows)}
    recorded = np.array([r["recorded"] for r in rows])
    if np.isfinite(recorded).all():  # the confidence the registrations were judged by when they were made
        report["as_recorded"] = split(recorded >= t, rows)
    for name in [n for n in ("held_out", "shipped_in_sample", "as_recorded") if n in report]:
        d = report[name]
        print(f"{name}: {d['confident']} confident of {d['pairs']} (right {d['right']}): precision {d['precision']:.3f}, "
              f"recall {d['recall']:.3f}; wrong: {d['near_misses']} near misses, {d['gross']} gross "
              f"({100 * d['gross_share']:.1f} % of the confident)")
    for s, d in report["held_out_by_scene"].items():
        print(f"  {s}: precision {d['precision']:.3f}, recall {d['recall']:.3f}, near {d['near_misses']}, "
              f"gross {d['gross']} of {d['confident']}")
    write_report(args.out, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
