"""Parallel and distributed merges equal the sequential one for the same seed, bit for bit."""

import numpy as np
import pytest

from yoho.multiway import merge_scans


@pytest.fixture(scope="module")
def scans():
    from test_pipeline import _room_scans

    return _room_scans(3)[1]


@pytest.fixture(scope="module")
def sequential(scans):
    return merge_scans(scans, seed=0, solver="scipy")


def _same(a, b):
    assert a.unplaced == b.unplaced
    for Ta, Tb in zip(a.T_world_scan, b.T_world_scan):
        np.testing.assert_array_equal(Ta, Tb)
    assert [(p.a, p.b, p.num_inliers) for p in a.pairs] == [(p.a, p.b, p.num_inliers) for p in b.pairs]
    for pa, pb in zip(a.pairs, b.pairs):
        np.testing.assert_array_equal(pa.T_a_b, pb.T_a_b)
    np.testing.assert_array_equal(a.points, b.points)


def test_local_processes_equal_sequential(scans, sequential):
    _same(merge_scans(scans, seed=0, solver="scipy", workers=2), sequential)


def test_dask_cluster_on_loopback_equals_sequential(scans, sequential):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None, processes=True) as cluster:
        _same(merge_scans(scans, seed=0, solver="scipy", scheduler=cluster.scheduler_address), sequential)


def test_unreachable_scheduler_is_a_clear_error(scans):
    pytest.importorskip("distributed")
    from yoho.errors import InputError

    with pytest.raises(InputError, match="Dask scheduler"):
        merge_scans(scans[:2], scheduler="tcp://127.0.0.1:9")
