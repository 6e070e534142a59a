"""TOML configuration: file defaults, command-line overrides, clear errors, dump-config."""

import json

import numpy as np
import pytest

from yoho.cli import main


def test_file_sets_defaults_and_the_command_line_overrides(tmp_path, capsys):
    cfg = tmp_path / "yoho.toml"
    cfg.write_text('[register]\nmethod = "yoho-c"\nvoxel-size = "auto"\niters = 300\n'
                   '[benchmark]\ndata = "/somewhere"\nkeypoints = 2500\n')
    assert main(["--config", str(cfg), "dump-config"]) == 0
    out = capsys.readouterr().out
    assert 'method = "yoho-c"' in out and 'voxel_size = "auto"' in out and "iters = 300" in out
    assert "keypoints = 2500" in out and 'data = "/somewhere"' in out
    import tomllib

    parsed = tomllib.loads(out)  # the dump is itself a valid config
    assert parsed["register"]["iters"] == 300 and parsed["merge"]["refine"] == "icp"


def test_cli_wins_over_the_file(tmp_path, capsys):
    from yoho.io import write_ply
    from yoho.synthetic import example_pair

    ex = example_pair(seed=0)
    write_ply(tmp_path / "s.ply", ex.source)
    write_ply(tmp_path / "t.ply", ex.target)
    cfg = tmp_path / "yoho.toml"
    cfg.write_text('[register]\nrefine = "none"\niters = 200\n')
    assert main(["--config", str(cfg), "register", str(tmp_path / "s.ply"), str(tmp_path / "t.ply"),
                 "--json", "--refine", "icp"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["refine"] == "icp"  # the command line
    assert np.isfinite(out["confidence"])


@pytest.mark.parametrize("text, match", [
    ('[register]\nvoxel_sise = 0.1\n', "no option 'voxel_sise'"),
    ('[regsiter]\nmethod = "yoho-c"\n', r"unknown section \[regsiter\]"),
    ('[register]\nrefine = "gicp"\n', "choose from"),
    ('[register]\nvoxel_size = "big"\n', "voxel_size"),
    ('[register\n', "not valid TOML"),
])
def test_bad_config_files_get_one_line_errors(tmp_path, capsys, text, match):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    assert main(["--config", str(cfg), "dump-config"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    import re

    assert re.search(match, err), err


def test_missing_config_file(tmp_path, capsys):
    assert main(["--config", str(tmp_path / "nope.toml"), "dump-config"]) == 2
    assert "config file not found" in capsys.readouterr().err
