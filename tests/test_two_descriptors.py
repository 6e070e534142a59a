"""The two-descriptor screen (benchmarks/screens/two_descriptors.py)."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import make_tiny_benchmark

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks" / "screens"))
pytest.importorskip("torch")  # folds.py, whose figures the screen shares, imports the training
import two_descriptors  # noqa: E402


def test_merged_matches_keep_the_first_set_then_the_second_sets_new_ones():
    first = np.array([[0, 1], [2, 3]])
    second = np.array([[2, 3], [4, 5], [0, 2]])
    corr, from_second = two_descriptors.merged_matches(first, second)
    assert corr.tolist() == [[0, 1], [2, 3], [4, 5], [0, 2]]
    assert from_second.tolist() == [False, False, True, True]
    corr, from_second = two_descriptors.merged_matches(np.zeros((0, 2), np.int64), second)
    assert corr.tolist() == second.tolist() and from_second.all()


def test_one_network_twice_adds_no_match_and_registers_as_it_alone(tmp_path, capsys):
    data = tmp_path / "data"
    make_tiny_benchmark(data)
    weights = str(ROOT / "src" / "yoho" / "weights" / "yoho_pn.npz")
    out = tmp_path / "report.json"
    assert two_descriptors.main(["--data", str(data), "--scene", "synthetic-room", "--weights", weights,
                                 "--second-weights", weights, "--workers", "1", "--bootstrap", "100",
                                 "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["matches_second_median"] == 0  # every second-set match is one of the first's
    fig = report["two_descriptors"]["3DMatch"]
    assert fig["n_pairs"] > 0 and 0 <= fig["RR"] <= 1 and 0 <= fig["FMR"] <= 1
    assert set(report["plain_pick_RR"]) == {"3DMatch", "3DLoMatch"}
    with pytest.raises(SystemExit):
        two_descriptors.main(["--data", str(data), "--scene", "synthetic-room", "--weights", weights,
                              "--second-weights", str(tmp_path / "none.npz"), "--out", str(out)])
    assert "no such file" in capsys.readouterr().err
