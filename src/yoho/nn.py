"""Numpy inference of the YOHO networks from exported weights (no torch needed).

Three networks, trained in this order by ``yoho train`` (see :mod:`yoho.train`):

* backbone phi: an MLP applied to each of the 60 rotated histograms -> f0 (N, 60, n0), with
  the per-point network of the learned channels (when the patch has some) trained beside it;
* group feature embedder: 4 group convolutions over the 13-element neighbourhood (BatchNorm
  folded into the weights at export, ReLU between layers) plus a residual from f0 -> f_l;
  the invariant descriptor d is the mean of f_l over G, L2-normalised, and f_l is
  L2-normalised per group element;
* rotation residual regressor eta: a per-element linear projection of
  [f0_q; fl_q; P_Rc f0_p; P_Rc fl_p], 3 group convolutions, then a per-element 3-layer MLP
  that outputs a quaternion Q_g for every element. Row g sees the pair rotated by R_g, whose
  residual is R_g R_eps R_g^T, so each Q_g is mapped back, R_g^T Q_g R_g, and the 60
  estimates are averaged (an equivariant average pool).

Group convolutions run in the Fourier basis of G (:func:`spectral_group_conv`). Weights are
stored in an .npz: arrays named ``<net>.<layer>.weight`` / ``.bias`` and a JSON string
``config``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from yoho import group as G
from yoho.errors import InputError, YohoError
from yoho.features import PatchConfig
from yoho.geometry import matrix_to_quaternion

DEFAULT_WEIGHTS = Path(__file__).parent / "weights" / "yoho_pn.npz"
SECOND_WEIGHTS = DEFAULT_WEIGHTS.with_name("yoho_pn_two_scale.npz")
"""The shipped second network (the two-scale recipe: a second, coarse patch scale), which
``second_weights="shipped"`` names (:func:`second_weights_path`)."""


def second_weights_path(name: str | None) -> str | None:
    """The weights file of a second network: "shipped" is :data:`SECOND_WEIGHTS`, None none,
    anything else a path. Raises InputError when "shipped" is asked of a package without it."""
    if name != "shipped":
        return name
    if not SECOND_WEIGHTS.is_file():
        raise InputError(f"this installation has no shipped second network ({SECOND_WEIGHTS.name}); "
                        "give a weights .npz instead")
    return str(SECOND_WEIGHTS)


def _conjugation_matrices() -> NDArray[np.float64]:
    """(60, 4, 4) C_g with quat(R_g^T R(Q) R_g) = C_g @ Q for (w, x, y, z) quaternions."""
    qg = matrix_to_quaternion(G.ROTATIONS)  # (60, 4)

    def left(q):  # matrix of q ⊗ .
        w, x, y, z = q
        return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])

    def right(q):  # matrix of . ⊗ q
        w, x, y, z = q
        return np.array([[w, -x, -y, -z], [x, w, z, -y], [y, -z, w, x], [z, y, -x, w]])

    conj = np.array([1.0, -1.0, -1.0, -1.0])
    return np.stack([left(q * conj) @ right(q) for q in qg])


CONJUGATION: NDArray[np.float64] = _conjugation_matrices()


def relu(x: NDArray) -> NDArray:
    return np.maximum(x, 0.0)


def mlp(x: NDArray, layers: list[tuple[NDArray, NDArray]]) -> NDArray:
    """Rows (M, F) through linear layers [(W, b), ...] with a ReLU between them (none after
    the last)."""
    for k, (w, b) in enumerate(layers):
        x = x @ w + b
        if k < len(layers) - 1:
            x = relu(x)
    return x


def group_conv(feature: NDArray, weight: NDArray, bias: NDArray) -> NDArray:
    """Group convolution (paper eq. 2): (N, 60, c_in) -> (N, 60, c_out).

    weight is (13 * c_in, c_out) with rows ordered (neighbour k, channel c).
    """
    n, _, c = feature.shape
    gathered = feature[:, G.NEIGHBOURS, :].reshape(n * 60, 13 * c)
    return (gathered @ weight + bias).reshape(n, 60, -1)


def spectral_group_conv_kernels(weight: NDArray, elements: NDArray[np.int64] = G.NEIGHBOURHOOD
                                ) -> list[NDArray[np.float32]]:
    """The group convolution in the Fourier basis of G: one small matrix per irreducible block.

    In the basis U = ``group.FOURIER_BASIS`` every left translation is block diagonal, so the
    convolution sum_k L_{H_k} F W_k becomes, per block of size d, one (d c_in, d c_out) matrix
    on the block's (d, c_in) coefficients: 244 c_in c_out multiply-adds per batch element
    instead of the 3600 c_in c_out of the dense (60 c_in, 60 c_out) form.

    Args:
        weight: (K c_in, c_out), rows ordered (element k, channel c), as in :func:`group_conv`.
        elements: the K group elements h_k of sum_k L_{h_k} F W_k (default the 13 of H).
    """
    c_out = weight.shape[1]
    c_in = weight.shape[0] // len(elements)
    w = weight.reshape(len(elements), c_in, c_out).astype(np.float64)
    kernels = []
    for _, size, blocks in G.neighbourhood_fourier_blocks(elements):  # blocks: (K, d, d)
        k = np.einsum("kab,kij->jaib", w, blocks).reshape(size * c_in, size * c_out)
        kernels.append(k.astype(np.float32))
    return kernels


def spectral_group_conv(x: NDArray, kernels: list[NDArray], bias: NDArray) -> NDArray[np.float32]:
    """Group convolution of group-major features: (60, N, c_in) -> (60, N, c_out).

    Equal to :func:`group_conv` up to float rounding, for ``kernels`` from
    :func:`spectral_group_conv_kernels`. The group-major layout makes both changes of basis
    single (60, 60) @ (60, N c) products.
    """
    _, n, c_in = x.shape
    coeff = (_FOURIER_T_F32 @ x.reshape(60, -1)).reshape(60, n, c_in)
    c_out = kernels[0].shape[1] // G.FOURIER_BLOCKS[0][1]
    out = np.empty((60, n, c_out), dtype=np.float32)
    for (start, size), k in zip(G.FOURIER_BLOCKS, kernels):
        block = coeff[start:start + size].transpose(1, 0, 2).reshape(n, size * c_in)
        out[start:start + size] = (block @ k).reshape(n, size, c_out).transpose(1, 0, 2)
    out = (_FOURIER_F32 @ out.reshape(60, -1)).reshape(60, n, c_out)
    out += bias
    return out


_FOURIER_F32 = G.FOURIER_BASIS.astype(np.float32)
_FOURIER_T_F32 = np.ascontiguousarray(_FOURIER_F32.T)


DESCRIBE_CHUNK = 512  # patches per backbone + embedder pass in YohoNetworks.describe


def l2_normalise(x: NDArray, axis: int = -1) -> NDArray:
    return x / np.maximum(np.linalg.norm(x, axis=axis, keepdims=True), 1e-8)


@dataclass
class YohoNetworks:
    """The exported weights and the forward passes of the three networks."""

    params: dict[str, NDArray]
    config: dict
    _derived: dict = field(default_factory=dict, repr=False)

    @classmethod
    def load(cls, path: str | Path | None = None) -> "YohoNetworks":
        p = Path(path) if path is not None else DEFAULT_WEIGHTS
        if not p.exists():
            raise YohoError(f"{p}: weights file not found (train some with `yoho train`)")
        with np.load(p, allow_pickle=False) as data:
            params = {k: data[k].astype(np.float32) for k in data.files if k != "config"}
            config = json.loads(str(data["config"]))
        config["sha1"] = hashlib.sha1(p.read_bytes()).hexdigest()[:12]
        return cls(params, config)

    @property
    def patch_config(self) -> PatchConfig:
        """The patch and histogram the weights were trained on (at the 0.025 m reference voxel)."""
        return PatchConfig(**self.config.get("arch", {}).get("patch", {}))

    def _layers(self, prefix: str) -> list[tuple[NDArray, NDArray]]:
        out, k = [], 0
        while f"{prefix}.{k}.weight" in self.params:
            out.append((self.params[f"{prefix}.{k}.weight"], self.params[f"{prefix}.{k}.bias"]))
            k += 1
        return out

    def _conv(self, x: NDArray, prefix: str, k: int) -> NDArray[np.float32]:
        """Group convolution layer k of ``prefix`` on group-major (60, N, c_in) features."""
        key = f"{prefix}_spectral_{k}"
        if key not in self._derived:
            w, b = self.params[f"{prefix}.{k}.weight"], self.params[f"{prefix}.{k}.bias"]
            self._derived[key] = (spectral_group_conv_kernels(w), b)
        kernels, bias = self._derived[key]
        return spectral_group_conv(x, kernels, bias)

    def _first_layer_kernels(self) -> tuple[list[NDArray[np.float32]], NDArray]:
        """Backbone layer 1 on all 60 rotated copies as one group correlation, in the Fourier basis.

        Copy g reads hist[BIN_PERMUTATIONS[g, k]] = hist[index(R_g^T R_k)], so with
        x~[a] = hist[index(R_a^T)] its pre-activation is sum_k W_k hist[index(R_g^T R_k)] =
        (sum_h L_h x~ W_{h^-1})[g]: a group convolution over all 60 elements. In the Fourier
        basis it costs 244 S h multiply-adds per patch instead of the 3600 S h of 60 dense
        products (S values per bin, h hidden units).
        """
        if "backbone_spectral" not in self._derived:
            w1 = self.params["backbone.0.weight"]  # (60 S, h), rows (bin k, value s)
            s = w1.shape[0] // 60
            w_h = w1.reshape(60, s, -1)[G.INVERSE].reshape(60 * s, -1)  # rows (h, s): W_{h^-1}
            kernels = spectral_group_conv_kernels(w_h, np.arange(60))
            self._derived["backbone_spectral"] = (kernels, self.params["backbone.0.bias"])
        return self._derived["backbone_spectral"]

    def point_channels(self, invariants: NDArray) -> NDArray[np.float32]:
        """The learned per-point channels: (n, K, 5) point invariants
        (:func:`yoho.features.point_invariants`) -> (n, K, C) values in (0, 1), an MLP with ReLU
        between its layers and a sigmoid after the last (``point_mlp.*`` weights)."""
        layers = self._layers("point_mlp")
        if not layers:
            raise YohoError("these weights have no learned point channels (no point_mlp layers)")
        x = np.asarray(invariants, dtype=np.float32)
        logits = mlp(x.reshape(-1, x.shape[-1]), layers)
        return (1.0 / (1.0 + np.exp(-logits))).reshape(*x.shape[:-1], -1)

    def _point_first_layer(self) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """The point network's first layer for all 60 rotated copies at once: (3, 60 C) maps of
        the offset and the normal, whose column block g is R_g^T W (so x @ it is (R_g x) @ W),
        the (5, C) map of the invariants and the bias."""
        if "point_first" not in self._derived:
            w, b = self.params["point_net.0.weight"], self.params["point_net.0.bias"]  # (11, C)
            rot = G.ROTATIONS.astype(np.float32)  # (60, 3, 3)
            def every_copy(w3):  # (3, C) -> (3, 60 C): block g = R_g^T w3
                return np.einsum("gji,jc->igc", rot, w3).reshape(3, -1).astype(np.float32)
            self._derived["point_first"] = (every_copy(w[0:3]), every_copy(w[3:6]), w[6:11], b)
        return self._derived["point_first"]

    def point_backbone(self, points: NDArray, chunk: int = 32) -> NDArray[np.float32]:
        """The paper's YOHO-PN backbone on (N, K, 12) patch points (:func:`yoho.features.point_inputs`)
        -> f0 (N, 60, n0): row g is the point network on R_g · patch.

        Per point and copy g: h = relu((R_g x) W_x + |(R_g n) W_n| + v W_v + b) (the absolute
        value makes a normal's arbitrary sign irrelevant), then the per-point layers
        ``point_net.1..`` with a ReLU after each, a max over the patch's valid points, and the
        MLP ``backbone.*`` (ReLU between its layers) on each copy's pooled feature. The first
        layer of all 60 copies is one (K, 3) @ (3, 60 C) product; the per-point layers cost
        60 K C_k C_k+1 multiply-adds a patch, so they run ``chunk`` patches at a time.
        """
        w_x, w_n, w_v, b0 = self._point_first_layer()
        per_point = self._layers("point_net")[1:]
        head = self._layers("backbone")
        pts = np.asarray(points, dtype=np.float32)
        n, k, _ = pts.shape
        c1 = b0.shape[0]
        out = None
        for s in range(0, n, chunk):
            p = pts[s:s + chunk]
            m = len(p)
            flat = p.reshape(m * k, -1)
            h = (flat[:, 0:3] @ w_x).reshape(m * k, 60, c1)
            h += np.abs(flat[:, 3:6] @ w_n).reshape(m * k, 60, c1)
            h += (flat[:, 6:11] @ w_v + b0)[:, None, :]
            x = np.maximum(h, 0.0).reshape(m * k * 60, c1)
            for w, b in per_point:
                x = np.maximum(x @ w + b, 0.0)
            x = x.reshape(m, k, 60, -1) * p[:, :, 11, None, None]  # padding out of the max
            pooled = x.max(axis=1).reshape(m * 60, -1)
            f0 = mlp(pooled, head).reshape(m, 60, -1)
            if out is None:
                out = np.empty((n, 60, f0.shape[-1]), dtype=np.float32)
            out[s:s + chunk] = f0
        return out

    def backbone(self, hist: NDArray) -> NDArray[np.float32]:
        """(N, 60, S) histograms of the unrotated patches -> f0 (N, 60, n0).

        Row g is phi applied to the histogram of R_g · patch. Weights of the points encoding
        take (N, K, 12) patch points instead (:meth:`point_backbone`).
        """
        if "point_net.0.weight" in self.params:
            return self.point_backbone(hist)
        n = len(hist)
        layers = self._layers("backbone")
        if 60 * hist.shape[-1] != layers[0][0].shape[0]:
            raise YohoError(f"histograms have {hist.shape[-1]} values per bin, the weights expect "
                            f"{layers[0][0].shape[0] // 60}")
        x_tilde = np.ascontiguousarray(np.asarray(hist, dtype=np.float32)[:, G.INVERSE].transpose(1, 0, 2))
        x = spectral_group_conv(x_tilde, *self._first_layer_kernels())  # (60, N, h)
        x = x.transpose(1, 0, 2).reshape(n * 60, -1)
        for w, b in layers[1:]:
            x = relu(x) @ w + b
        return x.reshape(n, 60, -1)

    def embed(self, f0: NDArray) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """f0 (N, 60, n0) -> (f_l (N, 60, n) row-normalised, d (N, n) unit descriptors)."""
        f0_gm = np.ascontiguousarray(np.asarray(f0, dtype=np.float32).transpose(1, 0, 2))
        x = f0_gm
        n_layers = len(self._layers("embedder"))
        for k in range(n_layers):
            x = self._conv(x, "embedder", k)
            if k < n_layers - 1:
                np.maximum(x, 0.0, out=x)
        x += f0_gm
        x = x.transpose(1, 0, 2)
        d = l2_normalise(x.mean(axis=1))
        return l2_normalise(x), d

    def describe(self, hist: NDArray, group_dtype: type = np.float32, chunk: int = DESCRIBE_CHUNK
                 ) -> tuple[NDArray, NDArray, NDArray[np.float32]]:
        """Backbone and embedder on (N, 60, S) histograms, ``chunk`` patches at a time.

        Returns f0 (N, 60, n0) and f_l (N, 60, n) as ``group_dtype`` (float16 halves the memory
        of stored features) and d (N, n) float32. The chunks keep each layer's (60, chunk, c)
        activations in cache: on 2 cores 512 patches a pass take 0.7x the time of one pass over
        5000, with the same values (each patch's rows never mix with another's).
        """
        n = len(hist)
        if n == 0:
            raise YohoError("describe: no patches to encode")
        f0_out = fl_out = d_out = None
        for s in range(0, n, chunk):
            f0 = self.backbone(hist[s:s + chunk])
            fl, d = self.embed(f0)
            if f0_out is None:
                f0_out = np.empty((n, *f0.shape[1:]), dtype=group_dtype)
                fl_out = np.empty((n, *fl.shape[1:]), dtype=group_dtype)
                d_out = np.empty((n, d.shape[1]), dtype=np.float32)
            f0_out[s:s + chunk], fl_out[s:s + chunk], d_out[s:s + chunk] = f0, fl, d
        return f0_out, fl_out, d_out

    def regress(self, f0_q: NDArray, fl_q: NDArray, f0_p_aligned: NDArray,
                fl_p_aligned: NDArray) -> NDArray[np.float64]:
        """Residual rotation quaternions (C, 4) (w, x, y, z), R = R_eps @ R_c.

        Inputs are (C, 60, n0) each; the source features must already be permuted by the
        coarse rotation (P_Rc). See :meth:`regress_coarse_aligned` for unpermuted ones.
        """
        identity = np.zeros(len(f0_q), dtype=np.int64)  # P_0 is the identity permutation
        return self.regress_coarse_aligned(f0_q, fl_q, f0_p_aligned, fl_p_aligned, identity)

    def regress_coarse_aligned(self, f0_q: NDArray, fl_q: NDArray, f0_p: NDArray, fl_p: NDArray,
                               coarse: NDArray) -> NDArray[np.float64]:
        """:meth:`regress` with P_Rc applied here: source features (C, 60, n0) in their own
        frame and the coarse rotation indices (C,).

        The input projection is linear per element, so it commutes with P_Rc: both sides are
        projected first and only the projected source (fewer channels) is permuted.
        """
        perm = G.PERMUTATIONS[np.asarray(coarse)].T  # (60, C): (P_Rc F)[h] = F[perm[h]]
        cols = np.arange(perm.shape[1])[None, :]
        if "regressor_project.0.weight" not in self.params:
            x = np.concatenate([f0_q.transpose(1, 0, 2), fl_q.transpose(1, 0, 2),
                                f0_p[cols, perm], fl_p[cols, perm]], axis=-1, dtype=np.float32)
            return self._regress_group_major(x)
        w = self.params["regressor_project.0.weight"]
        c, _, n0 = f0_q.shape

        def project(f0: NDArray, fl: NDArray, w0: NDArray, w1: NDArray) -> NDArray:
            # 2-D products: a (C, 60, n0) @ (n0, p) product would run C small ones.
            return (f0.reshape(-1, n0) @ w0 + fl.reshape(-1, n0) @ w1).reshape(c, 60, -1)

        y_q = project(f0_q, fl_q, w[:n0], w[n0:2 * n0])
        y_p = project(f0_p, fl_p, w[2 * n0:3 * n0], w[3 * n0:])
        x = y_q.transpose(1, 0, 2) + y_p[cols, perm] + self.params["regressor_project.0.bias"]
        return self._regress_group_major(x)

    def _regress_group_major(self, x: NDArray) -> NDArray[np.float64]:
        """Group convs, per-element MLP and equivariant average on projected (60, C, c) input."""
        x = np.asarray(x, dtype=np.float32)
        n = x.shape[1]
        for k in range(len(self._layers("regressor_conv"))):
            x = relu(self._conv(x, "regressor_conv", k))
        x = x.transpose(1, 0, 2).reshape(n * 60, -1)
        per_element = mlp(x, self._layers("regressor_mlp")).reshape(n, 60, 4).astype(np.float64)
        q = np.einsum("gij,ngj->ni", CONJUGATION, per_element) / 60.0
        q = l2_normalise(q)
        return q * np.where(q[:, :1] < 0, -1.0, 1.0)
