"""Exact mutual-nearest-neighbour matching of descriptors, chunked to bound memory."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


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


def mutual_nearest_neighbours(source_descriptors: NDArray, target_descriptors: NDArray,
                              chunk: int = 2048) -> NDArray[np.int64]:
    """Pairs (s, t) where t is s's nearest target descriptor and s is t's nearest source one.

    One pass over the (N, M) matrix of half squared distances, in row chunks, each chunk one
    matrix product of augmented rows [a, |a|^2 / 2, 1] . [-b, 1, |b|^2 / 2] (no further passes
    to add the norms): each chunk gives its rows' nearest targets and updates every target's
    nearest distance so far. A source s with nearest target t is mutual when no source is
    closer to t; on exact ties the smallest source index wins.

    Args:
        source_descriptors: (N, D).
        target_descriptors: (M, D).
    Returns:
        (K, 2) int64 array of [source index, target index], sorted by source index.
    """
    if len(source_descriptors) == 0 or len(target_descriptors) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    src = np.asarray(source_descriptors, dtype=np.float32)
    tgt = np.asarray(target_descriptors, dtype=np.float32)
    ones_s, ones_t = np.ones((len(src), 1), np.float32), np.ones((len(tgt), 1), np.float32)
    src_aug = np.hstack([src, 0.5 * np.einsum("nd,nd->n", src, src)[:, None], ones_s])
    tgt_aug_t = np.ascontiguousarray(
        np.hstack([-tgt, ones_t, 0.5 * np.einsum("md,md->m", tgt, tgt)[:, None]]).T)
    s2t = np.empty(len(src), dtype=np.int64)
    row_best = np.empty(len(src), dtype=np.float32)  # half squared distance to s2t
    col_best = np.full(len(tgt), np.inf, dtype=np.float32)
    for start in range(0, len(src), chunk):
        d = src_aug[start:start + chunk] @ tgt_aug_t
        best = np.argmin(d, axis=1)
        s2t[start:start + chunk] = best
        row_best[start:start + chunk] = d[np.arange(len(d)), best]
        np.minimum(col_best, d.min(axis=0), out=col_best)
    candidates = np.flatnonzero(row_best <= col_best[s2t])
    # Ties: keep the first source of each target (candidates are sorted by source index).
    _, first = np.unique(s2t[candidates], return_index=True)
    keep = np.sort(candidates[first])
    return np.stack([keep, s2t[keep]], axis=1).astype(np.int64)
