"""Torch versions of the three YOHO networks, and their export to numpy weights.

The layer layout matches :mod:`yoho.nn` exactly; :func:`export_weights` folds each BatchNorm
into the preceding linear map so that the numpy forward pass equals the torch one in eval mode.
"""

from __future__ import annotations

import json

import numpy as np
import torch
from torch import nn

from yoho import group as G
from yoho.features import BIN_DIRECTIONS, POINT_INVARIANTS, PatchConfig
from yoho.nn import CONJUGATION

MULTIPLICATION_T = torch.as_tensor(G.MULTIPLICATION)
CONJUGATION_T = torch.as_tensor(CONJUGATION, dtype=torch.float32)


FOURIER_BASIS_T = torch.as_tensor(G.FOURIER_BASIS, dtype=torch.float32)
INVERSE_T = torch.as_tensor(G.INVERSE)


def _fourier_blocks(elements) -> list[tuple[int, int, torch.Tensor]]:
    return [(start, size, torch.as_tensor(blocks, dtype=torch.float32))
            for start, size, blocks in G.neighbourhood_fourier_blocks(elements)]


FOURIER_BLOCKS_T = _fourier_blocks(G.NEIGHBOURHOOD)
FOURIER_BLOCKS_ALL_T = _fourier_blocks(np.arange(60))


def fourier_group_conv(x: torch.Tensor, w: torch.Tensor, blocks) -> torch.Tensor:
    """sum_k L_{h_k} x W_k over the elements of ``blocks``, computed in the Fourier basis of G
    (see yoho.nn.spectral_group_conv_kernels): (B, 60, c_in), w (K, c_in, c_out) -> (B, 60, c_out)."""
    b, _, c_in = x.shape
    c_out = w.shape[2]
    coeff = torch.einsum("gh,bgc->bhc", FOURIER_BASIS_T, x)
    parts = []
    for start, size, blk in blocks:
        kernel = torch.einsum("kab,kij->jaib", w, blk).reshape(size * c_in, size * c_out)
        block = coeff[:, start:start + size, :].reshape(b, size * c_in)
        parts.append((block @ kernel).reshape(b, size, c_out))
    return torch.einsum("gh,bhc->bgc", FOURIER_BASIS_T, torch.cat(parts, dim=1))


class GroupConv(nn.Module):
    """out[g] = sum_k W_k f[index(H_k R_g)] + b, optionally followed by BatchNorm and ReLU."""

    def __init__(self, c_in: int, c_out: int, norm_act: bool = True):
        super().__init__()
        self.linear = nn.Linear(13 * c_in, c_out)
        self.bn = nn.BatchNorm1d(c_out) if norm_act else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, 60, c_in)
        # Computed in the Fourier basis of G, where the convolution is block diagonal: about
        # 15x fewer operations than the dense (60 c_in, 60 c_out) form, equal up to rounding.
        b, _, c_in = x.shape
        w = self.linear.weight.T.reshape(13, c_in, -1)
        y = fourier_group_conv(x, w, FOURIER_BLOCKS_T) + self.linear.bias
        if self.bn is not None:
            y = torch.relu(self.bn(y.reshape(b * 60, -1)).reshape(b, 60, -1))
        return y


class MLP(nn.Module):
    """Linear layers with BatchNorm + ReLU between them (none after the last)."""

    def __init__(self, dims: list[int], batch_norm: bool = True):
        super().__init__()
        self.linears = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.bns = nn.ModuleList(nn.BatchNorm1d(b) if batch_norm else nn.Identity() for b in dims[1:-1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (R, dims[0])
        for k, lin in enumerate(self.linears):
            x = lin(x)
            if k < len(self.bns):
                x = torch.relu(self.bns[k](x))
        return x


class Backbone(nn.Module):
    """phi on the 60 rotated histograms: (B, 60, S) histograms -> f0 (B, 60, n0).

    Row g is the MLP of hist[BIN_PERMUTATIONS[g]]. The first layer over the 60 copies is a
    group correlation and runs in the Fourier basis (as yoho.nn.YohoNetworks.backbone).
    """

    def __init__(self, n_bins: int, dims: list[int]):
        super().__init__()
        self.mlp = MLP([n_bins] + dims, batch_norm=False)

    def forward(self, hist: torch.Tensor) -> torch.Tensor:
        b, _, s = hist.shape
        first = self.mlp.linears[0]
        w = first.weight.T.reshape(60, s, -1)[INVERSE_T]  # W_{h^-1}, see yoho.nn
        x = fourier_group_conv(hist[:, INVERSE_T, :], w, FOURIER_BLOCKS_ALL_T) + first.bias
        x = x.reshape(b * 60, -1)
        for k, lin in enumerate(self.mlp.linears[1:]):
            x = lin(torch.relu(x))
        return x.reshape(b, 60, -1)


ROTATIONS_T = torch.as_tensor(G.ROTATIONS, dtype=torch.float32)


class PointBackbone(nn.Module):
    """The paper's YOHO-PN backbone: a point network on each of the 60 rotated copies of a
    patch, (B, K, 12) points (:func:`yoho.features.point_inputs`) -> f0 (B, 60, n0), as
    :meth:`yoho.nn.YohoNetworks.point_backbone` computes it.

    ``widths`` are the per-point layers (the first reads the rotated offset, the rotated normal
    through an absolute value, and the invariants); ``head`` the MLP after the max pool.
    """

    def __init__(self, widths: list[int], head: list[int]):
        super().__init__()
        dims = [11] + widths
        self.point = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.head = MLP([widths[-1]] + head, batch_norm=False)

    def forward(self, pts: torch.Tensor) -> torch.Tensor:
        b, k, _ = pts.shape
        first = self.point[0]
        w = first.weight.T  # (11, C)
        w_x = torch.einsum("gji,jc->igc", ROTATIONS_T, w[0:3]).reshape(3, -1)  # block g: R_g^T W_x
        w_n = torch.einsum("gji,jc->igc", ROTATIONS_T, w[3:6]).reshape(3, -1)
        c1 = w.shape[1]
        h = (pts[..., 0:3] @ w_x).reshape(b, k, 60, c1) + (pts[..., 3:6] @ w_n).abs().reshape(b, k, 60, c1)
        h = h + (pts[..., 6:11] @ w[6:11] + first.bias)[:, :, None, :]
        x = torch.relu(h)
        for lin in self.point[1:]:
            x = torch.relu(lin(x))
        x = x * pts[..., 11, None, None]  # padding out of the max (the values are >= 0)
        pooled = x.max(dim=1).values  # (B, 60, C)
        return self.head(pooled.reshape(b * 60, -1)).reshape(b, 60, -1)


class Embedder(nn.Module):
    """Four group convolutions plus a residual from f0; returns (f_l row-normalised, d)."""

    def __init__(self, channels: int, layers: int = 4):
        super().__init__()
        self.convs = nn.ModuleList(GroupConv(channels, channels, norm_act=k < layers - 1)
                                   for k in range(layers))

    def forward(self, f0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = f0
        for conv in self.convs:
            x = conv(x)
        x = x + f0
        d = nn.functional.normalize(x.mean(dim=1), dim=-1)
        return nn.functional.normalize(x, dim=-1), d


class Regressor(nn.Module):
    """Rotation residual regressor: an optional per-element linear projection of the input,
    three group convs, a per-element MLP, and the equivariant average of the 60 estimates."""

    def __init__(self, c_in: int, channels: int, mlp: list[int], projection: int = 0):
        super().__init__()
        # A per-element linear map commutes with the group action; it makes the first group
        # conv act on ``projection`` instead of c_in channels (a low-rank first layer).
        self.project = nn.Linear(c_in, projection) if projection else None
        c_conv = projection or c_in
        self.convs = nn.ModuleList([GroupConv(c_conv, channels), GroupConv(channels, channels),
                                    GroupConv(channels, channels)])
        self.mlp = MLP([channels] + mlp + [4])
        with torch.no_grad():
            self.mlp.linears[-1].bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, 60, c_in) -> (B, 4)
        if self.project is not None:
            x = self.project(x)
        for conv in self.convs:
            x = conv(x)
        b = x.shape[0]
        per_element = self.mlp(x.reshape(b * 60, -1)).reshape(b, 60, 4)
        q = torch.einsum("gij,bgj->bi", CONJUGATION_T, per_element) / 60.0
        return nn.functional.normalize(q, dim=-1)


BIN_DIRECTIONS_T = torch.as_tensor(BIN_DIRECTIONS, dtype=torch.float32)


def learned_histogram(offsets: torch.Tensor, valid: torch.Tensor, values: torch.Tensor,
                      cfg: PatchConfig) -> torch.Tensor:
    """The learned channels' block of :func:`yoho.features.bin_patches`, differentiable in the
    point values: offsets (B, K, 3) metres, valid (B, K) bool, values (B, K, C) ->
    (B, 60, C S), channel-major, the same soft direction and shell weights as the numpy binning."""
    r = torch.linalg.norm(offsets, dim=-1)
    unit = offsets / r.clamp(min=1e-9)[..., None]
    ang = torch.exp(unit @ (cfg.kappa * BIN_DIRECTIONS_T.T) - cfg.kappa)  # (B, K, 60)
    ang = ang / ang.sum(dim=-1, keepdim=True).clamp(min=1e-30)
    s_count = cfg.n_shells
    centres = (torch.arange(s_count, dtype=torch.float32) + 0.5) / s_count
    shell = (1.0 - (r[..., None] / cfg.radius - centres).abs() * s_count).clamp(min=0.0)  # (B, K, S)
    w = valid.float()
    total = w.sum(dim=1).clamp(min=1.0)
    shell = shell * (w / shell.sum(dim=-1).clamp(min=1e-9) / total[:, None])[..., None]
    weight = (values[..., :, None] * shell[..., None, :]).reshape(*shell.shape[:2], -1)
    return ang.transpose(1, 2) @ weight


class YohoModel(nn.Module):
    """All three networks with the architecture hyper-parameters in ``arch``, and the per-point
    network of the learned channels when ``arch["patch"]`` has some."""

    def __init__(self, arch: dict):
        super().__init__()
        self.arch = arch
        n0 = arch["n0"]
        self.patch = PatchConfig(**arch["patch"]) if "patch" in arch else PatchConfig()
        c = self.patch.learned_channels
        self.point_mlp = (MLP([len(POINT_INVARIANTS)] + arch.get("point_mlp", [16]) + [c], batch_norm=False)
                          if c else None)
        if self.patch.encoding == "points":
            self.backbone = PointBackbone(arch.get("point_net", [32, 64]), arch["backbone"] + [n0])
        else:
            self.backbone = Backbone(60 * arch["bin_features"], arch["backbone"] + [n0])
        self.embedder = Embedder(n0, arch["embedder_layers"])
        self.regressor = Regressor(4 * n0, arch["regressor_channels"], arch["regressor_mlp"],
                                   arch.get("regressor_projection", 0))

    def histograms(self, hist: torch.Tensor, offsets: torch.Tensor | None = None,
                   valid: torch.Tensor | None = None, invariants: torch.Tensor | None = None) -> torch.Tensor:
        """The backbone's input: the fixed channels' histograms (B, 60, F) with the learned
        channels' block appended from the patches' offsets (B, K, 3), valid (B, K) and point
        invariants (B, K, 5); ``hist`` alone without learned channels."""
        if self.point_mlp is None:
            return hist
        b, k, m = invariants.shape
        values = torch.sigmoid(self.point_mlp(invariants.reshape(b * k, m))).reshape(b, k, -1)
        return torch.cat([hist, learned_histogram(offsets, valid, values, self.patch)], dim=-1)


DEFAULT_ARCH = {"bin_features": 4, "n0": 64, "backbone": [128], "embedder_layers": 4,
                "regressor_channels": 32, "regressor_projection": 32, "regressor_mlp": [64, 32]}


def _fold(linear: nn.Linear, bn: nn.BatchNorm1d | None) -> tuple[np.ndarray, np.ndarray]:
    w = linear.weight.detach().double().numpy().T  # (in, out)
    b = linear.bias.detach().double().numpy()
    if bn is not None and isinstance(bn, nn.BatchNorm1d):
        scale = (bn.weight.detach().double() / torch.sqrt(bn.running_var.double() + bn.eps)).numpy()
        w = w * scale
        b = (b - bn.running_mean.double().numpy()) * scale + bn.bias.detach().double().numpy()
    return w.astype(np.float32), b.astype(np.float32)


def export_weights(model: YohoModel, path, extra_config: dict) -> None:
    """Write the numpy weights file read by :class:`yoho.nn.YohoNetworks`."""
    params: dict[str, np.ndarray] = {}

    def put(prefix, k, wb):
        params[f"{prefix}.{k}.weight"], params[f"{prefix}.{k}.bias"] = wb

    if isinstance(model.backbone, PointBackbone):
        for k, lin in enumerate(model.backbone.point):
            put("point_net", k, _fold(lin, None))
        head = model.backbone.head.linears
    else:
        head = model.backbone.mlp.linears
    for k, lin in enumerate(head):
        put("backbone", k, _fold(lin, None))
    if model.point_mlp is not None:
        for k, lin in enumerate(model.point_mlp.linears):
            put("point_mlp", k, _fold(lin, None))
    for k, conv in enumerate(model.embedder.convs):
        put("embedder", k, _fold(conv.linear, conv.bn))
    if model.regressor.project is not None:
        put("regressor_project", 0, _fold(model.regressor.project, None))
    for k, conv in enumerate(model.regressor.convs):
        put("regressor_conv", k, _fold(conv.linear, conv.bn))
    mlp = model.regressor.mlp
    for k, lin in enumerate(mlp.linears):
        put("regressor_mlp", k, _fold(lin, mlp.bns[k] if k < len(mlp.bns) else None))
    config = {"arch": model.arch, **extra_config}
    np.savez_compressed(path, config=np.array(json.dumps(config)), **params)
