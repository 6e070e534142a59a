"""Multiview pose graph: exact on a consistent graph, wrong edges rejected by cycle
consistency, components instead of one anchor, and a reason for every unplaced scan."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from yoho.geometry import invert_transform, make_transform, random_rotations, transform_errors
from yoho.posegraph import (Edge, SOLVERS, claimed_elsewhere, grow_clusters, has_loop, solve_multiview,
                            triangle_support)

AVAILABLE = ["irls"]
try:
    import open3d  # noqa: F401

    AVAILABLE.append("open3d")
except ImportError:  # pragma: no cover
    pass


def _noisy(T, rng, noise_deg, noise_m):
    rv = rng.normal(size=3)
    return T @ make_transform(Rotation.from_rotvec(np.deg2rad(noise_deg) * rv / np.linalg.norm(rv)).as_matrix(),
                              rng.normal(size=3) * noise_m)


def scene_graph(n=8, steps=(1, 2), noise_deg=0.5, noise_m=0.01, wrong=(), wrong_weight=0.95, seed=0):
    """Scans on a ring; edges between neighbours ``steps`` apart, noisy, weight 0.85; the edges
    listed in ``wrong`` get a gross error and a *higher* weight than the right ones."""
    rng = np.random.default_rng(seed)
    rots = random_rotations(n, rng)
    truth = [np.eye(4)] + [make_transform(rots[k], rng.uniform(-3, 3, 3)) for k in range(1, n)]
    edges = []
    for a in range(n):
        for step in steps:
            b = (a + step) % n
            edges.append(Edge(a, b, _noisy(invert_transform(truth[a]) @ truth[b], rng, noise_deg, noise_m), 0.85))
    for k in wrong:
        e = edges[k]
        edges[k] = Edge(e.a, e.b, make_transform(random_rotations(1, rng)[0], rng.uniform(-2, 2, 3)) @ e.T_a_b,
                        wrong_weight)
    return truth, edges


def _check_poses(res, truth, nodes, anchor=0, rre_max=1.5, rte_max=0.05):
    for k in nodes:
        gt = invert_transform(truth[anchor]) @ truth[k]
        rre, rte = transform_errors(res.T_component_scan[k], gt)
        assert rre < rre_max and rte < rte_max, (k, rre, rte)


@pytest.mark.parametrize("solver", AVAILABLE)
def test_consistent_graph_is_recovered(solver):
    truth, edges = scene_graph()
    res = solve_multiview(len(truth), edges, threshold=0.3, solver=solver)
    assert res.rejected_edges == [] and res.reasons == {}
    assert res.component == [0] * len(truth) and res.anchors == [0]
    assert all(s == 4 for s in res.support) and not any(res.weak)
    _check_poses(res, truth, range(len(truth)))
    assert all(u[0] < 2.0 and u[1] < 0.1 for u in res.uncertainty)


@pytest.mark.parametrize("solver", AVAILABLE)
def test_wrong_edges_are_rejected_by_cycle_consistency(solver):
    """Wrong edges that carry more weight than the right ones close no triangle, so they
    neither build the start nor survive the reweighting."""
    truth, edges = scene_graph(wrong=(3, 10))
    count, _ = triangle_support(len(truth), edges, 0.3, 1.0)
    assert count[3] == 0 and count[10] == 0 and count.max() > 0
    res = solve_multiview(len(truth), edges, threshold=0.3, solver=solver)
    assert {3, 10} <= set(res.rejected_edges)
    assert len(res.inlier_edges) == len(edges) - 2
    _check_poses(res, truth, range(len(truth)))


def test_many_wrong_edges_among_all_pairs():
    """All pairs of 10 scans, a third of them wrong (with confidences above one half): every
    scan placed right, every wrong edge rejected."""
    rng = np.random.default_rng(4)
    n = 10
    truth = [np.eye(4)] + [make_transform(r, rng.uniform(-3, 3, 3)) for r in random_rotations(n - 1, rng)]
    edges = []
    for a in range(n):
        for b in range(a + 1, n):
            T = _noisy(invert_transform(truth[a]) @ truth[b], rng, 0.5, 0.01)
            if rng.random() < 1 / 3:
                edges.append(Edge(a, b, make_transform(random_rotations(1, rng)[0], rng.uniform(-2, 2, 3)), 0.6))
            else:
                edges.append(Edge(a, b, T, 0.85))
    res = solve_multiview(n, edges, threshold=0.3)
    assert res.component == [0] * n and not res.reasons
    _check_poses(res, truth, range(n))
    wrong = {k for k, e in enumerate(edges) if e.weight == 0.6}
    assert wrong <= set(res.rejected_edges)


def test_a_scan_whose_confident_registrations_mostly_disagree_is_not_placed():
    """Scan 5's four registrations: one right, three wrong and more confident. It is left out
    with the reason, rather than placed on either."""
    truth, edges = scene_graph(n=8, steps=(1, 2))
    rng = np.random.default_rng(2)
    keep = [e for e in edges if 5 not in (e.a, e.b)]
    right = next(e for e in edges if (e.a, e.b) == (4, 5))
    wrong = [Edge(e.a, e.b, make_transform(random_rotations(1, rng)[0], rng.uniform(-2, 2, 3)) @ e.T_a_b, 0.9)
             for e in edges if 5 in (e.a, e.b) and (e.a, e.b) != (4, 5)]
    res = solve_multiview(8, keep + [right] + wrong, threshold=0.3)
    assert res.component[5] is None and ("disagree" in res.reasons[5] or "agrees" in res.reasons[5])
    assert all(res.component[k] == 0 for k in range(8) if k != 5)


def test_scan_zero_cut_off_does_not_sink_the_scene():
    """Scan 0 hangs on one weak edge: the rest is still placed, in its own first scan's frame."""
    truth, edges = scene_graph(n=7)
    edges = [e for e in edges if 0 not in (e.a, e.b)]
    edges.append(Edge(0, 1, invert_transform(truth[0]) @ truth[1], 0.5))
    res = solve_multiview(len(truth), edges, threshold=0.3)
    assert res.component[0] is None and "confident enough" in res.reasons[0]
    assert res.anchors == [1] and all(c == 0 for c in res.component[1:])
    _check_poses(res, truth, range(1, 7), anchor=1)
    assert res.T_world_scan[0] is None and np.allclose(res.T_world_scan[1], np.eye(4))


def test_two_components_are_listed_in_their_own_frames():
    truth, edges = scene_graph(n=9, steps=(1, 2))
    keep_a = {0, 1, 2, 3, 4}
    keep_b = {5, 6, 7, 8}
    edges = [e for e in edges if {e.a, e.b} <= keep_a or {e.a, e.b} <= keep_b]
    res = solve_multiview(len(truth), edges, threshold=0.3)
    assert res.anchors == [0, 5]
    assert [res.component[i] for i in range(9)] == [0] * 5 + [1] * 4
    _check_poses(res, truth, keep_a)
    _check_poses(res, truth, keep_b, anchor=5)
    assert all(T is None for T in res.T_world_scan[5:])


def test_a_registration_between_two_clusters_frames_joins_nothing():
    """Two clusters are solved each in the frame of its first scan; an edge between them that
    happens to fit those two arbitrary frames (here an identity registration between the two
    first scans, of no weight) is no evidence that they belong together."""
    truth, edges = scene_graph(n=9, steps=(1, 2))
    edges = [e for e in edges if {e.a, e.b} <= {0, 1, 2, 3, 4} or {e.a, e.b} <= {5, 6, 7, 8}]
    res = solve_multiview(len(truth), edges + [Edge(0, 5, np.eye(4), 0.01)], threshold=0.3)
    assert res.anchors == [0, 5] and [res.component[i] for i in range(9)] == [0] * 5 + [1] * 4
    assert len(edges) not in res.inlier_edges and np.isnan(res.residuals[len(edges)])


def test_single_edges_weak_when_confident_unplaced_otherwise():
    truth, edges = scene_graph(n=6)
    edges = [e for e in edges if 5 not in (e.a, e.b)]
    confident = edges + [Edge(4, 5, invert_transform(truth[4]) @ truth[5], 0.9)]
    res = solve_multiview(6, confident, threshold=0.3)
    assert res.component[5] == 0 and res.weak[5] and res.support[5] == 1
    _check_poses(res, truth, range(6))
    doubtful = edges + [Edge(4, 5, invert_transform(truth[4]) @ truth[5], 0.6)]
    res = solve_multiview(6, doubtful, threshold=0.3)
    assert res.component[5] is None and res.T_component_scan[5] is None
    assert "confident enough" in res.reasons[5]


def test_a_scan_without_edges_or_with_only_wrong_ones_has_a_reason():
    truth, edges = scene_graph(n=6)
    rng = np.random.default_rng(1)
    wrong = [Edge(6, k, make_transform(random_rotations(1, rng)[0], rng.uniform(-2, 2, 3)), 0.95) for k in (0, 2, 4)]
    res = solve_multiview(8, edges + wrong, threshold=0.3)
    assert res.reasons[7] == "no registration with any other scan"
    assert res.component[6] is None and 6 in res.reasons
    assert all(res.component[k] == 0 for k in range(6))


def test_both_solvers_agree_on_the_same_graph():
    if len(AVAILABLE) < 2:
        pytest.skip("needs Open3D")
    truth, edges = scene_graph(wrong=(5,), seed=3)
    a = solve_multiview(len(truth), edges, threshold=0.3, solver="irls")
    b = solve_multiview(len(truth), edges, threshold=0.3, solver="open3d")
    assert set(a.rejected_edges) == set(b.rejected_edges)
    for pa, pb in zip(a.T_component_scan, b.T_component_scan):
        rre, rte = transform_errors(pa, pb)
        assert rre < 1.0 and rte < 0.05


def test_unknown_solver_is_refused():
    assert "irls" in SOLVERS
    with pytest.raises(ValueError, match="solver"):
        solve_multiview(2, [], threshold=0.3, solver="ceres")


def _two_rooms(rng):
    """Scans 0-4 and 5-8, each group well registered inside (a ring of steps 1 and 2)."""
    truth, edges = scene_graph(n=9, steps=(1, 2))
    inside = [e for e in edges if {e.a, e.b} <= {0, 1, 2, 3, 4} or {e.a, e.b} <= {5, 6, 7, 8}]
    right = Edge(4, 5, invert_transform(truth[4]) @ truth[5], 0.9)
    return truth, inside, right


def test_scattered_wrong_registrations_do_not_outvote_a_confident_right_one():
    """Between the two groups: one confident right registration and three wrong ones, each
    wrong its own way; together they weigh more than the right one, but no two agree."""
    rng = np.random.default_rng(5)
    truth, inside, right = _two_rooms(rng)
    wrong = [Edge(a, b, make_transform(random_rotations(1, rng)[0], rng.uniform(-2, 2, 3)), 0.6)
             for a, b in ((0, 6), (2, 7), (3, 8))]
    res = solve_multiview(9, inside + [right] + wrong, threshold=0.3)
    assert res.component == [0] * 9
    _check_poses(res, truth, range(9), rte_max=0.1)  # the groups' noise meets across one edge


def _turned_alternative(weight, between=((0, 6), (2, 7), (3, 8))):
    """The two groups of :func:`_two_rooms` with their confident right edge, and edges of
    ``weight`` between the scans ``between`` that agree with each other: the second group
    turned 180 degrees about the vertical, as a symmetric room gives."""
    rng = np.random.default_rng(5)
    truth, inside, right = _two_rooms(rng)
    flip = make_transform(Rotation.from_euler("z", 180, degrees=True).as_matrix(), np.array([0.5, 0.0, 0.0]))
    B_in_A_wrong = flip @ invert_transform(truth[0]) @ truth[5]  # group B placed turned, in scan 0's frame

    def wrong_edge(a, b):  # maps b into a under the turned placement of group B
        T_0_b = B_in_A_wrong @ invert_transform(truth[5]) @ truth[b]
        return Edge(a, b, invert_transform(invert_transform(truth[0]) @ truth[a]) @ T_0_b, weight)

    return truth, inside + [right] + [wrong_edge(a, b) for a, b in between]


def test_a_confident_alternative_as_heavy_keeps_the_groups_apart():
    """One confident edge against a confident edge of the same weight that places the group
    turned is no evidence either way: two components, each right in its own frame."""
    truth, edges = _turned_alternative(0.9, between=((0, 6),))
    res = solve_multiview(9, edges, threshold=0.3)
    assert res.anchors == [0, 5] and res.component == [0] * 5 + [1] * 4
    _check_poses(res, truth, range(5))
    _check_poses(res, truth, range(5, 9), anchor=5)


def test_a_coherent_doubtful_alternative_does_not_veto_a_confident_join():
    """The same alternative from doubtful edges (0.6, below CONTRADICTING_WEIGHT) does not
    stand against the confident right edge, however many agree (a room turned that way is the
    free-space test's to refuse: tests/test_visibility.py): one component, placed right."""
    truth, edges = _turned_alternative(0.6)
    res = solve_multiview(9, edges, threshold=0.3)
    assert res.component == [0] * 9
    _check_poses(res, truth, range(9), rte_max=0.1)


def test_a_confident_edge_to_an_unplaced_scan_does_not_unplace_its_neighbour():
    """Scan 5 hangs on one confident right edge to the placed ring; its other edge, more likely
    right than wrong but not confident enough to place anything, goes to scan 6, which nothing
    else places. That edge says nothing about where 5 lies in the scene: 5 is placed (weakly),
    6 is not. A confident edge to a placed scan that puts 5 elsewhere, as heavy as the right
    one, leaves 5 unplaced."""
    truth, edges = scene_graph(n=5, steps=(1, 2))
    rng = np.random.default_rng(3)
    truth = truth + [make_transform(random_rotations(1, rng)[0], rng.uniform(-3, 3, 3)) for _ in range(2)]
    right = Edge(4, 5, invert_transform(truth[4]) @ truth[5], 0.9)
    to_six = Edge(5, 6, make_transform(random_rotations(1, rng)[0], rng.uniform(-2, 2, 3)), 0.6)
    res = solve_multiview(7, edges + [right, to_six], threshold=0.3)
    assert res.component[5] == 0 and res.weak[5] and res.component[6] is None
    _check_poses(res, truth, range(6))
    elsewhere = Edge(2, 5, make_transform(random_rotations(1, rng)[0], rng.uniform(-2, 2, 3)), 0.9)
    res = solve_multiview(7, edges + [right, to_six, elsewhere], threshold=0.3)
    assert res.component[5] is None and ("elsewhere" in res.reasons[5] or "outweighed" in res.reasons[5])


def test_a_cluster_bent_along_a_chain_is_straightened_before_the_next_join():
    """Scans 0-3 along a corridor, each chain edge turned 0.03 rad the same way; a right loop
    edge 0-3 and two right edges to scan 4. Unrefined, the bent cluster places scan 3 0.18 off,
    so the two right edges to scan 4 disagree and it stays out; straightened after each join,
    scan 4 joins and every pose lies near the truth."""
    truth = [make_transform(np.eye(3), np.array([float(k), 0.0, 0.0])) for k in range(5)]
    turn = make_transform(Rotation.from_rotvec([0.0, 0.0, 0.03]).as_matrix(), np.zeros(3))

    def rel(a, b):
        return invert_transform(truth[a]) @ truth[b]

    edges = [Edge(k, k + 1, rel(k, k + 1) @ turn, 0.9) for k in range(3)]
    edges += [Edge(0, 3, rel(0, 3), 0.9), Edge(3, 4, rel(3, 4), 0.9), Edge(0, 4, rel(0, 4), 0.9)]
    order = list(range(len(edges)))
    bent = grow_clusters(5, edges, order, 0.2, 1.0, refine_joins=False)
    assert [sorted(c) for c in bent] == [[0, 1, 2, 3]]
    straight = grow_clusters(5, edges, order, 0.2, 1.0, refine_joins=True)
    assert [sorted(c) for c in straight] == [[0, 1, 2, 3, 4]]
    for k, T in straight[0].items():
        rot_deg, shift = transform_errors(T, truth[k])
        assert rot_deg < 1.5 and shift < 0.05, (k, rot_deg, shift)


def test_doubtful_registrations_that_agree_still_stand_against_a_single_scan():
    """Scan 5 hangs on one confident right edge (0.9) to the ring; two doubtful edges (0.6)
    from other ring scans agree with each other on another place for it. A scan joining alone
    has no loop to check it, so they outweigh the one (CONTRADICTING_WEIGHT_SCAN): unplaced,
    with the reason; the ring stays placed."""
    truth, edges = scene_graph(n=5, steps=(1, 2))
    rng = np.random.default_rng(4)
    truth = truth + [make_transform(random_rotations(1, rng)[0], rng.uniform(-3, 3, 3))]
    right = Edge(4, 5, invert_transform(truth[4]) @ truth[5], 0.9)
    elsewhere = make_transform(random_rotations(1, rng)[0], rng.uniform(-2, 2, 3)) @ truth[5]  # world pose
    doubtful = [Edge(a, 5, invert_transform(truth[a]) @ elsewhere, 0.6) for a in (1, 2)]
    res = solve_multiview(6, edges + [right] + doubtful, threshold=0.3)
    assert res.component[:5] == [0] * 5 and res.component[5] is None and 5 in res.reasons
    alone = solve_multiview(6, edges + [right], threshold=0.3)
    assert alone.component[5] == 0 and alone.weak[5]  # without them it is placed, weakly


def _symmetric_room(seed=0):
    """A room that looks alike turned 90 degrees, as mit_lab's (2026-12-21 diagnosis,
    benchmarks/results/merge/): scans 0-3 and 4-9 two groups, each held together by confident
    right registrations (0.95); between the groups, three registrations of 0.82, 0.67 and 0.56
    and one of 0.29 all agree on group 4-9 turned 90 degrees about the vertical, and one right
    one of 0.56; scan 10 registers confidently and rightly with both groups (0.95 and 0.86 to
    scans 3 and 2, 0.98 and 0.90 to scans 4 and 5). Returns (truth, edges)."""
    rng = np.random.default_rng(seed)
    truth = [make_transform(Rotation.from_rotvec([0.0, 0.0, 0.3 * k]).as_matrix(),
                            np.array([np.cos(0.5 * k), np.sin(0.5 * k), 0.1 * k]) * 2.0) for k in range(11)]
    turn = make_transform(Rotation.from_rotvec([0.0, 0.0, np.pi / 2]).as_matrix(), np.array([0.5, -0.3, 0.0]))

    def rel(a, b, world=None, noise_deg=0.3, noise_m=0.005):
        T = (world if world is not None else np.eye(4)) @ truth[b]
        return _noisy(invert_transform(truth[a]) @ T, rng, noise_deg, noise_m)

    group_a, group_b = [0, 1, 2, 3], [4, 5, 6, 7, 8, 9]
    edges = [Edge(a, b, rel(a, b), 0.95) for g in (group_a, group_b) for i, a in enumerate(g) for b in g[i + 1:]
             if b - a <= 2]
    edges += [Edge(a, b, rel(a, b, turn), w) for (a, b), w in (((2, 6), 0.82), ((2, 5), 0.67), ((1, 6), 0.56),
                                                                  ((0, 6), 0.29))]
    # the right registrations across carry real errors (mit_lab's: 1.6-3.9 degrees, 0.1-0.2 m)
    edges += [Edge(3, 4, rel(3, 4, noise_deg=3.0, noise_m=0.1), 0.56)]
    edges += [Edge(3, 10, rel(3, 10, noise_deg=3.0, noise_m=0.1), 0.95),
              Edge(2, 10, rel(2, 10, noise_deg=3.0, noise_m=0.1), 0.86),
              Edge(10, 4, rel(10, 4), 0.98), Edge(10, 5, rel(10, 5), 0.90)]
    return truth, edges


def _placed_wrong(res, truth):
    wrong = []
    for k, c in enumerate(res.component):
        if c is None:
            continue
        rre, rte = transform_errors(res.T_component_scan[k], invert_transform(truth[res.anchors[c]]) @ truth[k])
        if rre > 15 or rte > 0.5:
            wrong.append(k)
    return wrong


def test_a_room_that_looks_alike_turned_is_not_joined_turned():
    """The merge of 2026-12-20 (commit d7a548d) joined this room turned: it summed the
    confidences of the registrations that agree with a join (2.05 for the three turned ones of
    0.5 or more) against the best other placement, and scan 10's right registrations, each
    with its own few degrees of error, did not add up against it. Weighed as independent
    evidence (log-odds over registrations that share no scan, and the loop through scan 10),
    the turned join loses: no scan is placed wrong, and the scene is whole and right. Over
    seeds 0-5 and errors of 0.3-4 degrees no seed places a scan wrong (2026-12-21); where the
    right ones spread wider than this, the groups stay apart instead."""
    truth, edges = _symmetric_room()
    res = solve_multiview(11, edges, threshold=0.2)
    assert _placed_wrong(res, truth) == []
    assert res.component == [0] * 11
    _check_poses(res, truth, range(11), rre_max=4.0, rte_max=0.3)
    assert all(j["strongest"] >= 0.8 for j in res.joins)


def test_a_scan_held_by_one_registration_against_another_is_left_out():
    """Scan 5 has one confident registration (0.83) to the ring and one of 0.64 that puts it
    elsewhere (home_at's scan 8, 2026-12-21: both were wrong). One registration against
    another is no check: unplaced, with the reason, where the merge of 2026-12-20 placed it
    on the heavier one."""
    truth, edges = scene_graph(n=5, steps=(1, 2))
    rng = np.random.default_rng(5)
    truth = truth + [make_transform(random_rotations(1, rng)[0], rng.uniform(-3, 3, 3))]
    one = Edge(4, 5, invert_transform(truth[4]) @ truth[5], 0.83)
    other = Edge(1, 5, make_transform(random_rotations(1, rng)[0], rng.uniform(-2, 2, 3)), 0.64)
    res = solve_multiview(6, edges + [one, other], threshold=0.3)
    assert res.component[:5] == [0] * 5 and res.component[5] is None
    assert "contradict each other" in res.reasons[5]


def test_a_refused_join_is_reported_with_its_reason():
    """Two groups of scans, each consistent, joined by one right registration (0.90) and one
    that places the second group turned (0.85): one registration against another is no check,
    so they stay apart, and the result says why, with the strongest refused join between them."""
    rng = np.random.default_rng(3)
    truth, edges = scene_graph(n=10, steps=(1, 2), seed=3)
    inside = [e for e in edges if (e.a < 5) == (e.b < 5)]  # no registration between the halves
    right = Edge(2, 7, invert_transform(truth[2]) @ truth[7], 0.90)
    turned = Edge(3, 8, make_transform(random_rotations(1, rng)[0], rng.uniform(-2, 2, 3)), 0.85)
    res = solve_multiview(10, inside + [right, turned], threshold=0.3)
    assert set(res.component[:5]) != set(res.component[5:])
    assert len(res.refused) == 1
    r = res.refused[0]
    assert {tuple(r["cluster_a"]), tuple(r["cluster_b"])} == {(0, 1, 2, 3, 4), (5, 6, 7, 8, 9)}
    assert r["strongest"] == 0.9 and r["edge"] == len(inside)  # the right one, by index into the input
    assert "stands against another" in r["reason"] and r["against"] > 0
    # with a second right registration the groups join, and nothing is left refused
    second = Edge(4, 9, invert_transform(truth[4]) @ truth[9], 0.88)
    res = solve_multiview(10, inside + [right, turned, second], threshold=0.3)
    assert res.component == [0] * 10 and res.refused == []


def test_a_join_vouched_for_only_by_ambiguous_registrations_is_refused():
    """Two groups joined by two right registrations: when both fit about as well turned
    (``Edge.ambiguous``: a symmetric room) nothing vouches for the join and the groups stay
    apart, with the reason; when one of them does not, it vouches and they join."""
    truth, edges = scene_graph(n=10, steps=(1, 2), seed=3)
    inside = [e for e in edges if (e.a < 5) == (e.b < 5)]

    def between(first_ambiguous):
        return [Edge(2, 7, invert_transform(truth[2]) @ truth[7], 0.90, first_ambiguous),
                Edge(4, 9, invert_transform(truth[4]) @ truth[9], 0.88, True)]

    res = solve_multiview(10, inside + between(True), threshold=0.3)
    assert set(res.component[:5]) != set(res.component[5:])
    assert len(res.refused) == 1 and "fits about as well turned" in res.refused[0]["reason"]
    res = solve_multiview(10, inside + between(False), threshold=0.3)
    assert res.component == [0] * 10 and res.refused == []


def test_a_join_of_groups_that_fit_about_as_well_turned_is_refused():
    """Two groups of five joined by two right, confident, unambiguous registrations: a group
    turn test (``group_turn``) that finds the merged groups fitting about as well turned (a
    symmetric room) refuses the join, with the reason and the measured fit; one that finds them
    fitting worse turned lets it be, and the join records the fit. A turned placement that the
    free-space test refuses is no alternative: the join stands. The test sees the two clusters
    and the placement of B's frame in A's."""
    truth, edges = scene_graph(n=10, steps=(1, 2), seed=3)
    inside = [e for e in edges if (e.a < 5) == (e.b < 5)]
    between = [Edge(2, 7, invert_transform(truth[2]) @ truth[7], 0.90),
               Edge(4, 9, invert_transform(truth[4]) @ truth[9], 0.88)]
    half_turn = make_transform(Rotation.from_euler("z", 180, degrees=True).as_matrix(), np.zeros(3))
    seen = []

    def turned(fit):
        def test(A, B, pose, T_AB):
            seen.append((sorted(A), sorted(B)))
            if {*A, *B} == set(range(10)):  # B's first scan placed in the frame of A's, as the truth has it
                assert transform_errors(invert_transform(pose[A[0]]) @ T_AB @ pose[B[0]],
                                        invert_transform(truth[A[0]]) @ truth[B[0]])[0] < 3.0
            return (fit, half_turn @ T_AB) if len(A) >= 2 and len(B) >= 2 else None
        return test

    def free_space(a, b, T_a_b):  # 100 points seen; half in free space unless placed as the truth has it
        right = transform_errors(T_a_b, invert_transform(truth[a]) @ truth[b])[0] < 5.0
        return 100, 0 if right else 50

    res = solve_multiview(10, inside + between, threshold=0.3, group_turn=turned(0.95))
    assert set(res.component[:5]) != set(res.component[5:])
    assert len(res.refused) == 1 and "fit about as well turned" in res.refused[0]["reason"]
    assert res.refused[0]["turned_fit"] == 0.95
    assert ([0, 1, 2, 3, 4], [5, 6, 7, 8, 9]) in seen or ([5, 6, 7, 8, 9], [0, 1, 2, 3, 4]) in seen
    res = solve_multiview(10, inside + between, threshold=0.3, group_turn=turned(0.4))
    assert res.component == [0] * 10 and res.refused == []
    assert any(j.get("turned_fit") == 0.4 for j in res.joins)
    res = solve_multiview(10, inside + between, threshold=0.3, group_turn=turned(0.95), conflict=free_space)
    assert res.component == [0] * 10 and res.refused == []
    assert any(j.get("turned_fit") == 0.95 and j.get("turned_conflict") == 0.5 for j in res.joins)


def test_a_scan_another_group_claims_is_contested():
    """hotel_umd3's scan 26 (2026-12-24): placed in one group by two registrations that agree
    (a room turned 180 degrees), while two registrations of another group agree on another
    placement of it and nothing else of the two groups agrees with the join that implies.
    claimed_elsewhere names the claiming group and its registrations; a claim of one
    registration is none, and a claim that another registration between the groups confirms
    is a join the growth missed, not a contest."""
    rng = np.random.default_rng(7)
    truth = [make_transform(r, rng.uniform(-3, 3, 3)) for r in random_rotations(7, rng)]
    turn = make_transform(Rotation.from_euler("z", 180, degrees=True).as_matrix(), [0.5, 0.0, 0.0])
    cluster = [0, 0, 0, 1, 1, 1, 1]  # scan 6 placed with 3-5, turned
    poses = [truth[k] for k in range(3)] + [invert_transform(truth[3]) @ truth[k] for k in range(3, 6)]
    poses.append(invert_transform(truth[3]) @ truth[6] @ turn)

    def rel(a, b, T_b=None):
        return invert_transform(truth[a]) @ (truth[b] if T_b is None else T_b)

    inside = [Edge(0, 1, rel(0, 1), 0.9), Edge(1, 2, rel(1, 2), 0.9), Edge(3, 4, rel(3, 4), 0.9),
              Edge(4, 5, rel(4, 5), 0.9), Edge(4, 6, rel(4, 6, truth[6] @ turn), 0.95),
              Edge(5, 6, rel(5, 6, truth[6] @ turn), 0.93)]
    claim = [Edge(1, 6, rel(1, 6), 0.88), Edge(2, 6, rel(2, 6), 0.90)]
    found = claimed_elsewhere(6, cluster, poses, inside + claim, threshold=0.3, length_scale=1.0)
    assert found == (0, [len(inside), len(inside) + 1])
    assert claimed_elsewhere(6, cluster, poses, inside + claim[:1], threshold=0.3, length_scale=1.0) is None
    # a registration of scan 3 to scan 0 that agrees with the join scan 6's claim implies: a join
    T_0_3 = poses[1] @ rel(1, 6) @ invert_transform(poses[6]) @ poses[3]
    confirms = Edge(0, 3, invert_transform(poses[0]) @ T_0_3, 0.85)
    assert claimed_elsewhere(6, cluster, poses, inside + claim + [confirms], threshold=0.3, length_scale=1.0) is None
    # doubtful registrations claim nothing
    weak = [Edge(e.a, e.b, e.T_a_b, 0.6) for e in claim]
    assert claimed_elsewhere(6, cluster, poses, inside + weak, threshold=0.3, length_scale=1.0) is None


def test_a_group_apart_from_the_scene_needs_a_confident_loop():
    """Scans 5-7 apart from the scene (0-4), registered 5-6 and 6-7 (0.9) and 5-7: when the
    third registration is doubtful (0.6) no confident loop checks the group and it is left out
    with the reason (procedural rooms 1 and 7, 2026-12-24: 5 of the 7 scans in such groups were
    placed wrong); when it is confident (0.85) the group is a further component. The scene
    itself needs no loop."""
    truth, edges = scene_graph(n=8, steps=(1,), seed=2)
    scene = [e for e in edges if e.a < 5 and e.b < 5]  # a chain: no loop
    rel = [invert_transform(truth[a]) @ truth[b] for a, b in ((5, 6), (6, 7), (5, 7))]
    for w, kept in ((0.6, False), (0.85, True)):
        group = [Edge(5, 6, rel[0], 0.9), Edge(6, 7, rel[1], 0.9), Edge(5, 7, rel[2], w)]
        res = solve_multiview(8, scene + group, threshold=0.3)
        assert res.component[:5] == [0] * 5
        if kept:
            assert res.component[5] == res.component[6] == res.component[7] == 1
        else:
            assert res.component[5:] == [None] * 3
            assert all("no loop of registrations of confidence 0.8" in res.reasons[k] for k in (5, 6, 7))
        before = solve_multiview(8, scene + group, threshold=0.3, contested=False)
        assert before.component[5:] == [1] * 3  # the merge before placed it either way


def test_has_loop_counts_each_pair_once():
    assert not has_loop([]) and not has_loop([(0, 1), (1, 0), (0, 1)])  # one pair, given three times
    assert not has_loop([(0, 1), (1, 2), (2, 3), (5, 6)])  # a chain and a pair
    assert has_loop([(0, 1), (1, 2), (5, 6), (2, 0)])
    assert has_loop([(4, 5), (5, 6), (6, 7), (7, 4), (0, 1)])


def test_every_join_a_verified_registration_contradicts_is_undone_in_one_round():
    """Procedural room 2 (2026-12-24): the growth joined many groups turned, and undoing one
    join a round left 23 of its 28 scans turned when the rounds ran out. Here two pairs of
    groups (0-3 with 4-7, 8-11 with 12-15) are each joined turned by two independent confident
    registrations (0.99) that outweigh two right ones through one scan (0.85, 5 and 13); after
    the solve those right ones are contradicted and verified by a loop (with a registration
    inside the first group). One round undoes both joins, and no scan is placed wrong."""
    rng = np.random.default_rng(7)
    truth = [make_transform(Rotation.from_rotvec([0.0, 0.0, 0.4 * k]).as_matrix(),
                            np.array([np.cos(0.3 * k), np.sin(0.3 * k), 0.05 * k]) * 3.0) for k in range(16)]
    turn = make_transform(Rotation.from_rotvec([0.0, 0.0, np.pi]).as_matrix(), np.array([1.0, -0.5, 0.0]))

    def rel(a, b, world=np.eye(4)):
        return _noisy(invert_transform(truth[a]) @ world @ truth[b], rng, 0.3, 0.005)

    edges = []
    for first in (0, 4, 8, 12):  # four groups of four, each all pairs, right
        g = range(first, first + 4)
        edges += [Edge(a, b, rel(a, b), 0.95) for a in g for b in g if a < b]
    for a, b in ((0, 4), (8, 12)):  # each pair of groups: two turned ones, then two right ones through one scan
        edges += [Edge(a, b + 2, rel(a, b + 2, turn), 0.99), Edge(a + 1, b + 3, rel(a + 1, b + 3, turn), 0.99),
                  Edge(a + 2, b + 1, rel(a + 2, b + 1), 0.85), Edge(a + 3, b + 1, rel(a + 3, b + 1), 0.85)]
    turned = solve_multiview(16, edges, threshold=0.2, max_rounds=0)
    assert len(_placed_wrong(turned, truth)) >= 8  # the growth alone joins both turned
    res = solve_multiview(16, edges, threshold=0.2, max_rounds=1)
    assert len(res.undone) == 2 and _placed_wrong(res, truth) == []
