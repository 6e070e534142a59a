"""Exact nearest-neighbour matching of descriptors (mutual or union), chunked to bound memory."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from yoho.errors import InputError


def nearest_neighbours(queries: NDArray, database: NDArray, chunk: int = 2048
                       ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Exact L2 nearest neighbour in ``database`` (M, D) of every row of ``queries`` (N, D).

    Returns:
        indices (N,) into database and squared distances (N,).
    """
    q = np.asarray(queries, dtype=np.float32)
    db = np.asarray(database, dtype=np.float32)
    db_sq = np.einsum("md,md->m", db, db)
    idx = np.empty(len(q), dtype=np.int64)
    dist = np.empty(len(q), dtype=np.float64)
    for start in range(0, len(q), chunk):
        block = q[start:start + chunk]
        # ||a - b||^2 = ||a||^2 + ||b||^2 - 2 a.b ; the ||a||^2 term does not change the argmin.
        d = db_sq[None, :] - 2.0 * (block @ db.T)
        best = np.argmin(d, axis=1)
        idx[start:start + chunk] = best
        dist[start:start + chunk] = np.maximum(
            d[np.arange(len(block)), best] + np.einsum("nd,nd->n", block, block), 0.0)
    return idx, dist


MATCHINGS = ("mutual", "union")
"""The match sets :func:`match_descriptors` builds: "mutual" keeps a source keypoint and its
nearest target when each is the other's nearest; "union" keeps every keypoint's nearest
neighbour both ways (each source's nearest target, and each target's nearest source)."""


def check_matching(matching: str) -> str:
    """``matching`` itself, or an InputError naming the choices."""
    if matching not in MATCHINGS:
        raise InputError(f"unknown matching {matching!r}; choose from {', '.join(MATCHINGS)}")
    return matching


def _nearest_both_ways(src: NDArray, tgt: NDArray, chunk: int
                       ) -> tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.int64], NDArray[np.float32]]:
    """Nearest neighbours both ways in one pass over the (N, M) matrix of half squared
    distances, in row chunks, each chunk one matrix product of augmented rows
    [a, |a|^2 / 2, 1] . [-b, 1, |b|^2 / 2]: (s2t (N,), its half squared distances (N,),
    t2s (M,), its half squared distances (M,)). On exact ties the smallest index wins."""
    ones_s, ones_t = np.ones((len(src), 1), np.float32), np.ones((len(tgt), 1), np.float32)
    src_aug = np.hstack([src, 0.5 * np.einsum("nd,nd->n", src, src)[:, None], ones_s])
    tgt_aug_t = np.ascontiguousarray(
        np.hstack([-tgt, ones_t, 0.5 * np.einsum("md,md->m", tgt, tgt)[:, None]]).T)
    s2t = np.empty(len(src), dtype=np.int64)
    row_best = np.empty(len(src), dtype=np.float32)
    t2s = np.zeros(len(tgt), dtype=np.int64)
    col_best = np.full(len(tgt), np.inf, dtype=np.float32)
    for start in range(0, len(src), chunk):
        d = src_aug[start:start + chunk] @ tgt_aug_t
        best = np.argmin(d, axis=1)
        s2t[start:start + chunk] = best
        row_best[start:start + chunk] = d[np.arange(len(d)), best]
        col = np.argmin(d, axis=0)
        col_d = d[col, np.arange(d.shape[1])]
        better = col_d < col_best  # strictly: an earlier chunk's source wins a tie
        t2s[better] = col[better] + start
        col_best[better] = col_d[better]
    return s2t, row_best, t2s, col_best


def match_descriptors(source_descriptors: NDArray, target_descriptors: NDArray,
                      matching: str = "mutual", chunk: int = 2048) -> NDArray[np.int64]:
    """Putative correspondences between two descriptor sets, by exact L2 nearest neighbours.

    Args:
        source_descriptors: (N, D).
        target_descriptors: (M, D).
        matching: one of :data:`MATCHINGS`. "mutual": pairs (s, t) where t is s's nearest
            target and s is t's nearest source (on exact ties the smallest source index wins);
            "union": every (s, s2t(s)) and every (t2s(t), t) not already among them, so the
            mutual pairs once and each other keypoint with its nearest neighbour.
    Returns:
        (K, 2) int64 array of [source index, target index]; mutual pairs sorted by source index,
        union ones as the N source rows followed by the extra target rows (by target index).
    """
    check_matching(matching)
    if len(source_descriptors) == 0 or len(target_descriptors) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    src = np.asarray(source_descriptors, dtype=np.float32)
    tgt = np.asarray(target_descriptors, dtype=np.float32)
    s2t, row_best, t2s, col_best = _nearest_both_ways(src, tgt, chunk)
    if matching == "union":
        extra = np.flatnonzero(s2t[t2s] != np.arange(len(tgt)))  # targets whose nearest source does not pick them
        return np.concatenate([np.stack([np.arange(len(src)), s2t], 1),
                               np.stack([t2s[extra], extra], 1)]).astype(np.int64)
    candidates = np.flatnonzero(row_best <= col_best[s2t])
    # Ties: keep the first source of each target (candidates are sorted by source index).
    _, first = np.unique(s2t[candidates], return_index=True)
    keep = np.sort(candidates[first])
    return np.stack([keep, s2t[keep]], axis=1).astype(np.int64)


def merge_match_sets(first: NDArray, second: NDArray) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Two correspondence sets over the same keypoints as one: (C, 2) int64 the rows of
    ``first`` (K1, 2), then those of ``second`` (K2, 2) not among them, in their order; and (C,)
    bool, True where a row came from ``second``."""
    first = np.asarray(first, np.int64).reshape(-1, 2)
    second = np.asarray(second, np.int64).reshape(-1, 2)
    seen = {tuple(r) for r in first.tolist()}
    new = np.array([tuple(r) not in seen for r in second.tolist()], dtype=bool)
    return (np.concatenate([first, second[new]]),
            np.r_[np.zeros(len(first), bool), np.ones(int(new.sum()), bool)])


def mutual_nearest_neighbours(source_descriptors: NDArray, target_descriptors: NDArray,
                              chunk: int = 2048) -> NDArray[np.int64]:
    """Pairs (s, t) where t is s's nearest target descriptor and s is t's nearest source one:
    :func:`match_descriptors` with "mutual" (see there).

    Args:
        source_descriptors: (N, D).
        target_descriptors: (M, D).
    Returns:
        (K, 2) int64 array of [source index, target index], sorted by source index.
    """
    return match_descriptors(source_descriptors, target_descriptors, "mutual", chunk)
