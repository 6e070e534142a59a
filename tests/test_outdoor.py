"""The real outdoor LiDAR pair (../shared/data/lidar_pair_small_gicp) registers under a seeded
random motion: 5 degrees and 0.5 m, as benchmarks/outdoor.py counts success."""

import sys
from pathlib import Path

import pytest

from yoho.geometry import apply_transform, invert_transform, transform_errors

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "lidar_pair_small_gicp"
sys.path.insert(0, str(ROOT / "benchmarks"))


@pytest.mark.skipif(not DATA.exists(), reason="needs ../shared/data")
def test_the_outdoor_pair_registers_from_a_random_motion():
    import outdoor
    from yoho.pipeline import register

    source, target, T_ts = outdoor.load_pair(DATA)
    (M,) = outdoor.motions(1, seed=3, max_shift=5.0)
    res = register(apply_transform(M, source), target, method="yoho-o", voxel_size=0.3, seed=0)
    rre, rte = transform_errors(res.T_target_source, T_ts @ invert_transform(M))
    assert rre <= outdoor.SUCCESS[0] and rte <= outdoor.SUCCESS[1], (rre, rte)
    assert res.confident
