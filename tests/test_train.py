"""`yoho train --quick` on the real data (skipped where ../shared/data is absent)."""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.mark.skipif(not (DATA / "3dmatch_test_predator").is_dir(), reason="shared data not present")
def test_quick_training_exports_working_weights(tmp_path):
    from yoho.nn import YohoNetworks
    from yoho.train.trainer import TrainConfig, train

    out = tmp_path / "w.npz"
    result = train(TrainConfig(data_root=str(DATA), out=str(out), quick=True), log=lambda m: None)
    assert [h["stage"] for h in result["history"]] == ["backbone", "embedder", "regressor"]
    assert all(np.isfinite(h["loss"]) for h in result["history"])
    nets = YohoNetworks.load(out)
    hist = np.random.default_rng(0).random((3, 60, nets.patch_config.bin_features)).astype(np.float32)
    fl, d = nets.embed(nets.backbone(hist))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    assert nets.config["n_train_patch_pairs"] > 0


@pytest.mark.skipif(not (DATA / "3dmatch_test_predator").is_dir(), reason="shared data not present")
def test_quick_training_with_learned_channels_gives_a_working_extractor(tmp_path):
    from yoho.nn import YohoNetworks
    from yoho.pipeline import YohoExtractor
    from yoho.synthetic import example_pair
    from yoho.train.trainer import TrainConfig, train

    out = tmp_path / "w.npz"
    patch = {"channels": ["density", "normal_incidence"], "learned_channels": 2}
    train(TrainConfig(data_root=str(DATA), out=str(out), quick=True, patch=patch), log=lambda m: None)
    nets = YohoNetworks.load(out)
    assert nets.patch_config.learned_channels == 2 and nets.patch_config.bin_features == 4 * 4
    assert nets.params["point_mlp.1.weight"].shape[1] == 2
    feats = YohoExtractor(nets).extract(example_pair(0).source, seed=0)
    np.testing.assert_allclose(np.linalg.norm(feats["descriptors"], axis=1), 1.0, atol=1e-5)


def test_default_batches_are_the_plain_random_permutation():
    from yoho.train.trainer import batch_order

    pair = np.repeat(np.arange(10), 30)
    batches = batch_order(pair, 64, 0, np.random.default_rng([0, 1, 2]))
    perm = np.random.default_rng([0, 1, 2]).permutation(len(pair))
    assert len(batches) == len(pair) // 64
    np.testing.assert_array_equal(np.concatenate(batches), perm[: len(batches) * 64])


def test_pair_batches_hold_whole_chunks_of_single_fragment_pairs():
    from yoho.train.trainer import batch_order

    pair = np.repeat(np.arange(12), [40] * 6 + [15] * 6)  # six pairs hold fewer than a chunk
    batches = batch_order(pair, 64, 4, np.random.default_rng(0))
    assert batches and all(len(b) == 64 for b in batches)
    used = np.concatenate(batches)
    assert len(np.unique(used)) == len(used)  # no patch pair twice in an epoch
    assert set(pair[used]) <= set(range(6))  # pairs with fewer than 16 patch pairs give no chunk
    for b in batches:
        chunks = pair[b].reshape(4, 16)
        assert (chunks == chunks[:, :1]).all()  # each chunk from one fragment pair


def test_near_patch_pairs_of_one_fragment_pair_are_no_negatives():
    import torch

    from yoho.train.trainer import batch_hard_loss, near_in_same_pair

    batch = {"pair": torch.tensor([0, 0, 1, 0]),
             "position": torch.tensor([[0.0, 0, 0], [0.05, 0, 0], [0.05, 0, 0], [1.0, 0, 0]])}
    near = near_in_same_pair(batch, 0.1)
    expected = torch.tensor([[1, 1, 0, 0], [1, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=torch.bool)
    assert torch.equal(near, expected)  # the same position in another fragment pair is no neighbour
    assert near_in_same_pair(batch, 0.0) is None
    # Row 1 duplicates row 0: as a negative it makes the loss of rows 0 and 1 high; excluded, it does not.
    d = torch.nn.functional.normalize(torch.tensor([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]), dim=1)
    plain, masked = batch_hard_loss(d, d), batch_hard_loss(d, d, near)
    assert masked < plain
    assert torch.isclose(batch_hard_loss(d, d, torch.zeros(4, 4, dtype=torch.bool)), plain)


def test_triplet_loss_is_the_hardest_negatives_margin_on_squared_distances():
    import torch

    from yoho.train.trainer import TRIPLET_MARGIN, TrainConfig, batch_hard_loss, triplet_loss

    # Unit descriptors in the plane: row i's positive at angle_i; row 1's lies near row 0's anchor.
    d = torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    angles = torch.tensor([0.45, 0.72, np.pi])
    d_pos = torch.stack([torch.cos(angles), torch.sin(angles)], dim=1)
    sq = ((d[:, None] - d_pos[None]) ** 2).sum(-1)  # (3, 3) squared distances
    hardest = torch.stack([sq[i][torch.arange(3) != i].min() for i in range(3)])
    expected = torch.clamp(torch.diagonal(sq) - hardest + TRIPLET_MARGIN, min=0).mean()
    assert expected > 0  # row 0's nearest negative (row 1's positive) is within its margin
    assert torch.isclose(triplet_loss(d, d_pos), expected, atol=1e-6)
    # Far apart negatives satisfy the margin: no loss, unlike the paper's formula, which is never 0.
    far = torch.eye(3)
    assert triplet_loss(far, far) == 0 and batch_hard_loss(far, far) != 0
    # A row whose only negatives are masked out has no hardest negative closer than infinity.
    assert triplet_loss(d, d, torch.ones(3, 3, dtype=torch.bool)) == 0
    with pytest.raises(ValueError, match="descriptor_loss"):
        TrainConfig(data_root=".", out="x.npz", descriptor_loss="hinge")


def test_triplet_loss_pulls_harder_than_the_papers_formula():
    """The paper's l1 divides by the sum over all negatives: its gradient on a batch of 128 is
    orders of magnitude below the triplet loss's, which is why the triplet loss was fitted."""
    import torch

    from yoho.train.trainer import batch_hard_loss, triplet_loss

    g = torch.Generator().manual_seed(0)
    a = torch.nn.functional.normalize(torch.randn(128, 32, generator=g), dim=1).requires_grad_()
    b = torch.nn.functional.normalize(a.detach() + 0.15 * torch.randn(128, 32, generator=g), dim=1)
    grad = {f.__name__: torch.autograd.grad(f(a, b), a)[0].norm() for f in (batch_hard_loss, triplet_loss)}
    assert grad["triplet_loss"] > 20 * grad["batch_hard_loss"]


def test_icp_shift_from_truth_is_small_for_the_truth_and_flags_an_offset_one():
    from yoho.geometry import make_transform
    from yoho.synthetic import example_pair
    from yoho.train.sources import FragmentPair, icp_shifts_from_truth

    ex = example_pair(0)
    right = FragmentPair("right", ex.source, ex.target, ex.T_target_source, "synthetic")
    off = FragmentPair("off", ex.source, ex.target, make_transform(np.eye(3), [0.12, 0.0, 0.0]) @ ex.T_target_source,
                       "synthetic")
    shift_right, shift_off = icp_shifts_from_truth([right, off])
    assert shift_right < 0.02
    assert 0.08 < shift_off < 0.16  # ICP pulls the offset ground truth back by ~0.12 m


def test_a_negative_icp_shift_limit_fails_when_the_config_is_built():
    from yoho.train.trainer import TrainConfig

    with pytest.raises(ValueError, match="max_icp_shift"):
        TrainConfig(data_root=".", out="w.npz", max_icp_shift=-0.1)


@pytest.mark.parametrize("arch, message", [
    (3, "arch must be a JSON object"),
    ({"widht": 64}, "unknown widht"),
    ({"bin_features": 8}, "unknown bin_features"),  # it follows from patch: an override would be dropped
    ({"n0": 0}, "n0 must be an integer >= 1"),
    ({"regressor_projection": -1}, "regressor_projection must be an integer >= 0"),
    ({"backbone": 256}, "backbone must be a list"),
    ({"regressor_mlp": [64, 0]}, "regressor_mlp must be a list"),
])
def test_an_arch_the_model_cannot_take_fails_when_the_config_is_built(arch, message):
    from yoho.train.trainer import TrainConfig

    with pytest.raises((ValueError, TypeError), match=message):
        TrainConfig(data_root=".", out="w.npz", arch=arch)


def test_every_arch_the_recipes_use_is_accepted():
    from yoho.train.trainer import TrainConfig

    for arch in ({}, {"backbone": [256, 128]}, {"backbone": [256, 256], "n0": 64, "point_mlp": [16]}):
        assert TrainConfig(data_root=".", out="w.npz", arch=arch).arch == arch
