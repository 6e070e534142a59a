"""The evidence suite's own logic (benchmarks/suite.py): folds, report markers, matching score."""

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import suite  # noqa: E402

FOLD_WEIGHTS = str(ROOT / "benchmarks" / "weights" / "yoho_pn_val_mit_lab.npz")
MIT_LAB = "sun3d-mit_lab_hj-lab_hj_tea_nov_2_2012_scan1_erika"


def test_weights_score_the_scene_their_training_held_out():
    assert suite.held_out_scene(FOLD_WEIGHTS) == MIT_LAB
    (fold,) = suite.make_folds([FOLD_WEIGHTS], ["kitchen", MIT_LAB])
    assert fold.scene == MIT_LAB and fold.held_out
    # Data without that scene: the weights are scored on every scene, marked as not held out.
    (fold,) = suite.make_folds([FOLD_WEIGHTS], ["kitchen"])
    assert fold.scene is None and not fold.held_out


def test_report_replaces_only_its_own_block(tmp_path):
    path = tmp_path / "RESULTS.md"
    path.write_text("# Results\n\nhand-written\n")
    suite.write_report(path, "first run\n", standalone=False)
    suite.write_report(path, "second run\n", standalone=False)
    text = path.read_text()
    assert text.startswith("# Results\n\nhand-written\n")
    assert "second run" in text and "first run" not in text
    assert text.count(suite.MARK_BEGIN) == 1 and text.count(suite.MARK_END) == 1
    path.write_text(text + "\nafter the block\n")
    suite.write_report(path, "third\n", standalone=False)
    assert path.read_text().endswith("after the block\n") and "third" in path.read_text()


def test_top1_counts_partners_found_first(rng):
    d = rng.normal(size=(50, 8))
    assert suite._top1(d, d) == 1.0
    noisy = d + rng.normal(scale=10.0, size=d.shape)
    assert suite._top1(noisy, d) < 0.3
    assert suite._top1(d[::-1], d) == 0.0  # every row's own partner sits elsewhere
