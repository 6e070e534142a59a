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
    return merge_scans(scans, seed=0, solver="irls")


def _same(a, b):
    assert a.unplaced == b.unplaced
    for Ta, Tb in zip(a.T_world_scan, b.T_world_scan):
        np.testing.assert_array_equal(Ta, Tb)
    assert [(p.a, p.b, p.num_inliers) for p in a.pairs] == [(p.a, p.b, p.num_inliers) for p in b.pairs]
    for pa, pb in zip(a.pairs, b.pairs):
        np.testing.assert_array_equal(pa.T_a_b, pb.T_a_b)
    np.testing.assert_array_equal(a.points, b.points)


def test_local_processes_equal_sequential(scans, sequential):
    _same(merge_scans(scans, seed=0, solver="irls", workers=2), sequential)


def test_the_first_network_again_as_the_second_changes_no_pose_in_parallel_too(scans, sequential):
    """A second network's arrays (spilled, read by path in other processes) reach each pair's
    RANSAC; the same network twice adds no match, so the merge is the merge without it."""
    from yoho.errors import InputError, YohoError
    from yoho.nn import DEFAULT_WEIGHTS

    _same(merge_scans(scans, seed=0, solver="irls", workers=2, second_weights=str(DEFAULT_WEIGHTS)), sequential)
    with pytest.raises(InputError, match="yoho-o with mutual"):
        merge_scans(scans, method="yoho-c", second_weights=str(DEFAULT_WEIGHTS))
    with pytest.raises(YohoError, match="not found"):
        merge_scans(scans, second_weights="/nonexistent/w.npz")


def test_dask_cluster_on_loopback_equals_sequential(scans, sequential):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None, processes=True) as cluster:
        _same(merge_scans(scans, seed=0, solver="irls", scheduler=cluster.scheduler_address), sequential)


def test_unreachable_scheduler_is_a_clear_error(scans):
    pytest.importorskip("distributed")
    from yoho.errors import InputError

    with pytest.raises(InputError, match="Dask scheduler"):
        merge_scans(scans[:2], scheduler="tcp://127.0.0.1:9")


@pytest.fixture(scope="module")
def tiny_bench(tmp_path_factory):
    from conftest import make_tiny_benchmark

    root = tmp_path_factory.mktemp("bench")
    make_tiny_benchmark(root, n_fragments=4)
    return root


def _bench(root, **kw):
    from yoho.benchmark import run_benchmark
    from yoho.methods import make_method

    res = run_benchmark(root, "3DMatch", make_method("yoho-o", num_keypoints=300), cache_dir=None,
                        progress=False, sample_keypoints=250, **kw)
    return [{k: v for k, v in p.items()} for p in res["pairs"]], res


def test_benchmark_on_processes_and_dask_equals_sequential(tiny_bench):
    distributed = pytest.importorskip("distributed")
    one, res = _bench(tiny_bench)
    assert res["config"]["workers"] == 1 and res["timing"]["wall_s"] > 0
    two, res2 = _bench(tiny_bench, workers=2)
    assert two == one and res2["config"]["workers"] == 2
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None, processes=True) as cluster:
        on_dask, _ = _bench(tiny_bench, scheduler=cluster.scheduler_address)
    assert on_dask == one
    assert any(p["n_inliers"] > 0 for p in one)  # real registrations, not empty outcomes


@pytest.mark.parametrize("workers", [1, 2])
def test_imap_yields_every_result_in_order(workers):
    from yoho.parallel import runner

    with runner(workers) as run:
        lazy = run.imap(pow, [(2, k) for k in range(6)])
        assert not isinstance(lazy, list)
        assert list(lazy) == [2 ** k for k in range(6)] == run.map(pow, [(2, k) for k in range(6)])
