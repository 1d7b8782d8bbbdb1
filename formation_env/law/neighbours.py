"""Neighbour queries among robots in O(N log N): close pairs and k nearest neighbours.

Large teams must not pay O(N²) per step for "which robots are near which": robot–robot
repulsion needs the pairs within its reach, observations the k nearest neighbours, the config
and the spawn checks the pairs that overlap. The compiled versions sort the points into a
uniform grid (cells sorted by key, binary search for the neighbouring cells); the numpy
references compare every pair (in pieces, so memory stays O(N)). Both give the same answer:
the same pairs in lexicographic order, the same neighbours in order of (distance, index) — the
order of a stable sort by distance, which is what the env has always used.
"""

from __future__ import annotations

import numpy as np

from formation_env import _jit
from formation_env.errors import ShapeError
from formation_env.law import _local_kernels as _lk

__all__ = ["close_pairs", "nearest"]

_ROWS = 512  # rows of the distance matrix the numpy references hold at once


def _points(name: str, points: object, ndim: int) -> np.ndarray:
    arr = np.ascontiguousarray(points, dtype=np.float64)
    if arr.ndim != ndim or arr.shape[-1] != 2:
        want = "(N, 2)" if ndim == 2 else "(B, N, 2)"
        raise ShapeError(f"{name}: expected points of shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name}: points must be finite")
    return arr


def close_pairs(points: np.ndarray, radius: np.ndarray | float = 0.0, reach: float = 0.0) -> np.ndarray:
    """Pairs (P, 2), i < j, lexicographic, of points (N, 2) with |x_j − x_i| < reach + r_i + r_j.

    ``radius`` (N,) or a scalar (discs around the points), ``reach`` ≥ 0 an extra distance.
    With ``reach = 0`` these are the overlapping discs.
    """
    pts = _points("close_pairs", points, 2)
    n = pts.shape[0]
    r = np.ascontiguousarray(np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,)))
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    if _jit.enabled():
        return _lk.close_pairs_kernel(
            np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), r, float(reach)
        )
    found = []
    x, y = pts[:, 0], pts[:, 1]
    for i0 in range(0, n, _ROWS):
        i1 = min(n, i0 + _ROWS)
        ex = x[None, :] - x[i0:i1, None]  # e[a, j] = x_j − x_(i0 + a)
        ey = y[None, :] - y[i0:i1, None]
        d = np.sqrt(ex * ex + ey * ey)
        hit = d < reach + r[i0:i1, None] + r[None, :]
        hit &= np.arange(n)[None, :] > np.arange(i0, i1)[:, None]
        a, j = np.nonzero(hit)
        found.append(np.stack([a + i0, j], 1))
    return np.concatenate(found).astype(np.int64)


def nearest(points: np.ndarray, k: int) -> np.ndarray:
    """Indices (B, N, k) of each point's k nearest other points of its row of ``points``
    (B, N, 2), nearest first, ties by index (a stable sort by distance); 1 ≤ k ≤ N − 1."""
    pts = _points("nearest", points, 3)
    b, n = pts.shape[:2]
    if not (isinstance(k, int | np.integer) and 1 <= k <= n - 1):
        raise ShapeError(f"nearest: k must lie in [1, N − 1] = [1, {n - 1}], got {k!r}")
    out = np.empty((b, n, int(k)), dtype=np.int64)
    if _jit.enabled():
        _jit.pick(_lk.knn_kernel, b)(pts, int(k), out)
        return out
    for row in range(b):
        p = pts[row]
        for i0 in range(0, n, _ROWS):
            i1 = min(n, i0 + _ROWS)
            d = np.linalg.norm(p[None, :, :] - p[i0:i1, None, :], axis=-1)
            d[np.arange(i1 - i0), np.arange(i0, i1)] = np.inf
            out[row, i0:i1] = np.argsort(d, axis=1, kind="stable")[:, :k]
    return out
