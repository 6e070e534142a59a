import numpy as np
import pytest

from yoho import group as G
from yoho.geometry import apply_transform, make_transform, random_rotations, transform_errors
from yoho.matching import match_descriptors, mutual_nearest_neighbours, nearest_neighbours
from yoho.ransac import (_distinct_triplets, count_inliers, ransac_coarse_verified,
                         ransac_one_shot, ransac_triplets)


@pytest.fixture
def problem(rng):
    """400 correspondences, 15% inliers with 1 cm noise, the rest random (metres)."""
    R = random_rotations(1, seed=11)[0]
    T = make_transform(R, [0.5, -0.2, 1.0])
    src = rng.uniform(-2, 2, size=(400, 3))
    tgt = rng.uniform(-2, 2, size=(400, 3))
    inlier = np.zeros(400, bool)
    inlier[rng.choice(400, 60, replace=False)] = True
    tgt[inlier] = apply_transform(T, src[inlier]) + rng.normal(scale=0.01, size=(60, 3))
    return src, tgt, T, inlier


def _check(res, T, inlier):
    rre, rte = transform_errors(res.T_target_source, T)
    assert rre < 2.0 and rte < 0.05
    assert res.inliers[inlier].mean() > 0.9 and res.inliers[~inlier].mean() < 0.05


def test_classic_ransac(problem):
    src, tgt, T, inlier = problem
    _check(ransac_triplets(src, tgt, 0.05, iters=3000, seed=0), T, inlier)


def test_one_shot_with_rotations(problem, rng):
    src, tgt, T, inlier = problem
    rots = random_rotations(400, seed=3)
    rots[inlier] = T[:3, :3]
    res = ransac_one_shot(src, tgt, rots, 0.05, iters=1000, seed=0)
    _check(res, T, inlier)
    assert res.num_hypotheses == 400  # fewer correspondences than iterations: all tried


def test_coarse_verified(problem, rng):
    src, tgt, T, inlier = problem
    coarse = rng.integers(0, 60, size=400)
    coarse[inlier] = G.nearest_element(T[:3, :3])
    _check(ransac_coarse_verified(src, tgt, coarse, 0.05, iters=300, seed=0), T, inlier)


def test_estimators_are_deterministic_for_a_seed(problem):
    src, tgt, _, _ = problem
    a = ransac_triplets(src, tgt, 0.05, iters=200, seed=5)
    b = ransac_triplets(src, tgt, 0.05, iters=200, seed=5)
    np.testing.assert_array_equal(a.T_target_source, b.T_target_source)


def test_too_few_correspondences_is_reported_not_hidden():
    res = ransac_triplets(np.zeros((2, 3)), np.zeros((2, 3)), 0.05)
    assert res.num_inliers == 0 and res.num_hypotheses == 0


def test_distinct_triplets(rng):
    t = _distinct_triplets(rng, 5, 5000)
    assert (t >= 0).all() and (t < 5).all()
    assert (t[:, 0] != t[:, 1]).all() and (t[:, 0] != t[:, 2]).all() and (t[:, 1] != t[:, 2]).all()
    assert len(np.unique(t, axis=0)) == 60  # every ordered triplet of 5 appears


def test_mutual_nearest_neighbours_matches_brute_force(rng):
    a = rng.normal(size=(300, 8))
    b = rng.normal(size=(250, 8))
    d = ((a[:, None] - b[None]) ** 2).sum(-1)
    s2t, t2s = d.argmin(1), d.argmin(0)
    expected = [(i, s2t[i]) for i in range(300) if t2s[s2t[i]] == i]
    got = mutual_nearest_neighbours(a, b, chunk=64)
    assert [tuple(x) for x in got] == expected
    idx, dist = nearest_neighbours(a, b, chunk=50)
    np.testing.assert_array_equal(idx, s2t)
    np.testing.assert_allclose(dist, d.min(1), rtol=1e-4, atol=1e-4)


def test_mutual_nearest_neighbours_ties_keep_first_source(rng):
    b = rng.normal(size=(20, 4))
    a = np.concatenate([b[:5], b[:5]])  # sources 0-4 and 5-9 are equal: 5-9 lose the tie
    got = mutual_nearest_neighbours(a, b, chunk=3)
    assert [tuple(x) for x in got] == [(i, i) for i in range(5)]


def test_union_matching_matches_brute_force(rng):
    a = rng.normal(size=(300, 8))
    b = rng.normal(size=(250, 8))
    d = ((a[:, None] - b[None]) ** 2).sum(-1)
    s2t, t2s = d.argmin(1), d.argmin(0)
    expected = {(i, s2t[i]) for i in range(300)} | {(t2s[j], j) for j in range(250)}
    got = match_descriptors(a, b, "union", chunk=64)
    assert len(got) == len(expected)  # every pair once: the mutual ones are not repeated
    assert {tuple(x) for x in got} == expected
    assert [tuple(x) for x in got[:300]] == [(i, s2t[i]) for i in range(300)]
    mutual = {tuple(x) for x in match_descriptors(a, b, "mutual", chunk=64)}
    assert mutual == {(i, s2t[i]) for i in range(300) if t2s[s2t[i]] == i} and mutual < expected


def test_union_matching_ties_keep_first_source(rng):
    b = rng.normal(size=(20, 4))
    a = np.concatenate([b[:5], b[:5]])  # sources 5-9 equal 0-4, in a later chunk
    got = match_descriptors(a, b, "union", chunk=3)
    t2s = {int(t): int(s) for s, t in got[10:]}
    assert [tuple(x) for x in got[:10]] == [(i, i % 5) for i in range(10)]
    assert all(s < 5 for s in t2s.values())  # each target's nearest source: the first of a tie
    assert not set(t2s) & set(range(5))  # targets 0-4 picked by their nearest source: no extra rows


def test_match_descriptors_rejects_an_unknown_matching(rng):
    with pytest.raises(ValueError, match="unknown matching 'ratio'"):
        match_descriptors(rng.normal(size=(5, 3)), rng.normal(size=(5, 3)), "ratio")


def test_count_inliers_equals_direct_residuals(rng):
    src = rng.normal(size=(400, 3)) * 2.0 + 5.0  # off-centre, metres
    rots = random_rotations(64, rng)
    trans = rng.normal(size=(64, 3))
    tgt = src @ rots[0].T + trans[0] + rng.normal(scale=0.03, size=(400, 3))
    expected = [(np.linalg.norm(src @ r.T + t - tgt, axis=1) < 0.08).sum() for r, t in zip(rots, trans)]
    got = count_inliers(rots, trans, src, tgt, 0.08, chunk=10)
    np.testing.assert_array_equal(got, expected)
    assert 0 < got[0] < 400 and got[0] > got[1:].max()  # the true hypothesis, some noise out


def test_one_shot_callable_gets_only_the_sampled_correspondences(problem):
    src, tgt, T, inlier = problem
    rots = random_rotations(400, seed=3)
    rots[inlier] = T[:3, :3]
    asked = []

    def rotations_of(pick):
        asked.append(pick.copy())
        return rots[pick]

    res = ransac_one_shot(src, tgt, rotations_of, 0.05, iters=150, seed=0)
    assert len(asked) == 1 and len(asked[0]) == 150 and len(np.unique(asked[0])) == 150
    same = ransac_one_shot(src, tgt, rots, 0.05, iters=150, seed=0)
    np.testing.assert_array_equal(res.T_target_source, same.T_target_source)
    _check(res, T, inlier)


def test_first_correct_hypothesis_of_each_sampler(problem, rng):
    """The hypotheses as drawn: the first correct one is the first all-inlier sample."""
    from yoho.metrics import first_correct_hypothesis
    from yoho.ransac import coarse_verified_hypotheses, one_shot_hypotheses, triplet_hypotheses

    src, tgt, T, inlier = problem
    rot, trans = triplet_hypotheses(src, tgt, 2000, seed=4)
    triplets = _distinct_triplets(np.random.default_rng(4), len(src), 2000)
    all_in = np.flatnonzero(inlier[triplets].all(axis=1))
    n = first_correct_hypothesis(rot, trans, T)
    # The first all-inlier triplet is correct (1 cm noise); no mixed triplet is within 15 deg
    # and 0.3 m before it (checked, not assumed: any earlier hit would be an outlier fit).
    assert n is not None and n <= all_in[0] + 1
    assert first_correct_hypothesis(rot[: n - 1], trans[: n - 1], T) is None
    # YOHO-C: with the coarse rotation right for the inliers only, far fewer draws are needed.
    coarse = rng.integers(0, 60, size=400)
    coarse[inlier] = G.nearest_element(T[:3, :3])
    coarse[~inlier & (coarse == coarse[inlier][0])] = (coarse[inlier][0] + 1) % 60
    rc, tc = coarse_verified_hypotheses(src, tgt, coarse, 2000, seed=4)
    assert first_correct_hypothesis(rc, tc, T) < n
    # YOHO-O: every inlier with its true rotation is correct at once.
    rots = random_rotations(400, seed=3)
    rots[inlier] = T[:3, :3]
    ro, to = one_shot_hypotheses(src, tgt, rots, 1000, seed=0)
    assert first_correct_hypothesis(ro, to, T) == np.flatnonzero(inlier)[0] + 1
    assert first_correct_hypothesis(ro[~inlier], to[~inlier], T) is None


def test_overlap_verifier_fraction(rng):
    from yoho.ransac import OverlapVerifier

    cloud = rng.uniform(-1, 1, size=(8000, 3))
    T = make_transform(random_rotations(1, seed=5)[0], [0.3, 0.1, -0.2])
    verify = OverlapVerifier(cloud, apply_transform(T, cloud), distance=0.01)
    assert len(verify.source) == 5000  # a subset of the larger cloud
    assert verify(T) == 1.0
    assert verify(make_transform(np.eye(3), [10.0, 0, 0])) == 0.0
    half = apply_transform(T, cloud[cloud[:, 0] < 0])  # the target holds only one half
    assert 0.4 < OverlapVerifier(cloud, half, 0.01)(T) < 0.6
    assert OverlapVerifier(cloud, np.zeros((0, 3)), 0.01)(T) == 0.0


def test_verification_rejects_a_pose_that_only_wins_on_correspondences(rng):
    """40 correspondences agree with a pose that lays the cloud nowhere near the target, 30 with
    the true one (both among the 10 refitted hypotheses): inliers alone pick the wrong pose,
    inliers x overlap the right one."""
    from yoho.ransac import OverlapVerifier

    cloud = rng.uniform(-1, 1, size=(3000, 3))
    T = make_transform(random_rotations(1, seed=7)[0], [0.2, 0.0, 0.1])
    T_wrong = make_transform(random_rotations(1, seed=8)[0], [4.0, 1.0, 0.0])
    true_idx, wrong_idx = rng.choice(3000, 30, replace=False), rng.choice(3000, 40, replace=False)
    src = np.concatenate([cloud[true_idx], cloud[wrong_idx], rng.uniform(-1, 1, (100, 3))])
    tgt = np.concatenate([apply_transform(T, cloud[true_idx]), apply_transform(T_wrong, cloud[wrong_idx]),
                          rng.uniform(-1, 1, (100, 3))])
    rots = random_rotations(len(src), seed=9)
    rots[:30], rots[30:35] = T[:3, :3], T_wrong[:3, :3]  # 5 wrong hypotheses in the refitted 10
    plain = ransac_one_shot(src, tgt, rots, 0.05, iters=1000, seed=0)
    assert transform_errors(plain.T_target_source, T_wrong)[0] < 1.0
    verify = OverlapVerifier(cloud, apply_transform(T, cloud), 0.02)
    checked = ransac_one_shot(src, tgt, rots, 0.05, iters=1000, seed=0, verify=verify)
    rre, rte = transform_errors(checked.T_target_source, T)
    assert rre < 1.0 and rte < 0.02 and checked.num_inliers == 30


def test_no_hypotheses_give_an_empty_result(problem):
    src, tgt, _, _ = problem
    res = ransac_triplets(src, tgt, 0.05, iters=0, seed=0)
    assert res.num_hypotheses == 0 and res.num_inliers == 0


def test_free_space_turns_the_choice_from_a_turned_room_to_the_true_pose(rng):
    """Two scans of an almost symmetric room (tests/test_visibility.py): 40 correspondences
    agree with the room turned 180 degrees, 30 with the true pose. Turned, the room still lays
    most of the source onto the target, so inliers x overlap picks it; with the sensors known,
    the furniture it puts into the target's free space lowers its score and the true pose wins."""
    from test_visibility import FLIP, _poses, _scan

    from yoho.geometry import invert_transform
    from yoho.pointops import voxel_downsample
    from yoho.ransac import OverlapVerifier

    T_wa, T_wb = _poses()
    pa = voxel_downsample(_scan(T_wa[:3, 3], seed=1), 0.05)
    pb = voxel_downsample(_scan(T_wb[:3, 3], seed=2), 0.05)
    T, T_turned = invert_transform(T_wa) @ T_wb, invert_transform(T_wa) @ FLIP @ T_wb
    true_idx, turned_idx = rng.choice(len(pb), 30, replace=False), rng.choice(len(pb), 40, replace=False)
    src = np.concatenate([pb[true_idx], pb[turned_idx], rng.uniform(-2, 2, (100, 3))])
    tgt = np.concatenate([apply_transform(T, pb[true_idx]), apply_transform(T_turned, pb[turned_idx]),
                          rng.uniform(-2, 2, (100, 3))])
    rots = random_rotations(len(src), seed=3)
    rots[:30], rots[30:35] = T[:3, :3], T_turned[:3, :3]  # the 10 refitted hold both poses
    overlap_only = OverlapVerifier(pb, pa, 0.1)
    assert overlap_only.conflict(T) is None and overlap_only.score(T) == overlap_only(T)
    picked = ransac_one_shot(src, tgt, rots, 0.05, iters=1000, seed=0, verify=overlap_only)
    assert transform_errors(picked.T_target_source, T_turned)[0] < 1.0
    sensed = OverlapVerifier(pb, pa, 0.1, sensors=(np.zeros(3), np.zeros(3)), margin=0.2)
    assert sensed.conflict(T) < 0.01 < 0.05 < sensed.conflict(T_turned)
    picked = ransac_one_shot(src, tgt, rots, 0.05, iters=1000, seed=0, verify=sensed)
    rre, rte = transform_errors(picked.T_target_source, T)
    assert rre < 1.0 and rte < 0.02 and picked.num_inliers == 30


def test_the_free_space_test_follows_the_sensors_out_of_the_origin(rng):
    """The same clouds and sensors moved together by any offsets give the same conflict for the
    correspondingly moved pose: the verifier works about the sensors, not the frames' origins."""
    from test_visibility import FLIP, _poses, _scan

    from yoho.geometry import invert_transform
    from yoho.pointops import voxel_downsample
    from yoho.ransac import OverlapVerifier

    T_wa, T_wb = _poses()
    pa = voxel_downsample(_scan(T_wa[:3, 3], seed=1), 0.1)
    pb = voxel_downsample(_scan(T_wb[:3, 3], seed=2), 0.1)
    T_turned = invert_transform(T_wa) @ FLIP @ T_wb
    base = OverlapVerifier(pb, pa, 0.1, (np.zeros(3), np.zeros(3)), 0.2).conflict(T_turned)
    oa, ob = np.array([3.0, -1.0, 0.5]), np.array([-2.0, 4.0, 1.0])
    T_moved = make_transform(np.eye(3), oa) @ T_turned @ make_transform(np.eye(3), -ob)
    moved = OverlapVerifier(pb + ob, pa + oa, 0.1, (ob, oa), 0.2).conflict(T_moved)
    assert base > 0.05 and moved == pytest.approx(base)


def _two_motions(rng):
    """500 correspondences: 60 of motion A, 40 of motion B (turned 90 degrees), the rest random."""
    T_a = make_transform(random_rotations(1, seed=11)[0], [0.5, -0.2, 1.0])
    T_b = T_a @ make_transform(random_rotations(1, seed=12)[0], [0.3, 0.0, 0.0])
    src = rng.uniform(-2, 2, size=(500, 3))
    tgt = rng.uniform(-2, 2, size=(500, 3))
    tgt[:60] = apply_transform(T_a, src[:60]) + rng.normal(scale=0.01, size=(60, 3))
    tgt[60:100] = apply_transform(T_b, src[60:100]) + rng.normal(scale=0.01, size=(40, 3))
    rots = random_rotations(500, seed=3)
    rots[:60], rots[60:100] = T_a[:3, :3], T_b[:3, :3]
    return src, tgt, rots, T_a, T_b


def test_alternatives_are_the_next_motions_far_from_the_result(rng):
    src, tgt, rots, T_a, T_b = _two_motions(rng)
    res = ransac_one_shot(src, tgt, rots, 0.05, iters=1000, seed=0, refine_top=120)  # motion B's among the refits
    assert transform_errors(res.T_target_source, T_a)[0] < 2.0
    alts = res.alternatives(3)
    assert alts, "the second motion is an alternative"
    rre, rte = transform_errors(alts[0].T_target_source, T_b)
    assert rre < 2.0 and rte < 0.05
    assert alts[0].inliers[60:100].mean() > 0.9 and alts[0].inliers[:60].mean() < 0.05
    assert alts[0].runner_up >= 55  # motion A is far from it
    assert alts[0].rotation_agreement > 0.9  # its inliers' own rotations agree with it
    for k, alt in enumerate(alts):  # each far from the result and from those before it
        for other in [res, *alts[:k]]:
            rre, rte = transform_errors(alt.T_target_source, other.T_target_source)
            assert rre > 15.0 or rte > 0.25
    assert res.alternatives(0) == [] and len(res.alternatives(1)) == 1
    assert [a.num_inliers for a in res.alternatives(3)] == [a.num_inliers for a in alts]  # the same when asked again


def test_a_single_motion_has_no_alternative_near_it(problem):
    src, tgt, T, inlier = problem
    res = ransac_triplets(src, tgt, 0.05, iters=3000, seed=0)
    for alt in res.alternatives(5):
        rre, rte = transform_errors(alt.T_target_source, T)
        assert rre > 15.0 or rte > 0.25
        assert alt.num_inliers < res.num_inliers


def test_merged_match_sets_keep_the_first_then_the_seconds_new_rows():
    from yoho.matching import merge_match_sets

    first = np.array([[0, 1], [2, 3]])
    second = np.array([[2, 3], [4, 5], [0, 2]])
    corr, from_second = merge_match_sets(first, second)
    assert corr.tolist() == [[0, 1], [2, 3], [4, 5], [0, 2]] and corr.dtype == np.int64
    assert from_second.tolist() == [False, False, True, True]
    corr, from_second = merge_match_sets(np.zeros((0, 2), np.int64), second)
    assert corr.tolist() == second.tolist() and from_second.all()
