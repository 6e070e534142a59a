"""The two-descriptor screen (benchmarks/screens/two_descriptors.py)."""
import json
import sys
from pathlib import Path

import pytest

from conftest import make_tiny_benchmark

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks" / "screens"))
pytest.importorskip("torch")  # folds.py, whose figures the screen shares, imports the training
import two_descriptors  # noqa: E402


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
    for bad, said in ((["--scene", "nowhere", "--out", str(out)], "not a scene"),
                      (["--scene", "synthetic-room", "--out", "/proc/x/y.json"], "--out")):
        with pytest.raises(SystemExit):  # before any work
            two_descriptors.main(["--data", str(data), "--weights", weights, "--second-weights", weights, *bad])
        assert said in capsys.readouterr().err


def test_baseline_records_of_another_seed_or_no_header_are_refused(tmp_path, capsys):
    import gzip
    data = tmp_path / "data"
    make_tiny_benchmark(data)
    weights = str(ROOT / "src" / "yoho" / "weights" / "yoho_pn.npz")
    other_seed, headless = tmp_path / "seed1.jsonl.gz", tmp_path / "headless.jsonl.gz"
    with gzip.open(other_seed, "wt") as fh:
        fh.write(json.dumps({"weights_sha1": "x", "scene": "synthetic-room", "seed": 1}) + "\n")
    with gzip.open(headless, "wt") as fh:
        fh.write(json.dumps({"scene": "synthetic-room", "seed": 0, "i": 0, "j": 1}) + "\n")
    for path, said in ((other_seed, "seed 1, not of synthetic-room seed 0"), (headless, "no header")):
        with pytest.raises(SystemExit):  # before any registration
            two_descriptors.main(["--data", str(data), "--scene", "synthetic-room", "--weights", weights,
                                  "--second-weights", weights, "--baseline", f"old={path}",
                                  "--out", str(tmp_path / "r.json")])
        assert said in capsys.readouterr().err
