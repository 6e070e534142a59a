"""Exact equivariance of binning, backbone, embedder and regressor over all 60 rotations."""

import dataclasses

import numpy as np
import pytest

from yoho import group as G
from yoho.features import (BIN_DIRECTIONS, BIN_PERMUTATIONS, CHANNELS, POINT_INVARIANTS, PatchConfig, bin_patches,
                           extract_patches, patch_offsets, patch_planarity, point_invariants, support_cloud)
from yoho.geometry import quaternion_to_matrix
from yoho.nn import YohoNetworks

CFG = PatchConfig()


def random_networks(rng, n0=8, hidden=16, reg=6):
    p = {}

    def lin(name, a, b):
        p[f"{name}.weight"] = rng.normal(size=(a, b)).astype(np.float32) / np.sqrt(a)
        p[f"{name}.bias"] = rng.normal(size=b).astype(np.float32) * 0.1

    lin("backbone.0", 60 * CFG.n_shells, hidden)
    lin("backbone.1", hidden, n0)
    for k in range(4):
        lin(f"embedder.{k}", 13 * n0, n0)
    lin("regressor_conv.0", 13 * 4 * n0, reg)
    lin("regressor_conv.1", 13 * reg, reg)
    lin("regressor_conv.2", 13 * reg, reg)
    lin("regressor_mlp.0", reg, 8)
    lin("regressor_mlp.1", 8, 4)
    p["regressor_mlp.1.bias"] = np.array([3.0, 0, 0, 0], np.float32)
    return YohoNetworks(p, {})


@pytest.fixture
def patches(rng):
    """Three random non-planar patches as (N, K, 3) offsets with masks."""
    support = rng.uniform(-0.3, 0.3, size=(600, 3))
    keypoints = rng.uniform(-0.05, 0.05, size=(3, 3))
    return patch_offsets(support, keypoints, CFG)


def test_orbit_directions_are_distinct_and_permuted():
    assert len(np.unique(np.round(BIN_DIRECTIONS, 6), axis=0)) == 60
    np.testing.assert_allclose(np.linalg.norm(BIN_DIRECTIONS, axis=1), 1.0)


@pytest.mark.parametrize("m", range(60))
def test_binning_rotating_patch_permutes_bins(patches, m):
    off, valid = patches
    rotated = (off @ G.ROTATIONS[m].T).astype(np.float32)
    np.testing.assert_allclose(bin_patches(rotated, valid, CFG),
                               bin_patches(off, valid, CFG)[:, BIN_PERMUTATIONS[m]], atol=1e-6)


def test_histograms_are_normalised(patches):
    off, valid = patches
    np.testing.assert_allclose(bin_patches(off, valid, CFG).sum(axis=(1, 2)), 1.0, atol=1e-5)


def test_backbone_row_g_is_phi_of_rotated_patch(patches, rng):
    nets = random_networks(rng)
    off, valid = patches
    f0 = nets.backbone(bin_patches(off, valid, CFG))
    for g in (0, 7, 33, 59):
        rotated = (off @ G.ROTATIONS[g].T).astype(np.float32)
        np.testing.assert_allclose(f0[:, g], nets.backbone(bin_patches(rotated, valid, CFG))[:, 0],
                                   atol=1e-4)


@pytest.mark.parametrize("m", range(60))
def test_group_features_and_descriptor_equivariance(patches, rng, m):
    nets = random_networks(rng)
    off, valid = patches
    f0 = nets.backbone(bin_patches(off, valid, CFG))
    fl, d = nets.embed(f0)
    rotated = (off @ G.ROTATIONS[m].T).astype(np.float32)
    f0_r = nets.backbone(bin_patches(rotated, valid, CFG))
    fl_r, d_r = nets.embed(f0_r)
    np.testing.assert_allclose(f0_r, G.permute_group_feature(f0, m), atol=1e-4)
    np.testing.assert_allclose(fl_r, G.permute_group_feature(fl, m), atol=1e-4)
    np.testing.assert_allclose(d_r, d, atol=1e-4)


def test_describe_in_chunks_equals_one_pass(rng):
    nets = random_networks(rng)
    hist = rng.random((11, 60, CFG.bin_features)).astype(np.float32)
    f0 = nets.backbone(hist)
    fl, d = nets.embed(f0)
    for chunk, dtype in [(4, np.float32), (11, np.float16), (100, np.float32)]:
        f0_c, fl_c, d_c = nets.describe(hist, group_dtype=dtype, chunk=chunk)
        assert f0_c.dtype == fl_c.dtype == dtype and d_c.dtype == np.float32
        np.testing.assert_allclose(f0_c, f0.astype(dtype), rtol=1e-3 if dtype == np.float16 else 1e-6, atol=1e-5)
        np.testing.assert_allclose(fl_c, fl.astype(dtype), rtol=1e-3 if dtype == np.float16 else 1e-6, atol=1e-5)
        np.testing.assert_allclose(d_c, d, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("h", range(0, 60, 3))
def test_regressor_rotates_with_the_pair(rng, h):
    """Rotating both patches by R_h turns the predicted residual R into R_h R R_h^T."""
    nets = random_networks(rng)
    feats = [rng.normal(size=(2, 60, 8)).astype(np.float32) for _ in range(4)]
    q = nets.regress(*feats)
    q_rot = nets.regress(*[G.permute_group_feature(f, h) for f in feats])
    R, R_rot = quaternion_to_matrix(q), quaternion_to_matrix(q_rot)
    np.testing.assert_allclose(R_rot, G.ROTATIONS[h] @ R @ G.ROTATIONS[h].T, atol=1e-5)


def test_spectral_group_conv_equals_gather(rng):
    from yoho.nn import group_conv, spectral_group_conv, spectral_group_conv_kernels

    f = rng.normal(size=(4, 60, 5)).astype(np.float32)
    w = rng.normal(size=(13 * 5, 3)).astype(np.float32)
    b = rng.normal(size=3).astype(np.float32)
    f_gm = np.ascontiguousarray(f.transpose(1, 0, 2))
    spectral = spectral_group_conv(f_gm, spectral_group_conv_kernels(w), b).transpose(1, 0, 2)
    np.testing.assert_allclose(spectral, group_conv(f, w, b), atol=1e-4)


def test_fourier_basis_block_diagonalises_every_left_translation():
    basis = G.FOURIER_BASIS
    np.testing.assert_allclose(basis.T @ basis, np.eye(60), atol=1e-10)
    mask = np.zeros((60, 60), bool)
    for start, size in G.FOURIER_BLOCKS:
        mask[start:start + size, start:start + size] = True
    assert sorted(s for _, s in G.FOURIER_BLOCKS) == [1] + [3] * 6 + [4] * 4 + [5] * 5
    for h in range(60):
        coeff = basis.T @ G.left_translation(h) @ basis
        assert np.abs(coeff[~mask]).max() < 1e-10


def test_planarity_separates_plane_from_corner(rng):
    xy = rng.uniform(-0.3, 0.3, size=(400, 2))
    plane = np.column_stack([xy, 0.001 * rng.normal(size=400)])
    corner = np.vstack([plane, np.column_stack([xy[:, 0], np.zeros(400), np.abs(xy[:, 1])])])
    centre = np.zeros((1, 3))
    p_plane = patch_planarity(*patch_offsets(plane, centre, CFG))
    p_corner = patch_planarity(*patch_offsets(corner, centre, CFG))
    assert p_plane[0] < 0.005 < p_corner[0]


ALL_CHANNELS = PatchConfig(channels=CHANNELS)


@pytest.fixture
def normal_patches(rng):
    """Random patches with normals, read from a support cloud as at inference."""
    support = rng.uniform(-0.3, 0.3, size=(800, 3))
    sup = support_cloud(support, dataclasses.replace(ALL_CHANNELS, support_voxel=0.02))
    keypoints = rng.uniform(-0.05, 0.05, size=(4, 3))
    return extract_patches(sup, keypoints, ALL_CHANNELS)


TWO_SCALES = PatchConfig(radius=0.15, support_voxel=0.02, channels=CHANNELS[:3], context_radius=0.3,
                         context_voxel=0.04)


def random_patches(rng, cfg, extent, n_support, n=4):
    """n patches around keypoints near the origin of a uniform random cloud, read from its
    support cloud(s) for ``cfg`` as at inference."""
    support = rng.uniform(-extent, extent, size=(n_support, 3))
    keypoints = rng.uniform(-0.05, 0.05, size=(n, 3))
    return extract_patches(support_cloud(support, cfg), keypoints, cfg)


@pytest.fixture
def two_scale_patches(rng):
    """Random patches at a fine and a context scale, read from their support clouds."""
    return random_patches(rng, TWO_SCALES, 0.4, 3000)


@pytest.mark.parametrize("m", range(60))
def test_two_scale_histogram_is_permuted_exactly(two_scale_patches, m):
    """Both scales rotate about the same keypoint: the concatenated histogram of R_m · patch is
    the histogram of the patch with its direction bins permuted, for all 60 rotations."""
    R = np.broadcast_to(G.ROTATIONS[m], (len(two_scale_patches), 3, 3))
    rotated = bin_patches(two_scale_patches.rotated(R), cfg=TWO_SCALES)
    np.testing.assert_allclose(rotated, bin_patches(two_scale_patches, cfg=TWO_SCALES)[:, BIN_PERMUTATIONS[m]],
                               atol=1e-6)


def test_two_scale_layout_is_fine_then_context(two_scale_patches):
    both = bin_patches(two_scale_patches, cfg=TWO_SCALES)
    half = TWO_SCALES.bin_features // 2
    assert both.shape[2] == TWO_SCALES.bin_features == 2 * TWO_SCALES.n_shells * 3
    fine = dataclasses.replace(TWO_SCALES, context_radius=0.0)
    np.testing.assert_allclose(both[..., :half], bin_patches(two_scale_patches, cfg=fine), atol=1e-7)
    np.testing.assert_allclose(both[..., half:], bin_patches(two_scale_patches.context, cfg=TWO_SCALES.context()),
                               atol=1e-7)
    # each scale's density channel is a distribution over its own bins
    s = TWO_SCALES.n_shells
    np.testing.assert_allclose(both[..., :s].sum(axis=(1, 2)), 1.0, atol=1e-5)
    np.testing.assert_allclose(both[..., half:half + s].sum(axis=(1, 2)), 1.0, atol=1e-5)
    # the context patch is read from the coarser cloud and reaches further
    ctx_r = np.linalg.norm(two_scale_patches.context.offsets, axis=-1)[two_scale_patches.context.valid]
    assert ctx_r.max() > TWO_SCALES.radius


def test_two_scale_config_scales_and_refuses_missing_context(rng, two_scale_patches):
    half = TWO_SCALES.scaled(0.5)
    assert (half.context_radius, half.context_voxel) == (0.15, 0.02)
    assert half.context().radius == 0.15 and half.context().context() is None
    single = extract_patches(support_cloud(rng.uniform(-0.4, 0.4, size=(500, 3)), ALL_CHANNELS),
                             np.zeros((1, 3)), ALL_CHANNELS)
    with pytest.raises(ValueError, match="context"):
        bin_patches(single, cfg=TWO_SCALES)
    with pytest.raises(ValueError, match="context"):
        extract_patches(support_cloud(rng.uniform(-0.4, 0.4, size=(500, 3)), ALL_CHANNELS),
                        np.zeros((1, 3)), TWO_SCALES)


@pytest.mark.parametrize("m", range(60))
def test_every_channel_rotating_patch_permutes_bins(normal_patches, m):
    """Normals rotate with the patch; every channel's histogram is permuted exactly."""
    R = np.broadcast_to(G.ROTATIONS[m], (len(normal_patches), 3, 3))
    rotated = bin_patches(normal_patches.rotated(R), cfg=ALL_CHANNELS)
    np.testing.assert_allclose(rotated, bin_patches(normal_patches, cfg=ALL_CHANNELS)[:, BIN_PERMUTATIONS[m]],
                               atol=1e-6)


def test_normal_channels_ignore_the_normals_sign(normal_patches):
    flipped = dataclasses.replace(normal_patches, normals=-normal_patches.normals,
                                  centre_normals=-normal_patches.centre_normals)
    np.testing.assert_allclose(bin_patches(flipped, cfg=ALL_CHANNELS), bin_patches(normal_patches, cfg=ALL_CHANNELS),
                               atol=1e-6)


def test_channel_layout_follows_the_config(normal_patches):
    full = bin_patches(normal_patches, cfg=ALL_CHANNELS)
    s = ALL_CHANNELS.n_shells
    assert full.shape[2] == ALL_CHANNELS.bin_features == s * len(CHANNELS)
    for k, name in enumerate(CHANNELS):
        one = bin_patches(normal_patches, cfg=PatchConfig(channels=(name,)))
        np.testing.assert_allclose(full[..., k * s:(k + 1) * s], one, atol=1e-7)
    # weighted channels never exceed the density; every channel sums to at most 1
    assert np.all(full[..., s:3 * s] <= np.tile(full[..., :s], 2) + 1e-6)
    np.testing.assert_allclose(full[..., 3 * s:].sum(axis=(1, 2)), 1.0, atol=1e-5)


def test_unknown_channel_and_missing_normals_are_refused(normal_patches):
    with pytest.raises(ValueError, match="channels"):
        PatchConfig(channels=("curvature",))
    with pytest.raises(ValueError, match="normals"):
        bin_patches(normal_patches.offsets, normal_patches.valid, ALL_CHANNELS)


def test_backbone_first_layer_in_fourier_basis_equals_the_60_dense_products(rng):
    """f0[g] = MLP(hist[BIN_PERMUTATIONS[g]]) literally, for a histogram with several channels."""
    hidden, n0, feats = 16, 8, 12
    w0 = rng.normal(size=(60 * feats, hidden)).astype(np.float32) / 20
    b0 = rng.normal(size=hidden).astype(np.float32)
    w1 = rng.normal(size=(hidden, n0)).astype(np.float32)
    b1 = rng.normal(size=n0).astype(np.float32)
    nets = YohoNetworks({"backbone.0.weight": w0, "backbone.0.bias": b0,
                         "backbone.1.weight": w1, "backbone.1.bias": b1}, {})
    hist = rng.random(size=(5, 60, feats)).astype(np.float32)
    literal = np.stack([np.maximum(hist[:, BIN_PERMUTATIONS[g]].reshape(5, -1) @ w0 + b0, 0) @ w1 + b1
                        for g in range(60)], axis=1)
    np.testing.assert_allclose(nets.backbone(hist), literal, rtol=1e-4, atol=1e-4)


def test_pca_local_frames_are_rotations_and_make_patches_invariant(rng):
    from yoho.features import Patches, pca_local_frames
    from yoho.geometry import random_rotations

    # Anisotropic patches (distinct eigenvalues, skewed along each axis) so the frame is unique.
    offsets = (rng.normal(size=(5, 120, 3)) * [0.12, 0.06, 0.02] + [0.03, 0.02, 0.01]).astype(np.float32)
    valid = rng.random((5, 120)) < 0.9
    patches = Patches(offsets * valid[..., None], valid)
    R = pca_local_frames(patches)
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)
    Q = random_rotations(5, seed=2)
    turned = patches.rotated(Q)
    R2 = pca_local_frames(turned)
    canon = np.einsum("nij,nkj->nki", R, patches.offsets)
    canon2 = np.einsum("nij,nkj->nki", R2, turned.offsets)
    np.testing.assert_allclose(canon2, canon, atol=1e-5)


LEARNED = PatchConfig(radius=0.3, support_voxel=0.02, channels=CHANNELS[:3], learned_channels=3)


def random_point_channels(rng, hidden=6, c=LEARNED.learned_channels):
    """A random numpy point network of the learned channels (invariants -> c values)."""
    params = {"point_mlp.0.weight": rng.normal(size=(len(POINT_INVARIANTS), hidden)).astype(np.float32),
              "point_mlp.0.bias": rng.normal(size=hidden).astype(np.float32),
              "point_mlp.1.weight": rng.normal(size=(hidden, c)).astype(np.float32),
              "point_mlp.1.bias": rng.normal(size=c).astype(np.float32)}
    return YohoNetworks(params, {}).point_channels


@pytest.fixture
def learned_patches(rng):
    """Random patches with normals and surface variation, read from a support cloud."""
    return random_patches(rng, LEARNED, 0.3, 900)


@pytest.mark.parametrize("m", range(60))
def test_learned_channels_rotating_patch_permutes_bins(learned_patches, rng, m):
    """Learned channels are functions of invariants: all 60 rotations permute the bins exactly."""
    point_channels = random_point_channels(np.random.default_rng(7))
    R = np.broadcast_to(G.ROTATIONS[m], (len(learned_patches), 3, 3))
    rotated = bin_patches(learned_patches.rotated(R), cfg=LEARNED, point_channels=point_channels)
    base = bin_patches(learned_patches, cfg=LEARNED, point_channels=point_channels)
    np.testing.assert_allclose(rotated, base[:, BIN_PERMUTATIONS[m]], atol=1e-6)


def test_point_invariants_ignore_rotation_and_the_normals_sign(learned_patches, rng):
    inv = point_invariants(learned_patches, LEARNED)
    assert inv.shape == (*learned_patches.valid.shape, len(POINT_INVARIANTS))
    R = quaternion_to_matrix(rng.normal(size=(len(learned_patches), 4)))
    np.testing.assert_allclose(point_invariants(learned_patches.rotated(R), LEARNED), inv, atol=1e-5)
    flipped = dataclasses.replace(learned_patches, normals=-learned_patches.normals,
                                  centre_normals=-learned_patches.centre_normals)
    np.testing.assert_allclose(point_invariants(flipped, LEARNED), inv, atol=1e-6)
    v = learned_patches.valid
    assert np.all((inv[v][:, 0] > 0) & (inv[v][:, 0] <= 1.0 + 1e-6))  # r / R
    assert np.all((inv[v][:, 1:3] >= 0) & (inv[v][:, 1:3] <= 1.0 + 1e-6))
    assert np.all(np.where(v, inv[..., 3], 0).sum(axis=1) >= 0)  # heights: non-negative mean
    assert np.all((inv[v][:, 4] >= 0) & (inv[v][:, 4] <= 1.0 + 1e-6))


def test_learned_channels_follow_the_fixed_ones(learned_patches, rng):
    point_channels = random_point_channels(rng)
    full = bin_patches(learned_patches, cfg=LEARNED, point_channels=point_channels)
    s, fixed = LEARNED.n_shells, len(LEARNED.channels)
    assert full.shape[2] == LEARNED.bin_features == s * (fixed + LEARNED.learned_channels)
    np.testing.assert_allclose(full[..., :s * fixed],
                               bin_patches(learned_patches, cfg=dataclasses.replace(LEARNED, learned_channels=0)),
                               atol=1e-7)
    # a point network that outputs 1 everywhere makes every learned channel the density
    ones = bin_patches(learned_patches, cfg=LEARNED, point_channels=lambda inv: np.ones((*inv.shape[:2], 3)))
    np.testing.assert_allclose(ones[..., s * fixed:], np.tile(full[..., :s], 3), atol=1e-6)


def test_learned_channels_need_their_network_and_a_single_scale(learned_patches):
    with pytest.raises(ValueError, match="point_channels"):
        bin_patches(learned_patches, cfg=LEARNED)
    with pytest.raises(ValueError, match="context"):
        PatchConfig(learned_channels=2, context_radius=0.6)
    with pytest.raises(ValueError, match="variation"):
        point_invariants(dataclasses.replace(learned_patches, variation=None), LEARNED)


# ---------------------------------------------------------------- several orbits, sharper kernels

FINE = PatchConfig(n_orbits=3, kappa=24.0, channels=("density", "normal_incidence", "normal_alignment",
                                                     "normal_directions"))


def test_every_orbit_is_generic_and_the_union_spread():
    from yoho.features import ORBIT_SEEDS, bin_directions

    dirs = bin_directions(len(ORBIT_SEEDS)).reshape(-1, 3)
    assert len(np.unique(np.round(dirs, 6), axis=0)) == 60 * len(ORBIT_SEEDS)
    np.testing.assert_allclose(bin_directions(1)[0], BIN_DIRECTIONS)
    for n, least in ((1, 19.0), (2, 17.5), (3, 12.0), (4, 10.0)):  # the ORBIT_SEEDS docstring's angles
        d = bin_directions(n).reshape(-1, 3)
        cos = d @ d.T
        np.fill_diagonal(cos, -1.0)
        assert np.degrees(np.arccos(cos.max())) > least
    with pytest.raises(ValueError, match="n_orbits"):
        PatchConfig(n_orbits=len(ORBIT_SEEDS) + 1)
    with pytest.raises(ValueError, match="one orbit"):
        PatchConfig(n_orbits=2, learned_channels=2)


@pytest.mark.parametrize("m", range(60))
def test_several_orbits_rotating_patch_permutes_rows(normal_patches, m):
    """Three orbits, sharp kernels, every channel: rotating the patch by R_g permutes the 60
    rows exactly, the same permutation for every orbit."""
    R = np.broadcast_to(G.ROTATIONS[m], (len(normal_patches), 3, 3))
    base = bin_patches(normal_patches, cfg=FINE)
    assert base.shape == (len(normal_patches), 60, FINE.bin_features) and FINE.bin_features == 3 * 4 * 4
    np.testing.assert_allclose(bin_patches(normal_patches.rotated(R), cfg=FINE), base[:, BIN_PERMUTATIONS[m]],
                               atol=1e-6)


def test_several_orbits_layout_is_orbit_major(normal_patches):
    """Orbit o's block of the last axis is the histogram over that orbit's directions: the
    one-orbit histogram is the first block up to the normalisation over all orbits, and the
    density sums to 1 over every orbit together."""
    one = dataclasses.replace(FINE, n_orbits=1)
    h1, h3 = bin_patches(normal_patches, cfg=one), bin_patches(normal_patches, cfg=FINE)
    per = FINE.bin_features // 3
    dens = h3.reshape(len(h3), 60, 3, per)[..., :FINE.n_shells]
    np.testing.assert_allclose(dens.sum(axis=(1, 2, 3)), 1.0, atol=1e-5)
    first = h3[..., :per]
    ratio = h1[..., :FINE.n_shells].sum(axis=(1, 2)) / first[..., :FINE.n_shells].sum(axis=(1, 2))
    assert np.all(ratio > 1.5)  # the first orbit holds about a third of each point's vote
    assert np.corrcoef(h1[..., :per].ravel(), first.ravel())[0, 1] > 0.9


def test_sharper_kernels_concentrate_the_vote():
    """One point: with kappa 24 its nearest bin gets a larger share than with kappa 8."""
    off = (BIN_DIRECTIONS[:1] * 0.1)[None].astype(np.float32)  # (1, 1, 3) along bin 0
    valid = np.ones((1, 1), bool)
    soft = bin_patches(off, valid, PatchConfig())[0, :, 1]
    sharp = bin_patches(off, valid, PatchConfig(kappa=24.0))[0, :, 1]
    assert soft.argmax() == sharp.argmax() == 0 and sharp[0] > 2 * soft[0]


# ---------------------------------------------------------------- the points encoding (YOHO-PN)

POINTS = PatchConfig(encoding="points", max_neighbours=48)


def random_point_networks(rng, widths=(8, 12), head=(10, 6)):
    p = {}
    dims = [11, *widths]
    for k, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        p[f"point_net.{k}.weight"] = rng.normal(size=(a, b)).astype(np.float32) / np.sqrt(a)
        p[f"point_net.{k}.bias"] = rng.normal(size=b).astype(np.float32) * 0.1
    dims = [widths[-1], *head]
    for k, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        p[f"backbone.{k}.weight"] = rng.normal(size=(a, b)).astype(np.float32) / np.sqrt(a)
        p[f"backbone.{k}.bias"] = rng.normal(size=b).astype(np.float32) * 0.1
    return YohoNetworks(p, {})


@pytest.fixture
def point_patches(rng):
    cloud = rng.uniform(-0.3, 0.3, size=(900, 3))
    return extract_patches(support_cloud(cloud, POINTS), rng.uniform(-0.05, 0.05, size=(4, 3)), POINTS)


def test_point_inputs_layout(point_patches):
    from yoho.features import POINT_INPUTS, point_inputs

    x = point_inputs(point_patches, POINTS)
    assert x.shape == (4, POINTS.max_neighbours, POINT_INPUTS) and POINTS.bin_features == POINT_INPUTS
    np.testing.assert_array_equal(x[..., 11], point_patches.valid)
    np.testing.assert_allclose(np.linalg.norm(x[..., 3:6], axis=-1)[point_patches.valid], 1.0, atol=1e-5)
    assert not np.any(x[~point_patches.valid])  # padding is all zeros
    assert np.abs(x[..., 0:3]).max() <= 1.0 + 1e-6  # offsets over the radius


@pytest.mark.parametrize("m", range(60))
def test_point_backbone_rotating_patch_permutes_rows(rng, point_patches, m):
    """Exact equivariance of the point network over all 60 rotations: rotating the patch by
    R_m gives f0'[g] = f0[index(R_g R_m)]; each row g is the network on R_g · patch."""
    from yoho.features import point_inputs

    nets = random_point_networks(np.random.default_rng(5))
    R = np.broadcast_to(G.ROTATIONS[m], (len(point_patches), 3, 3))
    f0 = nets.backbone(point_inputs(point_patches, POINTS))
    f0_rot = nets.backbone(point_inputs(point_patches.rotated(R), POINTS))
    np.testing.assert_allclose(f0_rot, f0[:, G.MULTIPLICATION[:, m]], atol=1e-5)


def test_point_backbone_row_is_the_network_on_the_rotated_copy(point_patches):
    """Row g equals the literal point network on R_g · patch (copy 0 is the identity)."""
    from yoho.features import point_inputs

    nets = random_point_networks(np.random.default_rng(6))
    f0 = nets.backbone(point_inputs(point_patches, POINTS))
    for g in (0, 17, 59):
        R = np.broadcast_to(G.ROTATIONS[g], (len(point_patches), 3, 3))
        np.testing.assert_allclose(f0[:, g], nets.backbone(point_inputs(point_patches.rotated(R), POINTS))[:, 0],
                                   atol=1e-5)


def test_point_backbone_ignores_normal_signs_and_padding(point_patches):
    from yoho.features import point_inputs

    nets = random_point_networks(np.random.default_rng(7))
    x = point_inputs(point_patches, POINTS)
    flipped = x.copy()
    flipped[..., 3:6] *= -1
    np.testing.assert_allclose(nets.backbone(flipped), nets.backbone(x), atol=1e-6)
    padded = np.concatenate([x, np.zeros((len(x), 5, x.shape[-1]), np.float32)], axis=1)
    np.testing.assert_allclose(nets.backbone(padded), nets.backbone(x), atol=1e-6)
    with pytest.raises(ValueError, match="points encoding"):
        PatchConfig(encoding="points", learned_channels=2)
