"""The evidence suite's own logic (benchmarks/suite.py, benchmarks/evidence/): folds, report, rows."""

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from evidence import SECTIONS  # noqa: E402
from evidence.harness import MAIN_ROWS, held_out_scene, make_folds, row_label  # noqa: E402
from evidence.report import MARK_BEGIN, MARK_END, render, write_report  # noqa: E402
from evidence.robustness import top1  # noqa: E402

MIT_LAB = "sun3d-mit_lab_hj-lab_hj_tea_nov_2_2012_scan1_erika"
FOLD_WEIGHTS = str(next((ROOT / "benchmarks" / "weights" / "folds").glob(f"*/{MIT_LAB}.npz")))


def test_weights_score_the_scene_their_training_held_out():
    assert held_out_scene(FOLD_WEIGHTS) == MIT_LAB
    (fold,) = make_folds([FOLD_WEIGHTS], ["kitchen", MIT_LAB])
    assert fold.scene == MIT_LAB and fold.held_out
    # Data without that scene: the weights are scored on every scene, marked as not held out.
    (fold,) = make_folds([FOLD_WEIGHTS], ["kitchen"])
    assert fold.scene is None and not fold.held_out


def test_scenes_pick_the_held_out_scenes_in_the_data_order_and_refuse_unknown_ones():
    from suite import pick_scenes

    from yoho.errors import InputError

    found = ["kitchen", "home", MIT_LAB]
    assert pick_scenes(found, None) == found
    assert pick_scenes(found, [MIT_LAB, "kitchen"]) == ["kitchen", MIT_LAB]
    with pytest.raises(InputError, match="office not in the data"):
        pick_scenes(found, ["kitchen", "office"])


def test_report_replaces_only_its_own_block(tmp_path):
    path = tmp_path / "RESULTS.md"
    path.write_text("# Results\n\nhand-written\n")
    write_report(path, "first run\n", standalone=False)
    write_report(path, "second run\n", standalone=False)
    text = path.read_text()
    assert text.startswith("# Results\n\nhand-written\n")
    assert "second run" in text and "first run" not in text
    assert text.count(MARK_BEGIN) == 1 and text.count(MARK_END) == 1
    path.write_text(text + "\nafter the block\n")
    write_report(path, "third\n", standalone=False)
    assert path.read_text().endswith("after the block\n") and "third" in path.read_text()


def test_top1_counts_partners_found_first(rng):
    d = rng.normal(size=(50, 8))
    assert top1(d, d) == 1.0
    noisy = d + rng.normal(scale=10.0, size=d.shape)
    assert top1(noisy, d) < 0.3
    assert top1(d[::-1], d) == 0.0  # every row's own partner sits elsewhere


def test_every_section_renders_its_own_part_only():
    meta = {"command": "suite", "version": "0", "date": "today", "wall_s": 60.0, "quick": True,
            "folds": [{"weights": "w.npz", "scene": None}], "seeds": [0], "rotated_seeds": 1, "max_pairs": 6,
            "figures_dir": "figs", "samples": [1000], "results_dir": "out"}
    cell = {"FMR": 0.9, "IR": 0.25, "RR": 0.5}
    main = {f"{name} {iters}|{bench}|{variant}": cell for name, iters in MAIN_ROWS
            for bench in ("3DMatch", "3DLoMatch") for variant in ("origin", "rotated")}
    text = render({"meta": meta, "main": main}, SECTIONS)
    assert "### Main table" in text and "### Runtime" not in text
    assert "| kiss-matcher | 0.900 / 0.250 / **0.500** |" in text
    assert "| yoho-o 1k |" in text and "| yoho descriptor + ransac 50k |" in text


def test_row_labels():
    assert row_label("yoho-o", 100) == "yoho-o 100"
    assert row_label("fpfh-ransac", 50_000) == "fpfh-ransac 50k"
    assert row_label("kiss-matcher", None) == "kiss-matcher"
