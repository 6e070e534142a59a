"""Multiview pose-graph solving over SE(3): place many scans from pairwise registrations.

Nodes are scans. An edge (a, b) carries a measured ``T_a_b`` (maps scan b into scan a's frame)
and a weight in (0, 1] (its calibrated confidence). Some edges are wrong, often many of them;
nothing is gated on one threshold. :func:`solve_multiview`, after SGHR (Wang et al., CVPR 2023):

1. **Cycle consistency.** Every triangle of confident edges is closed (T_ij T_jk T_ki = I for
   right edges); an edge in a closed triangle is verified by two others. Its triangle support
   is the number of such triangles (weighted by the other two edges' weights).
2. **Clusters joined on confident evidence** (:func:`grow_clusters`). The trusted edges
   (triangle-verified, or confident enough on their own), most-supported first, join scans
   and clusters into rigid clusters. A join needs a confident agreeing edge among the cross
   edges, and more evidence for it than for the best-supported other placement, counted as
   independent evidence: the log-odds of each registration of 0.5 or more
   (:func:`log_odds`), between two groups only over registrations that share no scan
   (:func:`independent_evidence`), with the loops through a third scan outside both groups
   (:func:`_two_hop_paths`). One registration against another is no check: a join that any
   registration contradicts needs two that agree. A registration that fits about as well turned
   (``Edge.ambiguous``) vouches for no join. Given a free-space test
   (:mod:`yoho.visibility`), a join must also not put one scan's surface into the space
   another scan's sensor saw through. After each join the cluster is straightened by the
   refinement of step 3 over the edges inside it, so that errors added up along a chain do not
   turn away the right edges of the next join. Every join is recorded with its evidence
   (:func:`join_record`).
3. **Iteratively reweighted least squares over every edge** of the component: rotations
   first (chordal averaging, linear in the rotations, then projected onto SO(3)), then
   translations (linear given the rotations). Each edge's weight is its own weight times a
   Cauchy kernel of the mean of its residuals so far (the residual history).
4. **Classification.** Edges with a final residual within the threshold agree. A scan is
   placed when two or more agreeing edges hold it (a loop) with a total weight of at least
   ``single_edge_weight``, or one agreeing edge of that weight that no other registration to
   a placed scan contradicts (:func:`best_alternative`; flagged weakly supported); the others
   are left unplaced with the reason, and so is a scan that another cluster claims
   (:func:`claimed_elsewhere`: two of its confident registrations to that cluster agree on a
   placement there that nothing else between the clusters confirms). A group of three or more
   scans apart from the largest whose confident edges close no loop is left out. The largest
   component is the scene; the rest are listed.
5. **Undo what a verified registration contradicts** (:func:`solve_multiview`). A confident
   registration that a loop of confident registrations verifies, and that the solved scene
   contradicts grossly (:func:`verified_contradictions`), shows a group joined wrong: the
   join that first put its two scans together is undone (its agreeing registrations leave the
   graph), every such join of the solve in one round, and the graph is solved again.

A scan left out is honest; a group placed turned corrupts the scene without a sign. So every
rule above refuses when the evidence is split, at the price of scans left out.

Residuals combine rotation and translation: the rotation angle (radians) times
``length_scale`` plus the translation error (data units). Open3D's ``global_optimization``
is the alternative refinement of step 3 (``solver="open3d"``, the ``baselines`` extra).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial.transform import Rotation

from yoho.geometry import invert_transform

SOLVERS = ("irls", "open3d")
"""Refinements of the multiview solve by name (``--solver``)."""

SINGLE_EDGE_WEIGHT = 0.8
"""A scan held by one agreeing edge only (no loop checks it) is placed, flagged weakly
supported, when that edge's weight (confidence) reaches this."""

TRIANGLE_EDGE_WEIGHT = 0.5
"""Only edges of at least this weight (more likely right than wrong, for a calibrated
confidence) close the triangles that verify an edge: two doubtful edges that agree often share
one mistake (a symmetric room taken 180 degrees turned) and verify nothing."""

TRUSTED_TRIANGLE_WEIGHT = 0.5
"""An edge builds the spanning forest when the closed triangles through it weigh this much (each
the smaller weight of its other two edges; :func:`triangle_support`), or when its own weight
reaches ``single_edge_weight``."""

CONTRADICTING_WEIGHT = 0.8
"""Against a join of two clusters, a disagreeing edge (or loop through a third scan) of at
least this weight (one confident enough to place a scan alone) proposes an alternative
placement (:func:`best_alternative`), which the join must outweigh. Doubtful edges propose
none, however many agree: on the development scenes a coherent doubtful alternative was as
often the truth (hotel_umd3) as a flat turned 90 degrees (home_at, 13 registrations of
0.50-0.68 against two right ones of 0.96-0.99); once proposed, an alternative gathers every
registration of ``EVIDENCE_WEIGHT`` or more that agrees with it."""

CONTRADICTING_WEIGHT_SCAN = 0.5
"""The same for a single scan, joining a cluster or held by one agreeing edge at the end: it has
no loop and little free-space evidence of its own, so any edge more likely right than wrong
that places it elsewhere proposes an alternative (a scan of hotel_umd3 was placed 180 degrees
turned at 0.8)."""


EVIDENCE_WEIGHT = 0.5
"""Registrations below this weight (more likely wrong than right, for a calibrated confidence)
add nothing to the weight that holds a join or the weight of an alternative
(:func:`grow_clusters`, :func:`best_alternative`): in a nearly symmetric room many doubtful
registrations agree on the room turned (mit_lab: 0.29 and 0.56 beside 0.67 and 0.82, against
confident ones of 0.86 and 0.95 through a third scan)."""

ALTERNATIVE_SPREAD = 2.0
"""Registrations that place a cluster within this many agreement thresholds of each other
support one alternative placement (:func:`best_alternative`): an alternative is a placement
far from the join's, and the registrations of one group of scans to another, each with its own
small error, spread wider than those of one scan pair."""

PATH_EDGE_WEIGHT = 0.8
"""A join of two clusters is also weighed by the loops through a third scan outside both
(:func:`grow_clusters`): paths of two registrations, each at least this confident. A group of
scans taken turned in a symmetric room agrees with itself across many registrations at once,
all wrong the same way; a scan that registers confidently with both groups shows where they
lie relative to each other."""

GROSS_ROTATION_DEG = 15.0
"""A registration off the solved placement of its two scans by more than this rotation (or by
``GROSS_TRANSLATION`` times the agreement threshold) is grossly contradicted
(:func:`verified_contradictions`): far beyond drift, the error of a group placed wrong."""

GROSS_TRANSLATION = 2.5
"""In agreement thresholds (8 voxels in yoho.multiway: 0.5 m at 2.5 cm voxels)."""

MAX_UNDO_ROUNDS = 5
"""Rounds of undoing :func:`solve_multiview` may make before it returns the solve as it stands.
Each round undoes every join a verified registration contradicts, then solves again. One join a
round left procedural room 2 (2026-12-24, its kept registrations) in three groups turned against
each other after 5 rounds, with 65 verified registrations contradicted; every such join a round
undid 28 joins, and the merge with its component joins placed 9 scans wrong there instead of 23."""

MAX_JOIN_CONFLICT = 0.05
"""A join whose scan pairs put more than this fraction of the points they see into each other's
free space is refused (:func:`grow_clusters`)."""

MAX_GROUP_TURNED_FIT = 0.9
"""With a group turn test (:data:`GroupTurn`), a join of two groups whose merged clouds fit
about as well turned (the best turned placement's fit over the join's, above this), at a turned
placement the free-space test would let be, is refused (:func:`grow_clusters`): in a symmetric
room the join's fit is no evidence that the groups are not turned. The value of the pairwise
rule (``yoho.multiway.AMBIGUOUS_TURNED_FIT``)."""

Conflict = Callable[[int, int, NDArray], tuple[int, int]]
"""(scan a, scan b, T_a_b (4, 4)) -> (points either scan has in the other's claimed cells, those
in the other's free space): the free-space test of :mod:`yoho.visibility`."""

GroupTurn = Callable[[list[int], list[int], list[NDArray], NDArray], "tuple[float, NDArray | None] | None"]
"""(cluster A's scans, cluster B's, each node's (4, 4) pose in its cluster's frame, T_AB (B's
frame into A's)) -> how well the two clusters' merged clouds fit turned, and where: (the best
turned placement's fit over the join's, that placement of B's frame in A's (4, 4), None when no
turned placement is distinct; ``yoho.icp.best_turned``), or None where not measured."""


@dataclass
class Edge:
    """A pairwise registration: ``T_a_b`` maps scan b into scan a's frame; ``weight`` in (0, 1]
    (for example the edge's confidence)."""

    a: int
    b: int
    T_a_b: NDArray[np.float64]
    weight: float = 1.0
    ambiguous: bool = False  # a turned placement fits about as well: it vouches for no join (grow_clusters)


@dataclass
class PoseGraphResult:
    """The scans placed by :func:`solve_multiview`, by component.

    Attributes:
        T_component_scan: per node, (4, 4) in the frame of its component's first scan, or None.
        component: per node, its component (0 = the largest, then by size), or None.
        anchors: per component, its first scan (whose pose is the identity).
        support: (n,) agreeing edges per node.
        weak: per node, placed on a single agreeing edge (no loop checks it).
        uncertainty: per placed node, the RMS rotation (degrees) and translation (data units)
            residuals of its agreeing edges: a rough measure of how well its edges agree.
        inlier_edges / rejected_edges: indices into the input edge list.
        residuals: per edge, its final residual (NaN when a node of it is unplaced).
        triangle_support: per edge, the closed triangles through it.
        reasons: unplaced node -> why.
        joins: the joins of the cluster growth, in order, each with its evidence
            (:func:`join_record`; edge indices into the input edge list).
        undone: the joins undone because a verified registration contradicted them
            (:func:`solve_multiview`), each with the registration (scan, scan, weight).
        refused: for every two clusters the growth left apart, the strongest join between them
            it refused (:func:`grow_clusters`), as a join record with its ``reason``.
    """

    T_component_scan: list[NDArray[np.float64] | None]
    component: list[int | None]
    anchors: list[int]
    support: NDArray[np.int64]
    weak: list[bool]
    uncertainty: list[tuple[float, float] | None]
    inlier_edges: list[int]
    rejected_edges: list[int]
    residuals: NDArray[np.float64]
    triangle_support: NDArray[np.int64]
    reasons: dict[int, str] = field(default_factory=dict)
    joins: list[dict] = field(default_factory=list)
    undone: list[dict] = field(default_factory=list)
    refused: list[dict] = field(default_factory=list)

    @property
    def T_world_scan(self) -> list[NDArray[np.float64] | None]:
        """Poses of the largest component (the scene) in the frame of its first scan; None for
        every other node."""
        return [T if c == 0 else None for T, c in zip(self.T_component_scan, self.component)]


def _rotvec(R: NDArray) -> NDArray:
    return Rotation.from_matrix(R).as_rotvec()


def _error(T: NDArray, length_scale: float) -> tuple[float, float]:
    """(rotation angle in radians times ``length_scale``, translation norm) of a (4, 4) error."""
    return float(np.linalg.norm(_rotvec(T[:3, :3]))) * length_scale, float(np.linalg.norm(T[:3, 3]))


def _edge_error(e: Edge, poses) -> NDArray:
    """(4, 4) disagreement of edge ``e`` with the poses of its nodes (identity when it fits)."""
    return invert_transform(e.T_a_b) @ invert_transform(poses[e.a]) @ poses[e.b]


def edge_residuals(poses: list[NDArray | None], edges: list[Edge], length_scale: float) -> NDArray:
    """Residual of every edge under ``poses`` (rotation angle x ``length_scale`` + translation
    error; NaN where a node is unplaced)."""
    out = np.full(len(edges), np.nan)
    for k, e in enumerate(edges):
        if poses[e.a] is None or poses[e.b] is None:
            continue
        out[k] = sum(_error(_edge_error(e, poses), length_scale))
    return out


def triangle_support(n: int, edges: list[Edge], threshold: float, length_scale: float,
                     min_weight: float = 0.0) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Closed triangles through each edge: (count (E,), weight (E,)), where a triangle i-j-k of
    edges of at least ``min_weight`` is closed when T_ki T_ij T_jk is within ``threshold`` of
    the identity (residual as in :func:`edge_residuals`), and its weight for one edge is the
    smaller weight of the other two. Of several edges between one pair of nodes, the heaviest
    takes part."""
    best: dict[tuple[int, int], int] = {}
    for k, e in enumerate(edges):
        key = (min(e.a, e.b), max(e.a, e.b))
        if e.a != e.b and e.weight >= min_weight and (key not in best or e.weight > edges[best[key]].weight):
            best[key] = k

    def T(i, j):  # maps j into i
        e = edges[best[(min(i, j), max(i, j))]]
        return e.T_a_b if (e.a, e.b) == (i, j) else invert_transform(e.T_a_b)

    nbrs: dict[int, set[int]] = {i: set() for i in range(n)}
    for i, j in best:
        nbrs[i].add(j)
        nbrs[j].add(i)
    count = np.zeros(len(edges), dtype=np.int64)
    weight = np.zeros(len(edges))
    for (i, j), e_ij in best.items():
        for k in sorted(nbrs[i] & nbrs[j]):
            if k <= j:
                continue  # each triangle once, as i < j < k
            loop = T(k, i) @ T(i, j) @ T(j, k)
            if sum(_error(loop, length_scale)) > threshold:
                continue
            e_jk, e_ik = best[(j, k)], best[(i, k)]
            w = {e: edges[e].weight for e in (e_ij, e_jk, e_ik)}
            for e in w:
                count[e] += 1
                weight[e] += min(v for f, v in w.items() if f != e)
    return count, weight


def _components(n: int, pairs: list[tuple[int, int]]) -> NDArray[np.int64]:
    adj = np.zeros((n, n))
    for a, b in pairs:
        adj[a, b] = adj[b, a] = 1
    return connected_components(csr_matrix(adj), directed=False)[1]


def has_loop(pairs) -> bool:
    """Whether the graph whose edges are the node ``pairs`` (an iterable of (a, b); a pair
    given twice, either way round, is one edge) has a cycle: more distinct pairs than a forest
    on its nodes has (nodes minus connected parts)."""
    distinct = {(min(a, b), max(a, b)) for a, b in pairs if a != b}
    index = {k: i for i, k in enumerate(sorted({k for pair in distinct for k in pair}))}
    parts = len(set(_components(len(index), [(index[a], index[b]) for a, b in distinct]))) if index else 0
    return len(distinct) > len(index) - parts


def _agrees(T: NDArray, U: NDArray, threshold: float, length_scale: float) -> bool:
    """Whether two (4, 4) placements of one scan lie within ``threshold`` of each other."""
    return sum(_error(invert_transform(T) @ U, length_scale)) <= threshold


MAX_LOG_ODDS_WEIGHT = 0.999
"""Weights are capped here before :func:`log_odds`: no single registration is certain."""


def log_odds(weight: float) -> float:
    """The evidence of one registration of calibrated confidence ``weight``, log(p / (1 - p)),
    0 at or below 0.5 (a registration more likely wrong than right vouches for nothing), at
    most that of ``MAX_LOG_ODDS_WEIGHT``: independent registrations add up in these units, so
    two of 0.95 and 0.86 (4.7) outweigh three of 0.82, 0.67 and 0.56 (2.5), which a sum of
    confidences would not."""
    p = min(max(float(weight), 0.5), MAX_LOG_ODDS_WEIGHT)
    return float(np.log(p / (1.0 - p)))


def _disjoint(items: list, scans_of: Callable[[object], tuple[int, ...]]) -> list:
    """The ``items`` (in priority order) that share no scan with an item taken before them: a
    greedy matching, each item's scans given by ``scans_of``."""
    used: set[int] = set()
    out = []
    for item in items:
        mine = set(scans_of(item))
        if not mine & used:
            used |= mine
            out.append(item)
    return out


def independent_evidence(entries: list[int], weights: NDArray, scans: dict[int, tuple[int, ...]] | None) -> float:
    """The evidence (:func:`log_odds`) of the registrations ``entries`` of weight
    ``EVIDENCE_WEIGHT`` or more that share no scan, the heaviest first (:func:`_disjoint`;
    without ``scans``, every such entry counts). Registrations through one scan repeat its
    evidence: a scan that looks alike turned is registered turned by all its neighbours at
    once, wrong the same way."""
    counted = sorted((f for f in entries if weights[f] >= EVIDENCE_WEIGHT), key=lambda f: (-weights[f], f))
    if scans is not None:
        counted = _disjoint(counted, scans.__getitem__)
    return float(sum(log_odds(weights[f]) for f in counted))


def best_alternative(cross: list[tuple[int, NDArray, NDArray]], agreeing: set[int], weights: NDArray,
                     threshold: float, length_scale: float, min_weight: float = CONTRADICTING_WEIGHT,
                     scans: dict[int, tuple[int, ...]] | None = None) -> float:
    """The weight of the best-supported placement of cluster B in cluster A's frame other than
    the one the edges ``agreeing`` support.

    ``cross`` lists the edges between the clusters as (edge, Q, P): Q places the edge's scan of
    B in A's frame, P is that scan's pose in B's frame, so the edge puts B at Q P^-1. Every
    disagreeing edge of at least ``min_weight`` proposes its placement; its support is
    the evidence of the disagreeing edges that place B within ``ALTERNATIVE_SPREAD``
    thresholds of it (:func:`independent_evidence`, the edges' scans from ``scans``: edge ->
    its scans). Wrong registrations scatter
    (each wrong its own way) and count one by one; a coherent alternative (a symmetric room
    taken 180 degrees turned, seen from many scans) gathers them all."""
    others = [(f, Q, P) for f, Q, P in cross if f not in agreeing]
    best = 0.0
    for f, Q, P in others:
        if weights[f] < min_weight:
            continue
        B_in_A = Q @ invert_transform(P)
        support = independent_evidence([h for h, Qh, Ph in others
                                         if _agrees(Qh, B_in_A @ Ph, ALTERNATIVE_SPREAD * threshold, length_scale)],
                                        weights, scans)
        best = max(best, float(support))
    return best


def join_conflict(conflict: Conflict, A: list[int], B: list[int], pose: list[NDArray], T_AB: NDArray) -> float:
    """The pooled fraction of points in free space over every pair of scans (a in ``A``, b in
    ``B``) when cluster B joins cluster A at ``T_AB`` (B's frame into A's; ``pose`` per node in
    its cluster's frame): the summed conflicting points over the summed points seen, NaN when
    no pair sees any."""
    seen = bad = 0
    for a in A:
        for b in B:
            s, c = conflict(a, b, invert_transform(pose[a]) @ T_AB @ pose[b])
            seen, bad = seen + s, bad + c
    return bad / seen if seen else float("nan")


def reindex_join(j: dict, index) -> dict:
    """Join record ``j`` (:func:`join_record`) with its edge indices (``edge``,
    ``agreeing_edges``) mapped through ``index`` (old index -> new: a solve over a subset of the
    edges, or the edges' places in a caller's list)."""
    return {**j, "edge": int(index[j["edge"]]), "agreeing_edges": [int(index[f]) for f in j["agreeing_edges"]]}


def join_record(edge: int, A: list[int], B: list[int], agree: list[int], edges: list[Edge], held: float,
                strongest: float, against: float, conflict: float | None, T_AB: NDArray) -> dict:
    """The evidence of one join of :func:`grow_clusters`, JSON-ready: the edge that proposed it,
    the two clusters' scans, the agreeing cross edges (as scan pairs with their weight, and as
    indices into ``edges``), how many of them share no
    scan with one another (``independent``: a greedy matching, so two means two disjoint
    registrations vouch for the join), their summed and largest weight, the best-supported
    other placement's weight, and the free-space conflict (None without a test; NaN when no
    scan pair sees any other's space). ``T_root_a_root_b`` places the first-joined scan of B
    (``root_b``) in the frame of A's (``root_a``)."""
    agreeing = [edges[f] for f in agree]
    independent = len(_disjoint(sorted(agreeing, key=lambda e: -e.weight), lambda e: (e.a, e.b)))
    return {"edge": int(edge), "root_a": int(A[0]), "root_b": int(B[0]),
            "cluster_a": sorted(int(m) for m in A), "cluster_b": sorted(int(m) for m in B),
            "agreeing": [[int(e.a), int(e.b), round(float(e.weight), 4)] for e in agreeing],
            "agreeing_edges": [int(f) for f in agree],
            "independent": independent, "held": round(float(held), 4), "strongest": round(float(strongest), 4),
            "against": round(float(against), 4),
            "conflict": None if conflict is None else (None if np.isnan(conflict) else round(float(conflict), 4)),
            "T_root_a_root_b": np.round(T_AB, 6).tolist()}


def _two_hop_paths(A: list[int], B: list[int], confident: dict[int, list[int]], edges: list[Edge],
                   pose: list[NDArray]) -> list[tuple[NDArray, NDArray, float, tuple[int, int, int]]]:
    """Independent paths a -> k -> b of two edges of ``confident`` (node -> edge indices) from
    a scan a of cluster A through a scan k in neither cluster to a scan b of B, as (Q, P,
    weight, (a, k, b)): Q places b in A's frame along the path, P is b's pose in B's frame, the
    weight is the path's weaker edge. Independent: no two share a scan (the heaviest first), since paths
    through one scan, or onto one scan, repeat one registration's evidence."""
    in_a, in_b = set(A), set(B)

    def maps(f: int, into: int) -> tuple[int, NDArray]:  # (the edge's other node, T into <- other)
        g = edges[f]
        return (g.b, g.T_a_b) if g.a == into else (g.a, invert_transform(g.T_a_b))

    out = []
    for a in A:
        for f in confident[a]:
            k, T_a_k = maps(f, a)
            if k in in_a or k in in_b:
                continue
            for h in confident[k]:
                b, T_k_b = maps(h, k)
                if b in in_b:
                    out.append((a, k, b, pose[a] @ T_a_k @ T_k_b, pose[b], min(edges[f].weight, edges[h].weight)))
    chosen = _disjoint(sorted(out, key=lambda p: (-p[5], p[0], p[1], p[2])), lambda p: p[:3])
    return [(Q, P, w, (a, k, b)) for a, k, b, Q, P, w in chosen]


def grow_clusters(n: int, edges: list[Edge], order: list[int], threshold: float, length_scale: float,
                  single_edge_weight: float = SINGLE_EDGE_WEIGHT, conflict: Conflict | None = None,
                  max_conflict: float = MAX_JOIN_CONFLICT, refine_joins: bool = True,
                  joins: list[dict] | None = None, refused: list[dict] | None = None,
                  group_turn: GroupTurn | None = None, max_group_turned_fit: float = MAX_GROUP_TURNED_FIT
                  ) -> list[dict[int, NDArray]]:
    """Join nodes into rigid clusters along the edges in ``order`` (best first), each join
    checked against every edge between the two clusters.

    An edge between two clusters proposes where one lies in the other's frame. The cross edges
    that agree with it are its evidence; against it stands the best-supported other placement
    the cross edges propose (:func:`best_alternative`): scattered wrong registrations do not add
    up against a right one, a coherent alternative does. A join needs an agreeing edge of
    weight ``single_edge_weight`` or more, and more agreeing weight than the best alternative
    has. Many agreeing doubtful edges are not enough:
    a cluster registered 180 degrees turned in a nearly symmetric room agrees with itself
    across all its scans at once (mit_lab's first 20 fragments), so only a confident
    registration vouches for a join, and only one that does not fit about as well turned
    (``Edge.ambiguous``: in a symmetric room a right registration and a turned one fit alike,
    so the fit is no evidence of which it is).

    With ``conflict`` (scans a, b and ``T_a_b`` -> (points seen, points in free space), both
    ways; :mod:`yoho.visibility`), a join that puts more than ``max_conflict`` of the points
    its scan pairs see into each other's free space (:func:`join_conflict`) is refused: a
    symmetric room joined turned fits its walls but fills the space its sensors saw through.

    With ``group_turn`` (:data:`GroupTurn`), a join it measures whose clusters fit over
    ``max_group_turned_fit`` as well turned is refused, after every other check passed: the
    symmetric alternative of the whole group, where ``Edge.ambiguous`` is that of one
    registration. A turned placement that ``conflict`` would refuse (more than
    ``max_conflict`` in free space) is no alternative: a small group fits a large one's walls
    better turned in many real rooms, but only a symmetric room leaves the turned placement's
    free space as empty as the join's.

    With ``refine_joins``, each joined cluster's poses are refined by :func:`irls` over every
    edge inside it before the next join is weighed: a cluster grown along a chain of edges
    bends (each edge's error adds up along it), and its far scans then disagree with right
    cross edges that a straightened cluster would accept.

    With ``joins`` (a list), every join made is appended to it as its evidence
    (:func:`join_record`). With ``refused`` (a list), the strongest refused join (by its
    strongest agreeing weight, then its evidence) between every two clusters that end apart is
    appended to it, as the same record with a ``reason``: what a user of a split scene needs
    to know to mend it.

    Returns:
        The clusters of two or more nodes: node -> (4, 4) pose in the frame of the cluster's
        smallest node.
    """
    cluster = list(range(n))
    members: dict[int, list[int]] = {i: [i] for i in range(n)}
    pose = [np.eye(4) for _ in range(n)]
    weights = np.array([e.weight for e in edges])
    confident: dict[int, list[int]] = {i: [] for i in range(n)}  # node -> its edges of a loop path
    tried: list[dict] = []  # refused joins (with ``refused``)
    for f, g in enumerate(edges):
        if g.a != g.b and g.weight >= PATH_EDGE_WEIGHT:
            confident[g.a].append(f)
            confident[g.b].append(f)
    for k in order:
        e = edges[k]
        A, B = cluster[e.a], cluster[e.b]
        if A == B:
            continue
        T_AB = pose[e.a] @ e.T_a_b @ invert_transform(pose[e.b])  # frame of B into frame of A
        cross = []  # (edge, its scan pb of B placed in A's frame, pb's pose in B's frame)
        scans_of: dict[int, tuple[int, ...]] = {}  # each entry's scans
        for f, g in enumerate(edges):
            if {cluster[g.a], cluster[g.b]} != {A, B} or g.a == g.b:
                continue
            pa, pb = (g.a, g.b) if cluster[g.a] == A else (g.b, g.a)
            T = g.T_a_b if pa == g.a else invert_transform(g.T_a_b)  # maps pb into pa
            cross.append((f, pose[pa] @ T, pose[pb]))
            scans_of[f] = (pa, pb)
        # loops through a third scan: a -> k -> b over two confident registrations, k outside both
        # clusters, each such path one more placement of B (weight: its weaker edge), indexed
        # after the edges
        # (not for a single scan: every such path ends in one of its own registrations, which share
        # its mistake when it looks alike turned)
        paths = (_two_hop_paths(members[A], members[B], confident, edges, pose)
                 if len(members[A]) > 1 and len(members[B]) > 1 else [])
        cross += [(len(edges) + m, Q, P) for m, (Q, P, _, _) in enumerate(paths)]
        scans_of.update({len(edges) + m: path for m, (_, _, _, path) in enumerate(paths)})
        weights_ext = np.concatenate([weights, [w for _, _, w, _ in paths]])
        agree = [f for f, Q, P in cross if _agrees(Q, T_AB @ P, threshold, length_scale)]
        direct = [f for f in agree if f < len(edges)]
        # a scan joining alone has no loop and no free-space evidence beyond its own edges:
        # any registration more likely right than wrong that places it elsewhere stands against
        alone = len(members[A]) == 1 or len(members[B]) == 1
        against = best_alternative(cross, set(agree), weights_ext, threshold, length_scale,
                                   CONTRADICTING_WEIGHT_SCAN if alone else CONTRADICTING_WEIGHT,
                                   None if alone else scans_of)
        counted = [f for f in agree if weights_ext[f] >= EVIDENCE_WEIGHT]  # doubtful ones vouch for nothing
        # between two groups, registrations that share a scan repeat its evidence; a single scan's
        # all share it, so there each counts (and one against another is no check, below)
        held = independent_evidence(counted, weights_ext, None if alone else scans_of)
        strongest = float(weights[direct].max()) if direct else 0.0
        # a registration that fits about as well turned (a symmetric room) vouches for no join
        vouching = [f for f in direct if not edges[f].ambiguous]
        strongest_plain = float(weights[vouching].max()) if vouching else 0.0

        def refuse(reason: str, fraction: float | None = None, **measured) -> None:
            if refused is not None:
                tried.append({**join_record(k, members[A], members[B], direct, edges, held, strongest, against,
                                            fraction, T_AB), **measured, "reason": reason})

        if strongest < single_edge_weight:
            refuse(f"no agreeing registration is confident enough (best {strongest:.2f} < {single_edge_weight})")
            continue
        if strongest_plain < single_edge_weight:
            refuse(f"every confident registration that agrees with it fits about as well turned (best "
                   f"unambiguous confidence {strongest_plain:.2f} < {single_edge_weight})")
            continue
        if held <= against:
            refuse(f"another placement is better supported (evidence {against:.2f} against {held:.2f}, in log-odds)")
            continue
        if against > 0 and len(counted) < 2:  # one registration against another is no check
            refuse(f"one registration (confidence {strongest:.2f}) stands against another that places the group "
                   f"elsewhere (evidence {against:.2f}), and no second registration decides")
            continue
        agree = direct
        fraction = join_conflict(conflict, members[A], members[B], pose, T_AB) if conflict is not None else None
        if fraction is not None and fraction > max_conflict:
            refuse(f"it puts {100 * fraction:.1f} % of the points into space a sensor saw through "
                   f"(at most {100 * max_conflict:.0f} %)", fraction)
            continue
        measured = {}
        if group_turn is not None and (alternative := group_turn(members[A], members[B], pose, T_AB)) is not None:
            turned, T_turned = alternative
            measured["turned_fit"] = round(float(turned), 4)
            ambiguous = turned > max_group_turned_fit
            if ambiguous and T_turned is not None and conflict is not None:
                turned_conflict = join_conflict(conflict, members[A], members[B], pose, T_turned)
                measured["turned_conflict"] = None if np.isnan(turned_conflict) else round(float(turned_conflict), 4)
                # a turned placement that fills seen space is no alternative
                ambiguous = not turned_conflict > max_conflict
            if ambiguous:
                refuse(f"the two groups fit about as well turned (the best turned placement fits "
                       f"{measured['turned_fit']:.2f} as well; at most {max_group_turned_fit})", fraction, **measured)
                continue
        if joins is not None:
            joins.append({**join_record(k, members[A], members[B], agree, edges, held, strongest, against, fraction,
                                        T_AB), **measured})
        for m in members[B]:
            pose[m] = T_AB @ pose[m]
            cluster[m] = A
        members[A] += members.pop(B)
        if refine_joins and len(members[A]) > 2:
            inside = [f for f, g in enumerate(edges) if g.a != g.b and cluster[g.a] == A and cluster[g.b] == A]
            if len(inside) >= len(members[A]):  # a loop: something to straighten
                refined = irls({m: pose[m] for m in members[A]}, A, edges, inside, threshold, length_scale)
                for m, T in refined.items():
                    pose[m] = T
    if refused is not None:  # the strongest refusal between every two clusters left apart
        strongest_between: dict[tuple[int, int], dict] = {}
        for r in tried:
            key = tuple(sorted((cluster[r["root_a"]], cluster[r["root_b"]])))
            if key[0] != key[1] and (key not in strongest_between or (r["strongest"], r["held"]) > (
                    strongest_between[key]["strongest"], strongest_between[key]["held"])):
                strongest_between[key] = r
        refused.extend(strongest_between[key] for key in sorted(strongest_between))
    out = []
    for root in sorted(members):
        if len(members[root]) < 2:
            continue
        anchor = min(members[root])
        to_anchor = invert_transform(pose[anchor])
        out.append({m: to_anchor @ pose[m] for m in sorted(members[root])})
    return out


def _cauchy(residual: NDArray, scale: float) -> NDArray:
    return 1.0 / (1.0 + (residual / scale) ** 2)


def _project_so3(M: NDArray) -> NDArray:
    u, _, vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def irls(poses: dict[int, NDArray], root: int, edges: list[Edge], use: list[int], threshold: float,
         length_scale: float, iters: int = 15) -> dict[int, NDArray]:
    """Refine ``poses`` (node -> (4, 4), ``root`` fixed at its pose) over the edges ``use`` by
    iteratively reweighted least squares: rotations by weighted chordal averaging
    (R_b = R_a R_ab, linear in the rotations' rows, then projected onto SO(3)), then
    translations (t_b - t_a = R_a t_ab, linear). Edge weights: the edge's weight times a Cauchy
    kernel (scale ``threshold`` / 2) of the mean of its residuals over the iterations so far."""
    free = [i for i in sorted(poses) if i != root]
    if not free or not use:
        return poses
    col = {node: k for k, node in enumerate(free)}
    m = len(free)
    history = np.zeros(len(use))
    poses = {k: v.copy() for k, v in poses.items()}
    base = np.array([edges[k].weight for k in use])
    for it in range(iters):
        res = np.array([sum(_error(_edge_error(edges[k], poses), length_scale)) for k in use])
        history = (history * it + res) / (it + 1)
        w = base * _cauchy(history, threshold / 2)
        # rotations: for each row r, R_ab^T x_a - x_b = 0 with x the r-th row as a column
        A = np.zeros((3 * m, 3 * m))
        rhs = np.zeros((3 * m, 3))
        for wk, k in zip(w, use):
            e = edges[k]
            blocks = {e.a: e.T_a_b[:3, :3].T, e.b: -np.eye(3)}
            for i, Bi in blocks.items():
                for j, Bj in blocks.items():
                    if i in col and j in col:
                        A[3 * col[i]:3 * col[i] + 3, 3 * col[j]:3 * col[j] + 3] += wk * Bi.T @ Bj
                for j, Bj in blocks.items():
                    if i in col and j not in col:  # the root's rows are known: to the right side
                        rhs[3 * col[i]:3 * col[i] + 3] -= wk * Bi.T @ Bj @ poses[j][:3, :3].T
        A += 1e-9 * np.eye(3 * m)
        rows = np.linalg.solve(A, rhs)  # (3m, 3): column r holds row r of every rotation
        for node, c in col.items():
            poses[node][:3, :3] = _project_so3(rows[3 * c:3 * c + 3].T)
        # translations: t_b - t_a = R_a t_ab
        A = np.zeros((3 * m, 3 * m))
        rhs = np.zeros(3 * m)
        for wk, k in zip(w, use):
            e = edges[k]
            d = poses[e.a][:3, :3] @ e.T_a_b[:3, 3]
            for i, s in ((e.a, -1.0), (e.b, 1.0)):
                if i not in col:
                    continue
                for j, s2 in ((e.a, -1.0), (e.b, 1.0)):
                    if j in col:
                        A[3 * col[i]:3 * col[i] + 3, 3 * col[j]:3 * col[j] + 3] += wk * s * s2 * np.eye(3)
                    else:
                        rhs[3 * col[i]:3 * col[i] + 3] -= wk * s * s2 * poses[j][:3, 3]
                rhs[3 * col[i]:3 * col[i] + 3] += wk * s * d
        A += 1e-9 * np.eye(3 * m)
        t = np.linalg.solve(A, rhs)
        for node, c in col.items():
            poses[node][:3, 3] = t[3 * c:3 * c + 3]
    return poses


def refine_open3d(poses: dict[int, NDArray], root: int, edges: list[Edge], use: list[int],
                  threshold: float, length_scale: float) -> dict[int, NDArray]:
    """The same refinement through Open3D's ``global_optimization`` (Levenberg-Marquardt with
    line-process pruning): the spanning edges (those the start fits exactly) are certain, the
    others uncertain loop closures, as in Open3D's multiway-registration recipe. Raises
    ImportError without Open3D."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    nodes = sorted(poses)
    index = {i: k for k, i in enumerate(nodes)}
    graph = reg.PoseGraph()
    for i in nodes:
        graph.nodes.append(reg.PoseGraphNode(poses[i]))
    res0 = edge_residuals([poses.get(i) for i in range(max(nodes) + 1)], [edges[k] for k in use], length_scale)
    for r, k in zip(res0, use):
        e = edges[k]
        info = np.eye(6) * e.weight
        info[:3, :3] *= length_scale ** 2
        # Open3D: edge (source, target, T_target_source) with poses T_world_node.
        graph.edges.append(reg.PoseGraphEdge(index[e.b], index[e.a], e.T_a_b, info, uncertain=not r < 1e-9))
    option = reg.GlobalOptimizationOption(max_correspondence_distance=threshold / 2,
                                          edge_prune_threshold=0.25, reference_node=index[root])
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                                reg.GlobalOptimizationConvergenceCriteria(), option)
    origin = invert_transform(np.asarray(graph.nodes[index[root]].pose))
    out = {i: origin @ np.asarray(graph.nodes[index[i]].pose) for i in nodes}
    out[root] = np.eye(4)
    return out


def solve_multiview(n: int, edges: list[Edge], threshold: float, length_scale: float = 1.0,
                    solver: str = "irls", single_edge_weight: float = SINGLE_EDGE_WEIGHT,
                    conflict: Conflict | None = None, refine_joins: bool = True,
                    max_rounds: int = MAX_UNDO_ROUNDS, contested: bool = True,
                    group_turn: GroupTurn | None = None) -> PoseGraphResult:
    """Place ``n`` nodes from ``edges`` by components (see the module docstring), then undo
    every join that a verified registration contradicts (:func:`verified_contradictions`):
    the agreeing registrations of each such join leave the graph, all in one round, and it is
    solved again, for up to ``max_rounds`` rounds. The result lists them (``undone``).

    Args: as :func:`solve_once`, and ``max_rounds``; ``group_turn``: as :func:`grow_clusters`.
    """
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver '{solver}'; choose from {', '.join(SOLVERS)}")
    banned: set[int] = set()
    undone: list[dict] = []
    rounds = 0
    while True:
        active = [k for k in range(len(edges)) if k not in banned]
        res = solve_once(n, [edges[k] for k in active], threshold, length_scale, solver, single_edge_weight,
                         conflict, refine_joins, contested, group_turn)
        res = _with_edge_indices(res, active, len(edges))
        found = verified_contradictions(edges, res, threshold, length_scale) if rounds < max_rounds else []
        culprits: list[tuple[dict, Edge]] = []
        for k in found:  # the heaviest first; the join that first put its two scans together
            e = edges[k]
            culprit = next((j for j in res.joins if (e.a in j["cluster_a"] and e.b in j["cluster_b"])
                            or (e.b in j["cluster_a"] and e.a in j["cluster_b"])), None)
            if culprit is not None and all(culprit is not c for c, _ in culprits):
                culprits.append((culprit, e))
        if not culprits:
            res.undone = undone
            return res
        rounds += 1
        for culprit, e in culprits:
            banned |= set(culprit["agreeing_edges"])
            undone.append({**{key: v for key, v in culprit.items() if key != "T_root_a_root_b"},
                           "contradicted_by": [int(e.a), int(e.b), round(float(e.weight), 4)]})


def _with_edge_indices(res: PoseGraphResult, active: list[int], n_edges: int) -> PoseGraphResult:
    """``res`` of a solve over the edges ``active`` (indices into the full list of ``n_edges``),
    with every edge index and per-edge array in terms of the full list (the edges left out are
    rejected, their residual NaN and triangle support 0)."""
    m = np.asarray(active, dtype=np.int64)
    residuals = np.full(n_edges, np.nan)
    residuals[m] = res.residuals
    support = np.zeros(n_edges, dtype=np.int64)
    support[m] = res.triangle_support
    inlier = [int(m[k]) for k in res.inlier_edges]
    kept = set(inlier)
    rejected = [k for k in range(n_edges) if k not in kept]
    joins = [reindex_join(j, m) for j in res.joins]
    return PoseGraphResult(res.T_component_scan, res.component, res.anchors, res.support, res.weak, res.uncertainty,
                           inlier, rejected, residuals, support, res.reasons, joins,
                           refused=[reindex_join(j, m) for j in res.refused])


def gross_contradictions(edges: list[Edge], res: PoseGraphResult, threshold: float,
                         min_weight: float = CONTRADICTING_WEIGHT) -> list[int]:
    """The registrations the solved scene grossly contradicts, heaviest first: edges of weight
    ``min_weight`` or more between two scans of one component whose placement differs from the
    edge by more than ``GROSS_ROTATION_DEG`` or ``GROSS_TRANSLATION`` thresholds. Either the
    registration is wrong, or the solve placed one of its scans wrong (a group turned)."""
    poses = res.T_component_scan
    out = []
    for k, e in enumerate(edges):
        if e.weight < min_weight or e.a == e.b:
            continue
        if res.component[e.a] is None or res.component[e.a] != res.component[e.b]:
            continue
        rot, trans = _error(_edge_error(e, poses), 1.0)
        if np.rad2deg(rot) > GROSS_ROTATION_DEG or trans > GROSS_TRANSLATION * threshold:
            out.append(k)
    return sorted(out, key=lambda k: (-edges[k].weight, k))


def verified_contradictions(edges: list[Edge], res: PoseGraphResult, threshold: float, length_scale: float,
                            min_weight: float = CONTRADICTING_WEIGHT) -> list[int]:
    """The registrations the solved scene grossly contradicts (:func:`gross_contradictions`)
    although a loop verifies them, heaviest first: they close a triangle with two other edges of
    weight ``min_weight`` or more (:func:`triangle_support`). A verified registration is evidence
    that the solve joined a group of scans wrong (a room turned): the group's placement rests on
    registrations that agree with each other, not with the rest of the scene."""
    count, _ = triangle_support(len(res.component), edges, threshold, length_scale, min_weight)
    return [k for k in gross_contradictions(edges, res, threshold, min_weight) if count[k] > 0]


def claimed_elsewhere(i: int, cluster: list[int], poses: list[NDArray | None], edges: list[Edge],
                      threshold: float, length_scale: float, min_weight: float = CONTRADICTING_WEIGHT
                      ) -> tuple[int, list[int]] | None:
    """Whether another cluster claims node ``i``: registrations of weight ``min_weight`` or more
    between ``i`` and two or more distinct nodes of one other cluster that agree with each other
    on where ``i`` lies in that cluster's frame, while no other registration of that weight
    between the two clusters agrees with the join of them that this placement implies (then the
    claim is no join the growth missed but a contest: the scan is placed one way in its own
    cluster and another way in that one, and at most one of them is right).

    ``cluster`` and ``poses`` per node: its cluster label (negative: unplaced) and (4, 4) pose
    in its cluster's frame (None: unplaced). Returns (the claiming cluster, its agreeing edges)
    or None."""
    mine = cluster[i]
    claims: dict[int, list[tuple[int, int, NDArray]]] = {}  # cluster -> (edge, node, i in its frame)
    for k, e in enumerate(edges):
        if e.weight < min_weight or i not in (e.a, e.b) or e.a == e.b:
            continue
        j = e.a if e.b == i else e.b
        if poses[j] is None or cluster[j] < 0 or cluster[j] == mine:
            continue
        T_j_i = e.T_a_b if e.a == j else invert_transform(e.T_a_b)
        claims.setdefault(cluster[j], []).append((k, j, poses[j] @ T_j_i))
    for d in sorted(claims):
        entries = claims[d]
        for _, _, P in entries:
            agreeing = [(k, j) for k, j, Q in entries if _agrees(P, Q, threshold, length_scale)]
            if len({j for _, j in agreeing}) < 2:
                continue
            T_d_mine = P @ invert_transform(poses[i])  # the join this placement implies
            confirmed = False
            for k, e in enumerate(edges):
                if e.weight < min_weight or i in (e.a, e.b) or e.a == e.b:
                    continue
                u, v = (e.a, e.b) if cluster[e.a] == mine and cluster[e.b] == d else \
                    (e.b, e.a) if cluster[e.b] == mine and cluster[e.a] == d else (None, None)
                if u is None or poses[u] is None or poses[v] is None:
                    continue
                T_v_u = e.T_a_b if e.a == v else invert_transform(e.T_a_b)
                if _agrees(poses[v] @ T_v_u, T_d_mine @ poses[u], threshold, length_scale):
                    confirmed = True
                    break
            if not confirmed:
                return d, sorted(k for k, _ in agreeing)
    return None


def solve_once(n: int, edges: list[Edge], threshold: float, length_scale: float = 1.0,
               solver: str = "irls", single_edge_weight: float = SINGLE_EDGE_WEIGHT,
               conflict: Conflict | None = None, refine_joins: bool = True,
               contested: bool = True, group_turn: GroupTurn | None = None) -> PoseGraphResult:
    """One solve: place ``n`` nodes from ``edges`` by components (see the module docstring).

    Args:
        threshold: residual (rotation angle x ``length_scale`` + translation, data units) within
            which an edge agrees with the poses, and a triangle is closed.
        length_scale: data units per radian of rotation error.
        solver: "irls" (:func:`irls`) or "open3d" (:func:`refine_open3d`).
        single_edge_weight: see :data:`SINGLE_EDGE_WEIGHT`.
        conflict: the free-space test that every join must pass (:func:`grow_clusters`); None:
            no such test.
        refine_joins: straighten each cluster by :func:`irls` after every join
            (:func:`grow_clusters`).
        contested: leave out every scan that another cluster claims
            (:func:`claimed_elsewhere`), and every group of three or more scans apart from the
            largest whose registrations of ``single_edge_weight`` or more close no loop (a pair
            apart is one registration, as ``yoho register`` gives it); since 2026-12-24, False:
            the solve before.
        group_turn: the turned-fit test of every join of two groups (:func:`grow_clusters`);
            None: no such test.
    """
    refine = irls if solver == "irls" else refine_open3d
    count, tri_weight = triangle_support(n, edges, threshold, length_scale, TRIANGLE_EDGE_WEIGHT)
    weights = np.array([e.weight for e in edges])
    trusted = [k for k, e in enumerate(edges)
               if e.a != e.b and (tri_weight[k] >= TRUSTED_TRIANGLE_WEIGHT or e.weight >= single_edge_weight)]
    order = sorted(trusted, key=lambda k: (-tri_weight[k], -weights[k], k))
    poses: list[NDArray | None] = [None] * n
    cluster = [-1] * n
    joins: list[dict] = []
    refused: list[dict] = []
    for c, start in enumerate(grow_clusters(n, edges, order, threshold, length_scale, single_edge_weight, conflict,
                                            refine_joins=refine_joins, joins=joins, refused=refused,
                                            group_turn=group_turn)):
        root = min(start)
        inside = [k for k, e in enumerate(edges) if e.a in start and e.b in start and e.a != e.b]
        for i, T in refine(start, root, edges, inside, threshold, length_scale).items():
            poses[i], cluster[i] = T, c
    res = edge_residuals(poses, edges, length_scale)
    res[[k for k, e in enumerate(edges) if cluster[e.a] != cluster[e.b]]] = np.nan  # frames unrelated
    agree = [k for k in range(len(edges)) if res[k] <= threshold]
    reasons: dict[int, str] = {}
    weak = [False] * n
    changed = True
    while changed:  # dropping a scan can leave a neighbour with one agreeing edge: repeat
        changed = False
        for i in range(n):
            if poses[i] is None:
                continue
            mine = [k for k in agree if i in (edges[k].a, edges[k].b)
                    and poses[edges[k].a] is not None and poses[edges[k].b] is not None]
            own = [k for k, e in enumerate(edges) if i in (e.a, e.b) and e.a != e.b]
            held = float(weights[mine].sum()) if mine else 0.0
            # against a single agreeing edge: the best-supported other placement of scan i that
            # its edges to placed scans propose (edges to unplaced scans say nothing about it)
            proposals = []
            for k in own:
                j = edges[k].a if edges[k].b == i else edges[k].b
                if poses[j] is not None:
                    T = edges[k].T_a_b if edges[k].a == j else invert_transform(edges[k].T_a_b)  # maps i into j
                    proposals.append((k, poses[j] @ T, np.eye(4)))
            against = best_alternative(proposals, set(mine), weights, threshold, length_scale,
                                       CONTRADICTING_WEIGHT_SCAN) if len(mine) == 1 else 0.0
            claim = claimed_elsewhere(i, cluster, poses, edges, threshold, length_scale) if contested else None
            if claim is None and ((len(mine) >= 2 and held >= single_edge_weight) or (
                    len(mine) == 1 and weights[mine[0]] >= single_edge_weight and against == 0)):
                weak[i] = len(mine) == 1
                continue
            if claim is not None:
                reasons[i] = (f"another group of scans places it elsewhere: {len(claim[1])} registrations that agree "
                              f"with each other (confidence {', '.join(f'{weights[k]:.2f}' for k in claim[1])}), "
                              "where nothing else of the two groups agrees with joining them so")
            elif not mine:
                reasons[i] = f"none of its {len(own)} registrations agrees with the others' placement"
            elif len(mine) >= 2:
                reasons[i] = (f"the {len(mine)} registrations that agree with its placement are too doubtful "
                              f"together (confidence {held:.2f} < {single_edge_weight})")
            elif weights[mine[0]] >= single_edge_weight:
                reasons[i] = (f"its registrations disagree: one (confidence {weights[mine[0]]:.2f}) agrees with the "
                              f"others' placement, others of confidence {against:.2f} place it elsewhere, and "
                              "no second registration decides between them")
            else:
                reasons[i] = (f"held by one registration that no loop checks, of confidence "
                              f"{weights[mine[0]]:.2f} < {single_edge_weight}")
            poses[i], changed = None, True
    for i in range(n):
        own = [k for k, e in enumerate(edges) if i in (e.a, e.b) and e.a != e.b]
        if poses[i] is not None or i in reasons:
            continue
        if not own:
            reasons[i] = "no registration with any other scan"
        elif weights[own].max() < single_edge_weight:
            reasons[i] = (f"none of its {len(own)} registrations is confident enough to place it (best confidence "
                          f"{weights[own].max():.2f} < {single_edge_weight})")
        else:
            reasons[i] = (f"its registrations contradict each other: its confident ones are outweighed by others "
                          f"that disagree, or one stands against another with no second to decide (best confidence "
                          f"{weights[own].max():.2f})")
    # components of the agreeing edges between placed nodes, largest first
    kept = [k for k in agree if poses[edges[k].a] is not None and poses[edges[k].b] is not None]
    labels = _components(n, [(edges[k].a, edges[k].b) for k in kept])
    groups = sorted({int(labels[i]) for i in range(n) if poses[i] is not None},
                    key=lambda g: (-int(np.sum((labels == g) & np.array([p is not None for p in poses]))),
                                   int(np.flatnonzero(labels == g)[0])))
    if contested:  # a group of three or more apart from the scene that no confident loop checks is left out
        for g in groups[1:]:
            members = [i for i in range(n) if labels[i] == g and poses[i] is not None]
            inside = [(edges[k].a, edges[k].b) for k in kept if labels[edges[k].a] == g and labels[edges[k].b] == g
                      and weights[k] >= single_edge_weight]
            if len(members) >= 3 and not has_loop(inside):
                for i in members:
                    poses[i] = None
                    reasons[i] = (f"in a group of {len(members)} scans apart from the scene that no loop of "
                                  f"registrations of confidence {single_edge_weight} or more checks")
        groups = [g for g in groups if any(labels[i] == g and poses[i] is not None for i in range(n))]
        kept = [k for k in kept if poses[edges[k].a] is not None and poses[edges[k].b] is not None]
    component: list[int | None] = [None] * n
    anchors: list[int] = []
    out: list[NDArray | None] = [None] * n
    for c, g in enumerate(groups):
        members = [i for i in range(n) if labels[i] == g and poses[i] is not None]
        anchor = members[0]
        anchors.append(anchor)
        to_anchor = invert_transform(poses[anchor])
        for i in members:
            component[i] = c
            out[i] = to_anchor @ poses[i]
        out[anchor] = np.eye(4)
    support = np.zeros(n, dtype=np.int64)
    for k in kept:
        support[edges[k].a] += 1
        support[edges[k].b] += 1
    uncertainty: list[tuple[float, float] | None] = [None] * n
    for i in range(n):
        if out[i] is None:
            continue
        errs = [_error(_edge_error(edges[k], out), 1.0) for k in kept if i in (edges[k].a, edges[k].b)]
        rot = float(np.sqrt(np.mean([np.rad2deg(r) ** 2 for r, _ in errs])))
        uncertainty[i] = (rot, float(np.sqrt(np.mean([t ** 2 for _, t in errs]))))
    final = edge_residuals(out, edges, length_scale)
    final[[k for k, e in enumerate(edges) if component[e.a] != component[e.b]]] = np.nan  # other frames
    kept_set = set(kept)
    rejected = [k for k in range(len(edges)) if k not in kept_set]
    return PoseGraphResult(out, component, anchors, support, [w and c is not None for w, c in zip(weak, component)],
                           uncertainty, kept, rejected, final, count, reasons, joins, refused=refused)
