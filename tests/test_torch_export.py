"""The numpy forward pass equals the torch one (eval mode) to 1e-5."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from yoho.nn import YohoNetworks  # noqa: E402
from yoho.train.models import DEFAULT_ARCH, YohoModel, export_weights  # noqa: E402


def _randomise_batchnorm(model, rng):
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.copy_(torch.as_tensor(rng.normal(size=m.num_features) * 0.1))
            m.running_var.copy_(torch.as_tensor(rng.uniform(0.5, 2.0, size=m.num_features)))
            m.weight.data.copy_(torch.as_tensor(rng.uniform(0.5, 1.5, size=m.num_features)))
            m.bias.data.copy_(torch.as_tensor(rng.normal(size=m.num_features) * 0.1))


@pytest.mark.parametrize("projection", [0, 12])
def test_numpy_matches_torch(tmp_path, rng, projection):
    torch.manual_seed(0)
    model = YohoModel({**DEFAULT_ARCH, "regressor_projection": projection}).eval()
    _randomise_batchnorm(model, rng)
    path = tmp_path / "w.npz"
    export_weights(model, path, {"tag": "test"})
    nets = YohoNetworks.load(path)
    hist = rng.random(size=(5, 60, DEFAULT_ARCH["bin_features"])).astype(np.float32)
    hist /= hist.sum(axis=(1, 2), keepdims=True)
    with torch.no_grad():
        f0_t = model.backbone(torch.as_tensor(hist))
        fl_t, d_t = model.embedder(f0_t)
        x = torch.cat([f0_t, fl_t, f0_t.flip(0), fl_t.flip(0)], dim=-1)
        q_t = model.regressor(x)
    f0_n = nets.backbone(hist)
    fl_n, d_n = nets.embed(f0_n)
    q_n = nets.regress(f0_n, fl_n, f0_n[::-1], fl_n[::-1])
    np.testing.assert_allclose(f0_n, f0_t.numpy(), atol=1e-5)
    np.testing.assert_allclose(fl_n, fl_t.numpy(), atol=1e-5)
    np.testing.assert_allclose(d_n, d_t.numpy(), atol=1e-5)
    q_t = q_t.numpy() * np.where(q_t.numpy()[:, :1] < 0, -1, 1)
    np.testing.assert_allclose(q_n, q_t, atol=1e-5)


def test_torch_group_conv_equals_the_gather_definition(rng):
    from yoho.nn import group_conv
    from yoho.train.models import GroupConv

    conv = GroupConv(6, 4, norm_act=False)
    x = rng.normal(size=(3, 60, 6)).astype(np.float32)
    with torch.no_grad():
        got = conv(torch.as_tensor(x)).numpy()
    w = conv.linear.weight.detach().numpy().T
    np.testing.assert_allclose(got, group_conv(x, w, conv.linear.bias.detach().numpy()), atol=1e-5)


@pytest.mark.parametrize("projection", [0, 12])
def test_regress_coarse_aligned_equals_regress_on_permuted_source(tmp_path, rng, projection):
    from yoho import group as G

    torch.manual_seed(1)
    model = YohoModel({**DEFAULT_ARCH, "regressor_projection": projection}).eval()
    _randomise_batchnorm(model, rng)
    export_weights(model, tmp_path / "w.npz", {"tag": "test"})
    nets = YohoNetworks.load(tmp_path / "w.npz")
    n0 = DEFAULT_ARCH["n0"]
    f0_q, fl_q, f0_p, fl_p = (rng.normal(size=(4, 60, n0)).astype(np.float32) for _ in range(4))
    coarse = np.array([0, 7, 33, 59])
    aligned = [np.stack([G.permute_group_feature(f[i], g) for i, g in enumerate(coarse)])
               for f in (f0_p, fl_p)]
    expected = nets.regress(f0_q, fl_q, *aligned)
    np.testing.assert_allclose(nets.regress_coarse_aligned(f0_q, fl_q, f0_p, fl_p, coarse),
                               expected, atol=1e-5)


def test_torch_backbone_is_the_mlp_of_every_permuted_histogram(rng):
    """The Fourier-basis first layer equals the literal 60 copies hist[BIN_PERMUTATIONS[g]]."""
    from yoho.features import BIN_PERMUTATIONS
    from yoho.train.models import Backbone

    torch.manual_seed(0)
    net = Backbone(60 * 12, [16, 8])
    hist = torch.as_tensor(rng.random(size=(3, 60, 12)).astype(np.float32))
    with torch.no_grad():
        literal = torch.stack([net.mlp(hist[:, BIN_PERMUTATIONS[g]].reshape(3, -1)) for g in range(60)], dim=1)
        np.testing.assert_allclose(net(hist).numpy(), literal.numpy(), atol=1e-5)


def test_learned_channels_numpy_equal_torch(tmp_path, rng):
    """The training path bins the learned channels in torch from the rotated offsets; the
    exported weights give the same histograms and backbone features in numpy."""
    import dataclasses

    from yoho.features import PatchConfig, bin_patches, extract_patches, point_invariants, support_cloud

    cfg = PatchConfig(support_voxel=0.02, channels=("density", "normal_incidence"), learned_channels=3)
    torch.manual_seed(1)
    model = YohoModel({**DEFAULT_ARCH, "bin_features": cfg.bin_features, "patch": dataclasses.asdict(cfg),
                       "point_mlp": [8]}).eval()
    path = tmp_path / "w.npz"
    export_weights(model, path, {"tag": "test"})
    nets = YohoNetworks.load(path)
    assert nets.patch_config == cfg
    patches = extract_patches(support_cloud(rng.uniform(-0.3, 0.3, size=(900, 3)), cfg),
                              rng.uniform(-0.05, 0.05, size=(5, 3)), cfg)
    hist_n = bin_patches(patches, cfg=cfg, point_channels=nets.point_channels)
    fixed = bin_patches(patches, cfg=dataclasses.replace(cfg, learned_channels=0))
    with torch.no_grad():
        hist_t = model.histograms(torch.as_tensor(fixed), torch.as_tensor(patches.offsets),
                                  torch.as_tensor(patches.valid), torch.as_tensor(point_invariants(patches, cfg)))
        f0_t = model.backbone(hist_t)
    np.testing.assert_allclose(hist_n, hist_t.numpy(), atol=1e-6)
    np.testing.assert_allclose(nets.backbone(hist_n), f0_t.numpy(), atol=1e-5)
    assert not np.allclose(hist_n[..., fixed.shape[2]:], 0.0)


def test_point_backbone_numpy_equals_torch(tmp_path, rng):
    """The points encoding's network (YOHO-PN) exports to the numpy backbone exactly."""
    import dataclasses

    from yoho.features import PatchConfig, extract_patches, point_inputs, support_cloud

    cfg = PatchConfig(encoding="points", max_neighbours=40)
    torch.manual_seed(2)
    model = YohoModel({**DEFAULT_ARCH, "bin_features": cfg.bin_features, "patch": dataclasses.asdict(cfg),
                       "point_net": [8, 16], "backbone": [12]}).eval()
    export_weights(model, tmp_path / "w.npz", {"tag": "test"})
    nets = YohoNetworks.load(tmp_path / "w.npz")
    patches = extract_patches(support_cloud(rng.uniform(-0.3, 0.3, size=(800, 3)), cfg),
                              rng.uniform(-0.05, 0.05, size=(6, 3)), cfg)
    x = point_inputs(patches, cfg)
    with torch.no_grad():
        f0_t = model.backbone(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(nets.backbone(x), f0_t, atol=1e-5)
    assert nets.patch_config.encoding == "points"
