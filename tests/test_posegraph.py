"""Robust pose-graph optimisation: exact on a consistent graph, wrong edges rejected by loops."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from yoho.geometry import invert_transform, make_transform, random_rotations, transform_errors
from yoho.posegraph import Edge, optimise_open3d, optimise_scipy

SOLVERS = [optimise_scipy]
try:
    import open3d  # noqa: F401

    SOLVERS.append(optimise_open3d)
except ImportError:  # pragma: no cover
    pass


def ring_graph(n=8, noise_deg=0.5, noise_m=0.01, wrong=(), seed=0):
    """Scans on a circle; edges between neighbours and second neighbours (loops), noisy; the
    edges listed in ``wrong`` get a gross error."""
    rng = np.random.default_rng(seed)
    rots = random_rotations(n, rng)
    truth = [np.eye(4)] + [make_transform(rots[k], rng.uniform(-3, 3, 3)) for k in range(1, n)]
    edges = []
    for a in range(n):
        for step in (1, 2):
            b = (a + step) % n
            T = invert_transform(truth[a]) @ truth[b]
            rv = rng.normal(size=3)
            noise = make_transform(Rotation.from_rotvec(np.deg2rad(noise_deg) * rv / np.linalg.norm(rv)).as_matrix(),
                                   rng.normal(size=3) * noise_m)
            edges.append(Edge(a, b, T @ noise, 1.0))
    for k in wrong:
        e = edges[k]
        edges[k] = Edge(e.a, e.b, make_transform(random_rotations(1, rng)[0], rng.uniform(-2, 2, 3)) @ e.T_a_b,
                        e.weight * 3.0)  # wrong and *more* trusted than the rest
    return truth, edges


@pytest.mark.parametrize("solve", SOLVERS)
def test_consistent_graph_is_recovered(solve):
    truth, edges = ring_graph()
    res = solve(len(truth), edges, prune_threshold=0.3)
    assert res.rejected_edges == []
    for k in range(len(truth)):
        rre, rte = transform_errors(res.T_world_scan[k], truth[k])
        assert rre < 1.5 and rte < 0.05, (k, rre, rte)


@pytest.mark.parametrize("solve", SOLVERS)
def test_wrong_edges_are_rejected_through_loops(solve):
    truth, edges = ring_graph(wrong=(3, 10))
    res = solve(len(truth), edges, prune_threshold=0.3)
    assert {3, 10} <= set(res.rejected_edges)
    assert len(res.inlier_edges) >= len(edges) - 4
    for k in range(len(truth)):
        rre, rte = transform_errors(res.T_world_scan[k], truth[k])
        assert rre < 1.5 and rte < 0.05, (k, rre, rte)


def test_a_scan_without_edges_is_left_unplaced():
    truth, edges = ring_graph()
    n = len(truth) + 1
    res = optimise_scipy(n, edges, prune_threshold=0.3)
    assert res.T_world_scan[-1] is None
    assert all(p is not None for p in res.T_world_scan[:-1])


def test_both_solvers_agree_on_the_same_graph():
    if len(SOLVERS) < 2:
        pytest.skip("needs Open3D")
    truth, edges = ring_graph(wrong=(5,), seed=3)
    a = optimise_scipy(len(truth), edges, prune_threshold=0.3)
    b = optimise_open3d(len(truth), edges, prune_threshold=0.3)
    assert set(a.rejected_edges) == set(b.rejected_edges)
    for pa, pb in zip(a.T_world_scan, b.T_world_scan):
        rre, rte = transform_errors(pa, pb)
        assert rre < 1.0 and rte < 0.05
