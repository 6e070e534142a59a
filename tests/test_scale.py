"""``--voxel-size auto``: the voxel size from the data's extent and spacing."""

from pathlib import Path

import numpy as np
import pytest

from yoho.errors import InputError
from yoho.pipeline import resolve_voxel_size
from yoho.pointops import auto_voxel_size
from yoho.synthetic import example_pair

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
needs_data = pytest.mark.skipif(not DATA.exists(), reason="needs ../shared/data")


def test_scales_with_the_units():
    ex = example_pair(seed=0)
    v = auto_voxel_size([ex.source, ex.target])
    assert 0.01 < v < 0.06
    assert auto_voxel_size([ex.source * 1000, ex.target * 1000]) == pytest.approx(1000 * v, rel=0.05)


def test_explicit_value_wins_and_bad_values_are_refused():
    ex = example_pair(seed=0)
    assert resolve_voxel_size(0.05, [ex.source]) == 0.05
    with pytest.raises(InputError, match="positive"):
        resolve_voxel_size(-1.0, [ex.source])
    with pytest.raises(InputError, match="at least 3"):
        resolve_voxel_size("auto", [np.zeros((1, 3))])


def test_millimetre_data_is_named_in_the_warning():
    ex = example_pair(seed=0)
    with pytest.warns(UserWarning, match="millimetres"):
        v = resolve_voxel_size("auto", [ex.source * 1000, ex.target * 1000])
    assert v > 5


@needs_data
def test_3dmatch_fragments_land_near_the_reference_voxel():
    frags = sorted((DATA / "3dmatch_test_predator" / "fragments").glob("*/cloud_bin_*.npz"))[::9]
    picks = [auto_voxel_size([np.load(f)["points"]]) for f in frags]
    assert 0.02 <= np.median(picks) <= 0.03
    assert all(0.015 <= v <= 0.04 for v in picks)


@needs_data
def test_bunny_scans_get_an_object_scale_voxel():
    scans = sorted((DATA / "stanford_bunny_scans" / "scans").glob("*.npz"))
    v = auto_voxel_size([np.load(f)["points"] for f in scans[:2]])
    assert 0.0008 < v < 0.003  # the bunny is 0.15 m across; trained at 0.025 on bunny x20
