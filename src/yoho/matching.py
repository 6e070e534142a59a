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

    Args:
        source_descriptors: (N, D).
        target_descriptors: (M, D).
    Returns:
        (K, 2) int64 array of [source index, target index], sorted by source index.
    """
    if len(source_descriptors) == 0 or len(target_descriptors) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    s2t, _ = nearest_neighbours(source_descriptors, target_descriptors, chunk)
    t2s, _ = nearest_neighbours(target_descriptors, source_descriptors, chunk)
    src = np.arange(len(s2t))
    mutual = t2s[s2t] == src
    return np.stack([src[mutual], s2t[mutual]], axis=1).astype(np.int64)
