"""Local patches and the group-equivariant binning that feeds the YOHO-PN backbone.

The backbone phi must be evaluated on the 60 rotated copies R_g · patch of every patch. Done
literally that is 60 network passes. Instead, each patch is binned *once* into a spherical
histogram whose angular bins are the 60 directions D_k = R_k u of the orbit of a generic unit
vector u (times ``n_shells`` radial shells). Because G maps the orbit onto itself, rotating the
patch by R_g only permutes the bins:

    hist(R_g · patch)[k] = hist(patch)[index(R_g^T R_k)] = hist(patch)[BIN_PERMUTATIONS[g, k]].

So the 60 rotated copies cost one gather, and phi(R_g · patch) = MLP(hist[BIN_PERMUTATIONS[g]])
is exactly equivariant: rotating the input by R_m gives f0'[g] = f0[index(R_g R_m)].
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from yoho import group as G
from yoho.pointops import local_pca, voxel_downsample

ORBIT_SEED_DIRECTION = np.array([0.26, 0.41, 0.87])
"""A generic direction: its 60 images under G are distinct (tested)."""

ORBIT_SEEDS: NDArray[np.float64] = np.array([
    ORBIT_SEED_DIRECTION,
    [-0.4330, -0.1749, -0.8843],
    [-0.2307, -0.2000, -0.9523],
    [0.4208, 0.3382, 0.8418],
    [-0.5453, 0.8254, -0.1462],
])
"""Seed directions of the orbits a histogram may bin over (``PatchConfig.n_orbits`` takes the
first n). Each is generic (60 distinct images under G, tested); after the first, each was picked
greedily from a Fibonacci sphere to maximise the least angle between any two directions of the
union: 19.1 degrees for one orbit, 17.9 for two, 12.3 for three, 10.2 for four, 10.1 for five."""

BIN_DIRECTIONS: NDArray[np.float64] = G.orbit(ORBIT_SEED_DIRECTION)
"""(60, 3) unit directions D_k = R_k u."""


def bin_directions(n_orbits: int = 1) -> NDArray[np.float64]:
    """(n_orbits, 60, 3) unit directions R_k u_o of the first ``n_orbits`` orbits of
    :data:`ORBIT_SEEDS`. G permutes each orbit on its own, by the same permutation
    (BIN_PERMUTATIONS), so a histogram over several orbits still only permutes its 60 rows."""
    if not 1 <= n_orbits <= len(ORBIT_SEEDS):
        raise ValueError(f"n_orbits must be 1..{len(ORBIT_SEEDS)}, got {n_orbits}")
    return np.stack([G.orbit(u / np.linalg.norm(u)) for u in ORBIT_SEEDS[:n_orbits]])

BIN_PERMUTATIONS: NDArray[np.int64] = G.MULTIPLICATION[G.INVERSE]
"""(60, 60): row g lists, for each bin k, the bin of the unrotated histogram it reads,
index(R_g^T R_k)."""


CHANNELS = ("density", "normal_incidence", "normal_alignment", "normal_directions")
"""Per-bin channels a histogram may carry (``PatchConfig.channels``), all exactly equivariant:

* ``density``: how much of the patch lies in each (direction, shell) bin;
* ``normal_incidence``: the same, each point weighted by |n · d|, its normal n against the
  unit direction d from the keypoint (a rotation-invariant scalar per point);
* ``normal_alignment``: weighted by |n · n_p|, against the keypoint's own normal n_p;
* ``normal_directions``: a histogram of the normals themselves (each voting with +n and -n,
  since a normal's sign is arbitrary) over the same 60 directions, per shell.

The invariant scalars leave the binning by direction untouched, and the normals rotate with
the patch, so for every channel rotating the patch by R_g permutes the direction bins.

``PatchConfig.learned_channels`` adds C learned channels after these: a small network maps the
rotation-invariant scalars of each point (:data:`POINT_INVARIANTS`) to C values, and each value
weights the point's vote in the histogram like ``normal_incidence`` does. Being functions of
invariants, they keep the encoding exactly equivariant.
"""

POINT_INVARIANTS = ("radius", "incidence", "alignment", "height", "variation")
"""Rotation-invariant scalars of each patch point, the inputs of the learned channels
(:func:`point_invariants`):

* ``radius``: r / R, its distance from the keypoint over the patch radius;
* ``incidence``: |n · d|, its normal against the unit direction d from the keypoint;
* ``alignment``: |n · n_p|, its normal against the keypoint's normal;
* ``height``: (x - p) · n_p / R along the keypoint's normal, whose sign is made the one that
  gives the patch a non-negative mean height (so a normal's arbitrary sign does not matter);
* ``variation``: 3 l0 / (l0 + l1 + l2) of the PCA eigenvalues around the point (0 on a plane,
  1 for an isotropic spread), from the same neighbourhood as its normal.
"""


ENCODINGS = ("histogram", "points")
"""What the backbone reads of a patch (``PatchConfig.encoding``):

* ``histogram``: the soft spherical histogram of :func:`bin_patches`, whose rows G permutes;
* ``points``: the patch's points themselves (:func:`point_inputs`), for the point network of
  the paper's YOHO-PN, which the backbone runs on each of the 60 rotated copies
  (:meth:`yoho.nn.YohoNetworks.backbone`).
"""

POINT_INPUTS = 12
"""Values per point of the ``points`` encoding (:func:`point_inputs`): the offset over the patch
radius (3), the unit normal (3), the :data:`POINT_INVARIANTS` (5) and 1 for a valid point."""


@dataclass(frozen=True)
class PatchConfig:
    """Sizes of the local patch and its histogram (lengths in metres)."""

    radius: float = 0.3  # patch radius r
    max_neighbours: int = 128  # K nearest support points, clipped to r
    n_shells: int = 4  # radial shells
    kappa: float = 8.0  # angular concentration of the soft direction bins
    support_voxel: float = 0.05  # voxel of the support cloud the patch is read from
    channels: tuple[str, ...] = ("density",)  # per-bin channels, from CHANNELS
    # A second, wider scale around the same keypoint (0: none): a patch of this radius read
    # from a support cloud of ``context_voxel``, binned over the same 60 directions and
    # shells with the same channels and concatenated per direction bin after the fine one.
    context_radius: float = 0.0
    context_voxel: float = 0.1
    # Learned channels per bin after the fixed ones (0: none); their per-point network comes
    # with the weights (YohoNetworks.point_channels). Single-scale patches only.
    learned_channels: int = 0
    # Orbits of 60 directions binned (from ORBIT_SEEDS): more, finer angular bins. Every
    # orbit's bins sit in the same row of the histogram, orbit-major on the last axis.
    n_orbits: int = 1
    # What the backbone reads (ENCODINGS): the histogram, or the points themselves.
    encoding: str = "histogram"

    def __post_init__(self):
        object.__setattr__(self, "channels", tuple(self.channels))  # a list from JSON
        unknown = set(self.channels) - set(CHANNELS)
        if unknown or not self.channels:
            raise ValueError(f"patch channels must be a non-empty subset of {CHANNELS}, got {self.channels}")
        if self.learned_channels < 0 or (self.learned_channels and self.context_radius > 0):
            raise ValueError("learned_channels must be >= 0, and a patch with a context scale has none")
        if not (isinstance(self.n_orbits, int) and 1 <= self.n_orbits <= len(ORBIT_SEEDS)):
            raise ValueError(f"n_orbits must be an integer 1..{len(ORBIT_SEEDS)}, got {self.n_orbits!r}")
        if self.learned_channels and self.n_orbits > 1:
            raise ValueError("learned channels bin over one orbit only (n_orbits 1)")
        if not self.kappa > 0:
            raise ValueError(f"kappa must be > 0, got {self.kappa}")
        if self.encoding not in ENCODINGS:
            raise ValueError(f"encoding must be one of {', '.join(ENCODINGS)}, got {self.encoding!r}")
        if self.encoding == "points" and (self.learned_channels or self.context_radius > 0):
            raise ValueError("the points encoding has no learned channels and no context scale")

    @property
    def needs_normals(self) -> bool:
        return self.channels != ("density",) or self.learned_channels > 0 or self.encoding == "points"

    @property
    def needs_variation(self) -> bool:
        """Whether the points need their surface variation (a point invariant)."""
        return self.learned_channels > 0 or self.encoding == "points"

    @property
    def bin_features(self) -> int:
        """Values per direction bin: orbits x shells x (fixed + learned channels), times 2
        with a context scale (the last axis of a histogram); for the points encoding, the
        values per point (:data:`POINT_INPUTS`)."""
        if self.encoding == "points":
            return POINT_INPUTS
        per_scale = self.n_orbits * self.n_shells * (len(self.channels) + self.learned_channels)
        return per_scale * (2 if self.context_radius > 0 else 1)

    def context(self) -> "PatchConfig | None":
        """The wider patch as a single-scale config of its own, or None without one."""
        if self.context_radius <= 0:
            return None
        return dataclasses.replace(self, radius=self.context_radius, support_voxel=self.context_voxel,
                                   context_radius=0.0)

    def scaled(self, factor: float) -> "PatchConfig":
        """The same patch for data in other units or at another voxel size."""
        return dataclasses.replace(self, radius=self.radius * factor,
                                   support_voxel=self.support_voxel * factor,
                                   context_radius=self.context_radius * factor,
                                   context_voxel=self.context_voxel * factor)


@dataclass
class Support:
    """The cloud patches are read from.

    Attributes:
        points: (M, 3) the support points (the cloud voxelised at the patch's support voxel).
        normals: (M, 3) float32 unit normals (sign arbitrary), or None when the channels need none.
        tree: KD-tree of ``points``.
        context: the support cloud of the context scale (:meth:`PatchConfig.context`), or None.
        variation: (M,) float32 surface variation 3 l0 / sum(l) of each point's PCA (see
            :data:`POINT_INVARIANTS`), or None when the config has no learned channels.
    """

    points: NDArray
    normals: NDArray[np.float32] | None
    tree: cKDTree
    context: "Support | None" = None
    variation: NDArray[np.float32] | None = None


def support_cloud(points: NDArray, cfg: PatchConfig) -> Support:
    """The support cloud of ``points`` (M0, 3) for ``cfg``: voxelised at ``cfg.support_voxel``,
    unit normals by local PCA over 2.5 support voxels when the channels need them, and the
    same at ``cfg.context_voxel`` for a context scale, and the surface variation of the same
    PCA for learned channels. Training and inference share this."""
    def level(voxel: float) -> Support:
        support = voxel_downsample(points, voxel)
        tree = cKDTree(support)
        normals = variation = None
        if cfg.needs_normals:
            evals, evecs = local_pca(support, support, 2.5 * voxel, 32, tree)
            normals = evecs[:, :, 0].astype(np.float32)
            if cfg.needs_variation:
                ev = np.clip(evals, 0.0, None)
                variation = (3.0 * ev[:, 0] / np.maximum(ev.sum(axis=1), 1e-12)).astype(np.float32)
        return Support(support, normals, tree, variation=variation)

    out = level(cfg.support_voxel)
    if cfg.context() is not None:
        out.context = level(cfg.context_voxel)
    return out


@dataclass
class Patches:
    """Local patches around N keypoints, K support points each.

    Attributes:
        offsets: (N, K, 3) float32 neighbour offsets x - p (metres); 0 where invalid.
        valid: (N, K) bool, neighbour within the patch radius.
        normals: (N, K, 3) float32 unit normals of the neighbours, or None.
        centre_normals: (N, 3) float32 normal at each keypoint (its nearest support point), or None.
        context: the same keypoints' patches at the context scale, or None.
        variation: (N, K) float32 surface variation of the neighbours (``Support.variation``), or None.
    """

    offsets: NDArray[np.float32]
    valid: NDArray[np.bool_]
    normals: NDArray[np.float32] | None = None
    centre_normals: NDArray[np.float32] | None = None
    context: "Patches | None" = None
    variation: NDArray[np.float32] | None = None

    def __len__(self) -> int:
        return len(self.offsets)

    def take(self, idx: NDArray) -> "Patches":
        """The patches at ``idx`` (an index array or a mask)."""
        pick = (lambda a: None if a is None else a[idx])
        ctx = None if self.context is None else self.context.take(idx)
        return Patches(self.offsets[idx], self.valid[idx], pick(self.normals), pick(self.centre_normals), ctx,
                       pick(self.variation))

    def rotated(self, R: NDArray) -> "Patches":
        """Every patch n rotated about its keypoint by R[n] (N, 3, 3)."""
        def rot(a):
            return None if a is None else np.einsum("nij,n...j->n...i", R, a).astype(np.float32)

        ctx = None if self.context is None else self.context.rotated(R)
        return Patches(rot(self.offsets), self.valid, rot(self.normals), rot(self.centre_normals), ctx,
                       self.variation)


def _patches_one_scale(support: Support, keypoints: NDArray, cfg: PatchConfig) -> Patches:
    k = min(cfg.max_neighbours, len(support.points))
    dist, idx = support.tree.query(keypoints, k=k, distance_upper_bound=cfg.radius)
    dist = dist.reshape(len(keypoints), k)
    idx = idx.reshape(len(keypoints), k)
    valid = np.isfinite(dist) & (dist > 1e-9)
    nearest = np.where(np.isfinite(dist[:, 0]), idx[:, 0], 0)
    idx = np.where(valid, idx, 0)
    offsets = (support.points[idx] - keypoints[:, None, :]).astype(np.float32)
    offsets[~valid] = 0.0
    if support.normals is None:
        return Patches(offsets, valid)
    nrm = support.normals
    variation = None if support.variation is None else support.variation[idx]
    return Patches(offsets, valid, nrm[idx].astype(np.float32), nrm[nearest].astype(np.float32),
                   variation=variation)


def extract_patches(support: Support, keypoints: NDArray, cfg: PatchConfig) -> Patches:
    """The patch of every keypoint (N, 3): its K nearest support points within the radius,
    and the same at the context scale when ``cfg`` has one (``support.context`` needed)."""
    out = _patches_one_scale(support, keypoints, cfg)
    ctx = cfg.context()
    if ctx is not None:
        if support.context is None:
            raise ValueError("this patch has a context scale; build the support with support_cloud(points, cfg)")
        out.context = _patches_one_scale(support.context, keypoints, ctx)
    return out


def patch_offsets(support: NDArray, keypoints: NDArray, cfg: PatchConfig,
                  tree: cKDTree | None = None) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Neighbour offsets (N, K, 3) float32 and validity mask (N, K) of every keypoint (the
    fine scale of ``cfg``) in the support points (M, 3)."""
    sup = Support(support, None, tree if tree is not None else cKDTree(support))
    p = _patches_one_scale(sup, keypoints, cfg)
    return p.offsets, p.valid


def _direction_weights(unit: NDArray, kappa: float, dirs: NDArray) -> NDArray[np.float32]:
    """Soft direction weights exp(kappa (cos - 1)) of unit vectors (n, K, 3) against the D
    directions ``dirs`` (D, 3), normalised over them: (n, K, D)."""
    ang = unit @ (kappa * dirs.T)
    ang -= np.float32(kappa)
    np.exp(ang, out=ang)
    ang /= np.maximum(ang.sum(axis=-1, keepdims=True), 1e-30)
    return ang


def point_invariants(patches: Patches, cfg: PatchConfig) -> NDArray[np.float32]:
    """(N, K, 5) float32 rotation-invariant scalars of every patch point, in the order of
    :data:`POINT_INVARIANTS` (the patches need normals and the support's variation)."""
    if patches.normals is None or patches.variation is None:
        raise ValueError("learned channels need the patches' normals and variation "
                         "(read them from support_cloud(points, cfg) of a config with learned_channels)")
    off = patches.offsets
    r = np.linalg.norm(off, axis=-1)
    unit = off / np.maximum(r, 1e-9)[..., None]
    nrm, n_p = patches.normals, patches.centre_normals
    height = np.einsum("nki,ni->nk", off, n_p) / np.float32(cfg.radius)
    mean_height = np.where(patches.valid, height, 0.0).sum(axis=1, keepdims=True)
    height = height * np.where(mean_height < 0, -1.0, 1.0).astype(np.float32)
    out = np.stack([r / np.float32(cfg.radius), np.abs(np.einsum("nki,nki->nk", nrm, unit)),
                    np.abs(np.einsum("nki,ni->nk", nrm, n_p)), height, patches.variation], axis=-1)
    return out.astype(np.float32)


def bin_patches(patches: Patches | NDArray, valid: NDArray | None = None, cfg: PatchConfig = PatchConfig(),
                chunk: int = 1024, point_channels=None) -> NDArray[np.float32]:
    """Soft spherical histograms of patches over the 60 orbit directions, radial shells and
    the channels of ``cfg`` (see :data:`CHANNELS`), then its learned channels.

    Args:
        patches: a :class:`Patches` (normals needed for any channel but density, the context
            patches for a config with a context scale), or the (N, K, 3) offsets alone with
            ``valid`` (N, K).
        point_channels: for a config with ``learned_channels`` C, the function from point
            invariants (n, K, 5) (:func:`point_invariants`) to the points' C values (n, K, C),
            e.g. :meth:`yoho.nn.YohoNetworks.point_channels`.
    Returns:
        (N, 60, cfg.bin_features) float32: per scale (fine, then context), orbit-major on the
        last axis, then channel-major (fixed channels, then learned ones), then shells; the
        density channel of each scale sums to 1 over all orbits (0 for an empty patch).
        Row k of orbit o is the direction R_k u_o. Rotating a patch by R_g permutes axis 1 by
        BIN_PERMUTATIONS[g].
    """
    if not isinstance(patches, Patches):
        patches = Patches(patches, valid)
    if cfg.needs_normals and patches.normals is None:
        raise ValueError(f"channels {cfg.channels} need the patches' normals")
    if cfg.learned_channels and point_channels is None:
        raise ValueError("this config has learned channels: pass point_channels (from the weights)")
    ctx = cfg.context()
    if ctx is not None:
        if patches.context is None:
            raise ValueError("this config has a context scale; the patches carry none (extract_patches)")
        fine = dataclasses.replace(cfg, context_radius=0.0)
        return np.concatenate([bin_patches(patches, cfg=fine, chunk=chunk),
                               bin_patches(patches.context, cfg=ctx, chunk=chunk)], axis=-1)
    n = len(patches)
    s_count = cfg.n_shells
    n_orb = cfg.n_orbits
    out = np.zeros((n, 60, cfg.bin_features), dtype=np.float32)
    dirs = bin_directions(n_orb).reshape(-1, 3).astype(np.float32)  # (O 60, 3), orbit-major
    centres = (np.arange(s_count, dtype=np.float32) + 0.5) / s_count
    width = 1.0 / s_count
    for s in range(0, n, chunk):
        sl = slice(s, s + chunk)
        off = patches.offsets[sl]
        m = len(off)
        w = patches.valid[sl].astype(np.float32)
        r = np.linalg.norm(off, axis=-1)
        unit = off / np.maximum(r, 1e-9)[..., None]
        ang = _direction_weights(unit, cfg.kappa, dirs)  # (n, K, O 60)
        rho = r / cfg.radius
        shell = np.clip(1.0 - np.abs(rho[..., None] - centres) / width, 0.0, None)  # (n, K, S)
        total = np.maximum(w.sum(axis=1), 1.0)
        shell *= (w / np.maximum(shell.sum(axis=-1), 1e-9) / total[:, None])[..., None]
        ang_t = ang.transpose(0, 2, 1)
        blocks = []  # (n, O 60, S) per channel, in the order of cfg.channels
        for name in cfg.channels:
            if name == "normal_directions":  # its own direction weights, voting with +n and -n
                nrm = patches.normals[sl]
                both = _direction_weights(nrm, cfg.kappa, dirs) + _direction_weights(-nrm, cfg.kappa, dirs)
                blocks.append(np.matmul(0.5 * both.transpose(0, 2, 1), shell))
                continue
            if name == "density":
                weight = shell
            elif name == "normal_incidence":
                weight = shell * np.abs(np.einsum("nki,nki->nk", patches.normals[sl], unit))[..., None]
            else:  # normal_alignment
                cos = np.einsum("nki,ni->nk", patches.normals[sl], patches.centre_normals[sl])
                weight = shell * np.abs(cos)[..., None]
            blocks.append(np.matmul(ang_t, weight))
        if cfg.learned_channels:  # (n, K, C) values, each a weight like normal_incidence's
            values = np.asarray(point_channels(point_invariants(patches.take(sl), cfg)), dtype=np.float32)
            weight = (values[..., :, None] * shell[..., None, :]).reshape(*shell.shape[:2], -1)
            blocks.append(np.matmul(ang_t, weight))  # (n, 60, C S), channel-major (one orbit)
        per_orbit = np.concatenate(blocks, axis=-1).reshape(m, n_orb, 60, -1)  # (n, O, 60, C S)
        out[sl] = per_orbit.transpose(0, 2, 1, 3).reshape(m, 60, -1)
    return out


def point_inputs(patches: Patches, cfg: PatchConfig) -> NDArray[np.float32]:
    """The ``points`` encoding: (N, K, :data:`POINT_INPUTS`) float32 per patch point, its offset
    over the patch radius (3), its unit normal (3; sign arbitrary), its point invariants
    (:func:`point_invariants`, 5) and its validity (1, 0 for padding, whose other values are 0).
    Rotating a patch by R rotates the first six values and leaves the rest, so the point
    network on R_g times them is exactly equivariant (:meth:`yoho.nn.YohoNetworks.backbone`)."""
    if patches.normals is None or patches.variation is None:
        raise ValueError("the points encoding needs the patches' normals and variation "
                         "(read them from support_cloud(points, cfg) of a points config)")
    valid = patches.valid.astype(np.float32)[..., None]
    out = np.concatenate([patches.offsets / np.float32(cfg.radius), patches.normals,
                          point_invariants(patches, cfg), np.ones_like(valid)], axis=-1) * valid
    return out.astype(np.float32)


def encode_patches(patches: Patches, cfg: PatchConfig, point_channels=None) -> NDArray[np.float32]:
    """What the backbone of ``cfg`` reads: the histograms of :func:`bin_patches` (N, 60, F), or
    the points of :func:`point_inputs` (N, K, 12)."""
    if cfg.encoding == "points":
        return point_inputs(patches, cfg)
    return bin_patches(patches, cfg=cfg, point_channels=point_channels)


def patch_planarity(offsets: NDArray, valid: NDArray) -> NDArray[np.float64]:
    """Smallest PCA eigenvalue over the eigenvalue sum of each patch (0 = planar), (N,)."""
    w = valid.astype(np.float64)
    cnt = np.maximum(w.sum(axis=1), 1.0)
    mean = np.einsum("nk,nki->ni", w, offsets) / cnt[:, None]
    diff = (offsets - mean[:, None, :]) * w[..., None]
    cov = np.einsum("nki,nkj->nij", diff, diff) / cnt[:, None, None]
    ev = np.linalg.eigvalsh(cov)
    return ev[:, 0] / np.maximum(ev.sum(axis=1), 1e-12)


MIN_PATCH_POINTS = 8


def usable_patches(offsets: NDArray, valid: NDArray, planarity_min: float) -> NDArray[np.bool_]:
    """(N,) mask of patches fit for rotation estimation: at least ``MIN_PATCH_POINTS`` points
    and a smallest PCA eigenvalue ratio of at least ``planarity_min`` (the appendix's planar
    keypoint filter). Training and inference share this rule."""
    return (patch_planarity(offsets, valid) >= planarity_min) & (valid.sum(axis=1) >= MIN_PATCH_POINTS)


def select_keypoints(points: NDArray, n: int, seed: int) -> NDArray[np.int64]:
    """Seeded random choice of ``n`` point indices (all points, in order, if there are fewer)."""
    if len(points) <= n:
        return np.arange(len(points))
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(len(points), size=n, replace=False))


def pca_local_frames(patches: Patches) -> NDArray[np.float64]:
    """A PCA local reference frame per patch (the classic alternative to group features).

    Axes are the eigenvectors of the covariance of the offsets about the keypoint, largest
    spread first; x and z point to the side holding more of the offsets, and y = z x x.
    Rotating a patch by Q turns its frame R into R Q^T, so R @ offset is rotation invariant
    (up to ties in the eigenvalues or the sign tests).

    Returns:
        (N, 3, 3) rotations R (rows: the axes) mapping offsets into the canonical frame.
    """
    w = patches.valid.astype(np.float64)
    off = patches.offsets.astype(np.float64) * w[..., None]
    cov = np.einsum("nki,nkj->nij", off, off) / np.maximum(w.sum(axis=1), 1.0)[:, None, None]
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues; columns are the axes
    x, z = vecs[:, :, 2], vecs[:, :, 0]
    x = x * np.where(np.einsum("nki,ni->n", off, x) < 0, -1.0, 1.0)[:, None]
    z = z * np.where(np.einsum("nki,ni->n", off, z) < 0, -1.0, 1.0)[:, None]
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)
