"""Robust pose-graph optimisation over SE(3): place many scans from pairwise registrations.

Nodes are scans with poses ``T_world_scan`` (node 0 is the world). An edge (a, b) carries a
measured ``T_a_b`` (maps scan b into scan a's frame) and a weight. Wrong edges are found by
loop consistency: after a robust solve (Cauchy loss on the residuals), an edge whose residual
stays beyond the pruning threshold disagrees with the loops through it; it is dropped and the
graph is solved again, until no edge is left to drop (a line process in its simplest form).

Two solvers, tested on the same graphs: :func:`optimise_scipy` (``scipy.optimize.least_squares``,
always there) and :func:`optimise_open3d` (Open3D's ``global_optimization`` with line-process
pruning, the ``baselines`` extra).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial.transform import Rotation

from yoho.geometry import invert_transform, make_transform


SOLVERS = ("auto", "scipy", "open3d")
"""Pose-graph solvers by name (``--solver``); "auto" takes Open3D's when it is installed."""


@dataclass
class Edge:
    """A pairwise registration: ``T_a_b`` maps scan b into scan a's frame; ``weight`` > 0
    (for example the edge's confidence)."""

    a: int
    b: int
    T_a_b: NDArray[np.float64]
    weight: float = 1.0


@dataclass
class PoseGraphResult:
    """Poses of the scans connected to node 0 through consistent edges.

    Attributes:
        T_world_scan: per node, (4, 4) or None when the node could not be placed.
        inlier_edges / rejected_edges: indices into the input edge list.
        residuals: per input edge, its final residual (rotation in radians times
            ``length_scale`` plus translation, data units) under the placed poses (NaN when
            one of its nodes is unplaced).
    """

    T_world_scan: list[NDArray[np.float64] | None]
    inlier_edges: list[int]
    rejected_edges: list[int]
    residuals: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))


def spanning_tree_poses(n: int, edges: list[Edge], use: list[int],
                        weights: NDArray | None = None) -> list[NDArray | None]:
    """Chain the edges of a maximum-weight spanning tree from node 0 (``weights`` per edge
    default to the edges' own); nodes outside node 0's component get None."""
    if not use:
        return [np.eye(4)] + [None] * (n - 1)
    weights = np.array([e.weight for e in edges]) if weights is None else weights
    w = np.zeros((n, n))
    for k in use:
        e = edges[k]
        w[e.a, e.b] = w[e.b, e.a] = max(w[e.a, e.b], weights[k])
    tree = minimum_spanning_tree(csr_matrix(np.triu(-w))).toarray()
    tree = (tree + tree.T) != 0
    order, parents = breadth_first_order(csr_matrix(tree.astype(float)), 0, directed=False)
    best: dict[tuple[int, int], tuple] = {}
    for k in use:
        e = edges[k]
        if (e.a, e.b) not in best or weights[k] > best[(e.a, e.b)][1]:
            best[(e.a, e.b)] = (e.T_a_b, weights[k])
    poses: list[NDArray | None] = [None] * n
    poses[0] = np.eye(4)
    for node in order[1:]:
        if node < 0:
            continue
        parent = parents[node]
        T = best[(parent, node)][0] if (parent, node) in best else invert_transform(best[(node, parent)][0])
        poses[node] = poses[parent] @ T
    return poses


def consensus_poses(n: int, edges: list[Edge], use: list[int], threshold: float,
                    length_scale: float, trees: int = 64, seed: int = 0) -> list[NDArray | None]:
    """Initial poses robust to wrong edges: of ``trees`` spanning trees (the maximum-weight one,
    then ones with randomly re-weighted edges), the chain that the most edge weight agrees with
    (residual below ``threshold``): most edges first, then most weight. A wrong edge in a
    tree breaks the loops through it, so the trees that avoid wrong edges win, however much
    weight the wrong edge carries."""
    rng = np.random.default_rng(seed)
    base = np.array([e.weight for e in edges], dtype=np.float64)
    best, best_score = None, -1.0
    for t in range(trees):
        w = base if t == 0 else base * rng.uniform(0.05, 1.0, len(edges))
        poses = spanning_tree_poses(n, edges, use, w)
        res = edge_residuals(poses, edges, length_scale)
        agree = [k for k in use if res[k] <= threshold]
        score = len(agree) + float(sum(base[k] for k in agree)) / (1.0 + float(base.sum()))
        if score > best_score + 1e-12:
            best, best_score = poses, score
    return best


def _residuals(x: NDArray, fixed: NDArray, free: list[int], edges: list[Edge], use: list[int],
               length_scale: float) -> NDArray:
    poses = _poses_from(x, fixed, free)
    out = np.empty((len(use), 6))
    for row, k in enumerate(use):
        e = edges[k]
        err = invert_transform(e.T_a_b) @ invert_transform(poses[e.a]) @ poses[e.b]
        out[row, :3] = Rotation.from_matrix(err[:3, :3]).as_rotvec() * length_scale
        out[row, 3:] = err[:3, 3]
        out[row] *= np.sqrt(e.weight)
    return out.ravel()


def _poses_from(x: NDArray, fixed: NDArray, free: list[int]) -> dict[int, NDArray]:
    poses = {0: fixed}
    for i, node in enumerate(free):
        rv, t = x[6 * i:6 * i + 3], x[6 * i + 3:6 * i + 6]
        poses[node] = make_transform(Rotation.from_rotvec(rv).as_matrix(), t)
    return poses


def edge_residuals(poses: list[NDArray | None], edges: list[Edge], length_scale: float) -> NDArray:
    """Unweighted residual norm of every edge under ``poses`` (NaN where a node is unplaced)."""
    out = np.full(len(edges), np.nan)
    for k, e in enumerate(edges):
        if poses[e.a] is None or poses[e.b] is None:
            continue
        err = invert_transform(e.T_a_b) @ invert_transform(poses[e.a]) @ poses[e.b]
        out[k] = np.linalg.norm(np.concatenate([Rotation.from_matrix(err[:3, :3]).as_rotvec() * length_scale,
                                                err[:3, 3]]))
    return out


def component_of_zero(n: int, edges: list[Edge], use: list[int]) -> set[int]:
    """The nodes that the edges ``use`` connect to node 0 (node 0 included)."""
    adj = np.zeros((n, n))
    for k in use:
        adj[edges[k].a, edges[k].b] = adj[edges[k].b, edges[k].a] = 1
    _, labels = connected_components(csr_matrix(adj), directed=False)
    return {i for i in range(n) if labels[i] == labels[0]}


def optimise_scipy(n: int, edges: list[Edge], prune_threshold: float, length_scale: float = 1.0,
                   max_rounds: int = 20, seed: int = 0) -> PoseGraphResult:
    """Robust pose-graph optimisation with ``scipy.optimize.least_squares``.

    Starts from :func:`consensus_poses` with the edges that agree with them, solves with a
    Cauchy loss, and drops the worst edge while one exceeds the threshold (solving again).

    Args:
        n: number of nodes (node 0 is the world frame).
        prune_threshold: an edge whose residual norm (see ``length_scale``) exceeds this
            after a solve is dropped, worst first, and the graph is solved again.
        length_scale: metres (data units) per radian of rotation error in the residual.
        seed: for the random spanning trees of the consensus start.
    """
    every = list(range(len(edges)))
    start = consensus_poses(n, edges, every, prune_threshold, length_scale, seed=seed)
    res = edge_residuals(start, edges, length_scale)
    use = [k for k in every if res[k] <= prune_threshold]
    rejected = [k for k in every if k not in use]
    for _ in range(max_rounds):
        keep = component_of_zero(n, edges, use)
        use = [k for k in use if edges[k].a in keep and edges[k].b in keep]
        init = spanning_tree_poses(n, edges, use)
        free = [i for i in range(1, n) if init[i] is not None]
        poses = init
        if free:
            x0 = np.concatenate([np.concatenate([Rotation.from_matrix(init[i][:3, :3]).as_rotvec(), init[i][:3, 3]])
                                 for i in free])
            sol = least_squares(_residuals, x0, args=(np.eye(4), free, edges, use, length_scale),
                                loss="cauchy", f_scale=prune_threshold / 2, method="trf", x_scale="jac")
            placed = _poses_from(sol.x, np.eye(4), free)
            poses = [placed.get(i) for i in range(n)]
        res = edge_residuals(poses, edges, length_scale)
        worst = max(use, key=lambda k: res[k], default=None)
        if worst is None or not res[worst] > prune_threshold:
            return PoseGraphResult(poses, use, rejected, res)
        use = [k for k in use if k != worst]
        rejected.append(worst)
    return PoseGraphResult(poses, use, rejected, res)  # pragma: no cover - round limit


def optimise_open3d(n: int, edges: list[Edge], prune_threshold: float, length_scale: float = 1.0,
                    seed: int = 0) -> PoseGraphResult:
    """The same graph through Open3D's ``global_optimization`` (Levenberg-Marquardt with
    line-process pruning of uncertain edges), then the same residual test as
    :func:`optimise_scipy` to report inliers.

    It starts from the same :func:`consensus_poses`; the edges of that start's spanning tree
    are marked certain, the others uncertain (loop closures), as in Open3D's
    multiway-registration recipe. Raises ImportError without Open3D.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    init = consensus_poses(n, edges, list(range(len(edges))), prune_threshold, length_scale, seed=seed)
    graph = reg.PoseGraph()
    index = {}
    for i in range(n):
        if init[i] is not None:
            index[i] = len(graph.nodes)
            graph.nodes.append(reg.PoseGraphNode(init[i]))
    res0 = edge_residuals(init, edges, length_scale)
    for k, e in enumerate(edges):
        if e.a not in index or e.b not in index:
            continue
        info = np.eye(6) * e.weight
        info[:3, :3] *= length_scale ** 2
        certain = bool(res0[k] < 1e-9)  # the tree's own edges fit the initial poses exactly
        # Open3D: edge (source, target, T_target_source) with poses T_world_node.
        graph.edges.append(reg.PoseGraphEdge(index[e.b], index[e.a], e.T_a_b, info, uncertain=not certain))
    option = reg.GlobalOptimizationOption(max_correspondence_distance=prune_threshold / 2,
                                          edge_prune_threshold=0.25, reference_node=index[0])
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                                reg.GlobalOptimizationConvergenceCriteria(), option)
    poses: list[NDArray | None] = [None] * n
    for i, j in index.items():
        poses[i] = np.asarray(graph.nodes[j].pose).copy()
    origin = invert_transform(poses[0])
    poses = [None if p is None else origin @ p for p in poses]
    poses[0] = np.eye(4)  # exactly, not up to rounding
    res = edge_residuals(poses, edges, length_scale)
    inliers = [k for k in range(len(edges)) if res[k] <= prune_threshold]
    placed = component_of_zero(n, edges, inliers)
    poses = [p if i in placed else None for i, p in enumerate(poses)]
    return PoseGraphResult(poses, inliers, [k for k in range(len(edges)) if k not in inliers], res)
