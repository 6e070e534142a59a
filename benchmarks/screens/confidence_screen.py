"""Screen of confidence models on cached rows, by the nested leave-one-scene-out protocol.

Reads the labelled feature rows that ``benchmarks/fit_confidence.py --rows FILE`` caches (the
folds' RR pairs with every evidence feature, and each scene's non-overlapping and other-scene
negatives) and scores each candidate as a user on a new scene would meet it: fitted on the
other scenes, its threshold chosen where those scenes' own leave-one-out predictions first
reach the target precision (:func:`fit_confidence.nested_threshold`). Prints, per candidate,
the pooled precision and recall of ``confident``, the other-scene and non-overlapping pairs
called confident, and how many of the confident wrong RR pairs are near misses (rotation
error under 10 degrees). Writes JSON.

    python benchmarks/screens/confidence_screen.py --rows /tmp/conf/rows.json.gz --out /tmp/conf/screen.json

With ``--generated-rows`` (fit_confidence.py rows of pairs of generated scenes, whose poses are
exact) and ``--generated`` (their make-scenes folder), some candidates are fitted again with
those rows added: they only train, and a re-scan stays out of its real scene's folds.
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from itertools import combinations
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from fit_confidence import nested_threshold  # noqa: E402
from yoho.confidence import FEATURES, shipped_model  # noqa: E402
from yoho.errors import InputError  # noqa: E402
from yoho.io import check_writable  # noqa: E402

SHIPPED_EIGHT = tuple(shipped_model().features)  # the features of weights/confidence.json
ELEVEN = tuple(f for f in FEATURES if f != "log_conditioning")  # the eight and the geometric three
NEAR_MISS_DEG = 10.0


def _columns(names: tuple[str, ...]) -> list[int]:
    return [FEATURES.index(n) for n in names]


def design(x: np.ndarray, names: tuple[str, ...], interactions: bool = False) -> tuple[np.ndarray, tuple[str, ...]]:
    """The candidate's design matrix (N, F'): the named feature columns of ``x`` (N, <= len(FEATURES)), and
    with ``interactions`` every pairwise product of their values standardised over all rows
    (no labels used, so no held-out label leaks; not-measured
    entries count as the column mean, as :func:`yoho.confidence.fit` treats them)."""
    cols = x[:, _columns(names)]
    if not interactions:
        return cols, names
    mean = np.nanmean(cols, axis=0)
    scale = np.nanstd(cols, axis=0) + 1e-9
    z = np.where(np.isfinite(cols), (cols - mean) / scale, 0.0)
    pairs = list(combinations(range(len(names)), 2))
    extra = np.stack([z[:, a] * z[:, b] for a, b in pairs], axis=1)
    return np.hstack([cols, extra]), names + tuple(f"{names[a]}*{names[b]}" for a, b in pairs)


CANDIDATES = {
    "the shipped model's eight features, refitted": dict(names=SHIPPED_EIGHT),
    "eleven (the geometric refit)": dict(names=ELEVEN),
    "eleven, l2 1e-1": dict(names=ELEVEN, l2=1e-1),
    "eleven + pairwise products, l2 1e-1": dict(names=ELEVEN, interactions=True, l2=1e-1),
    "eleven + pairwise products, l2 1": dict(names=ELEVEN, interactions=True, l2=1.0),
    "eleven, positives' scenes only (no negatives in the fit)": dict(names=ELEVEN, no_negatives=True),
    "twelve (+ the overlap conditioning)": dict(names=FEATURES),
    "twelve, l2 1e-1": dict(names=FEATURES, l2=1e-1),
}
# beside these with --generated-rows: the same fits with the generated scenes' rows added
WITH_GENERATED = ("the shipped model's eight features, refitted", "eleven (the geometric refit)", "eleven, l2 1e-1")


def generated_homes(folder: Path) -> dict[str, str]:
    """{generated scene: the real scene it re-scans, or "" for a procedural room} from the
    ``scene.json`` cards of a ``yoho make-scenes`` folder."""
    cards = {p.parent.name: json.loads(p.read_text()) for p in sorted(Path(folder).glob("fragments/*/scene.json"))}
    if not cards:
        raise ValueError(f"{folder}: not a yoho make-scenes folder (no fragments/*/scene.json)")
    return {name: card.get("source_scene") or "" for name, card in cards.items()}


def score(rows: list[dict], names: tuple[str, ...], target: float, interactions: bool = False,
          l2: float = 1e-2, no_negatives: bool = False, extra: list[dict] | None = None,
          home_of: dict[str, str] | None = None) -> dict:
    """The nested figures of one candidate over ``rows``. ``extra``: rows of generated scenes
    that only train (never scored), each staying out of the folds of its scene's ``home_of``
    (the real scene a re-scan re-scans; "" for a procedural room: it trains every fold)."""
    extra = extra or []
    home = np.array([r["scene"] for r in rows] + [home_of[r["scene"]] for r in extra])
    rows = rows + extra
    width = min(len(r["x"]) for r in rows)  # rows made before a feature existed lack its column
    x_all = np.array([r["x"][:width] for r in rows], dtype=np.float64)
    y = np.array([r["label"] for r in rows])
    scene_of = np.array([r["scene"] for r in rows])
    kind = np.array([r["kind"] for r in rows])
    rre = np.array([np.nan if r.get("rre_deg") is None else r["rre_deg"] for r in rows])
    x, feats = design(x_all, names, interactions)
    keep = np.isin(kind, ["3DMatch", "3DLoMatch"]) if no_negatives else np.ones(len(y), dtype=bool)
    nested, called = nested_threshold(x, y, scene_of, feats, target, l2, trains=keep, home=home)
    real = home == scene_of
    rr = np.isin(kind, ["3DMatch", "3DLoMatch"]) & real
    kind = np.where(real, kind, "")  # the generated rows' kinds are not reported
    wrong = called & rr & (y == 0)
    out = {"precision_rr": float((called & rr & (y == 1)).sum() / max((called & rr).sum(), 1)),
           "recall_rr": float((called & rr & (y == 1)).sum() / max((rr & (y == 1)).sum(), 1)),
           "confident_wrong_rr": int(wrong.sum()),
           "of_which_near_misses": int((wrong & (rre < NEAR_MISS_DEG)).sum()),
           "thresholds": {s: v["threshold"] for s, v in nested["by_scene"].items()},
           "by_scene": nested["by_scene"]}
    for k in sorted(set(kind) - {"3DMatch", "3DLoMatch", ""}):
        out[f"{k} confident"] = f"{int(called[kind == k].sum())} of {int((kind == k).sum())}"
    if not no_negatives:
        out["precision_all"], out["recall_all"] = nested["precision"], nested["recall"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", required=True, help="fit_confidence.py --rows cache (.json.gz)")
    ap.add_argument("--target-precision", type=float, default=0.95)
    ap.add_argument("--generated-rows", default=None,
                    help="fit_confidence.py --rows cache of pairs of generated scenes (fit_confidence.py --data "
                         "on the make-scenes folder): they only train, beside the real rows")
    ap.add_argument("--generated", default=None, help="the yoho make-scenes folder those rows come from")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    if (args.generated_rows is None) != (args.generated is None):
        ap.error("--generated-rows and --generated go together")
    try:  # the report's path, before the fits
        check_writable(args.out, "--out")
    except InputError as exc:
        ap.error(str(exc))
    for flag, path in (("--rows", args.rows), ("--generated-rows", args.generated_rows)):
        if path and not Path(path).is_file():
            ap.error(f"{flag} {path}: not found (make it with benchmarks/fit_confidence.py --rows)")
    with gzip.open(args.rows, "rt") as fh:
        rows = json.load(fh)["rows"]
    candidates = dict(CANDIDATES)
    extra, home_of = [], {}
    if args.generated_rows:
        with gzip.open(args.generated_rows, "rt") as fh:
            extra = json.load(fh)["rows"]
        try:
            home_of = generated_homes(Path(args.generated))
        except ValueError as exc:
            ap.error(f"--generated: {exc}")
        unknown = sorted({r["scene"] for r in extra} - set(home_of))
        if unknown or {r["scene"] for r in extra} & {r["scene"] for r in rows}:
            ap.error(f"--generated-rows: scenes {', '.join(unknown) or 'also among --rows'} are not generated "
                     f"scenes of {args.generated}")
        for name in WITH_GENERATED:
            candidates[f"{name}, with the generated scenes' rows"] = {**CANDIDATES[name], "extra": extra,
                                                                        "home_of": home_of}
    report = {"rows": args.rows, "n": len(rows), "generated_rows": args.generated_rows, "n_generated": len(extra),
              "target_precision": args.target_precision, "candidates": {}}
    for name, spec in candidates.items():
        width = min(len(r["x"]) for r in rows + spec.get("extra", []))
        if max(_columns(spec["names"])) >= width:
            print(f"{name}: skipped (rows made before {FEATURES[width]} existed; make them again)")
            continue
        res = score(rows, target=args.target_precision, **spec)
        report["candidates"][name] = res
        negatives = ", ".join(f"{k} {v}" for k, v in res.items() if k.endswith("confident"))
        print(f"{name}: RR pairs precision {res['precision_rr']:.3f} recall {res['recall_rr']:.3f}; "
              f"confident wrong {res['confident_wrong_rr']} ({res['of_which_near_misses']} near misses); {negatives}; "
              f"thresholds {res['thresholds']}")
    Path(args.out).write_text(json.dumps(report, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
