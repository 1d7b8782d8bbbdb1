"""Geodesic (shortest free-path) distance to a static goal, for the ``progress`` reward.

With ``reward.progress_metric: geodesic`` the progress term rewards the decrease of the distance
to the goal measured *around* the static obstacles, as navigation benchmarks do (Habitat's
geodesic distance): moving around a U-shaped trap then counts as progress, moving into it does
not. The field is computed once per (scenario, goal) on a grid — Dijkstra on an 8-connected
grid whose blocked cells are those within half a robot radius of an obstacle, distances from
the world's own distance field — and interpolated bilinearly. The law never sees it: it shapes
only the reward, never the dynamics, so the pure law stalls exactly as before.

The same grids answer whether a procedural layout leaves a free path (:func:`grid_reachable`).
Both searches have compiled kernels (numba) with the numpy code here as their reference.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from formation_env import _jit
from formation_env._jit import prange
from formation_env.errors import ConfigError

__all__ = ["GeodesicField", "RowGeodesicFields", "geodesic_field", "grid_reachable"]

_CACHE: dict[tuple, GeodesicField] = {}


@dataclass(frozen=True)
class GeodesicField:
    origin: np.ndarray  # (2,) world position of cell (0, 0)
    resolution: float
    values: np.ndarray  # (H, W) distance to the goal [length]; rows along y, columns along x

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Bilinear interpolation at ``points`` (..., 2); points off the grid use its border."""
        h, w = self.values.shape
        u = np.clip((points[..., 0] - self.origin[0]) / self.resolution, 0.0, w - 1.000001)
        v = np.clip((points[..., 1] - self.origin[1]) / self.resolution, 0.0, h - 1.000001)
        i0, j0 = np.floor(v).astype(np.intp), np.floor(u).astype(np.intp)
        fv, fu = v - i0, u - j0
        f = self.values
        return (
            f[i0, j0] * (1 - fu) * (1 - fv)
            + f[i0, j0 + 1] * fu * (1 - fv)
            + f[i0 + 1, j0] * (1 - fu) * fv
            + f[i0 + 1, j0 + 1] * fu * fv
        )


def geodesic_field(
    table,
    goal: np.ndarray,
    bounds: tuple[float, float, float, float],
    resolution: float,
    inflate: float,
    *,
    key: tuple | None = None,
) -> GeodesicField:
    """Shortest-path distance to ``goal`` over the grid of ``bounds`` avoiding the parts in ``table``.

    ``table`` is the world's part table (``World.table``); cells whose centre is closer than
    ``inflate`` to a part are blocked. ``key`` caches the result across env instances.
    """
    from formation_env.world.fast import part_distances

    if key is not None and key in _CACHE:
        return _CACHE[key]
    x0, y0, x1, y1 = bounds
    w = int(math.ceil((x1 - x0) / resolution)) + 1
    h = int(math.ceil((y1 - y0) / resolution)) + 1
    if w * h > 4_000_000:
        raise ConfigError(
            f"reward.geodesic_resolution: a {w}×{h} grid over the arena is too fine; use a coarser resolution"
        )
    xs = x0 + resolution * np.arange(w)
    ys = y0 + resolution * np.arange(h)
    pts = np.stack(np.meshgrid(xs, ys), -1).reshape(1, -1, 2)
    dist = part_distances(table, pts).min(axis=-1, initial=np.inf).reshape(h, w)
    free = dist > inflate
    gi = int(round((goal[1] - y0) / resolution))
    gj = int(round((goal[0] - x0) / resolution))
    if not (0 <= gi < h and 0 <= gj < w) or not free[gi, gj]:
        raise ConfigError(
            f"goal.point: {goal.tolist()} is off the arena or inside an obstacle, so no geodesic field"
        )
    values = grid_dijkstra(free, gi, gj, resolution)
    steps = _steps(resolution)
    # blocked (and unreachable) cells take their nearest reachable neighbour's value plus the step,
    # so robots touching an obstacle still get a finite, continuous distance
    for _ in range(int(math.ceil(3 * inflate / resolution)) + 4):
        bad = ~np.isfinite(values)
        if not bad.any():
            break
        pad = np.pad(values, 1, constant_values=np.inf)
        nb = np.min(
            np.stack([pad[1 + di : 1 + di + h, 1 + dj : 1 + dj + w] for di, dj, _ in steps]), axis=0
        )
        values = np.where(bad, nb + resolution, values)
    if not np.all(np.isfinite(values)):
        far = ~np.isfinite(values)
        euclid = np.hypot(pts[0, :, 0] - goal[0], pts[0, :, 1] - goal[1]).reshape(h, w)
        values = np.where(far, euclid + np.nanmax(np.where(far, 0.0, values)), values)
    field = GeodesicField(np.array([x0, y0]), float(resolution), values)
    if key is not None:
        _CACHE[key] = field
    return field


# ----------------------------------------------------------------------------- grid searches


def _steps(resolution: float) -> list[tuple[int, int, float]]:
    """The 8-connected moves (di, dj, length), in the order both implementations relax them."""
    return [
        (di, dj, resolution * math.hypot(di, dj))
        for di in (-1, 0, 1)
        for dj in (-1, 0, 1)
        if di or dj
    ]


def grid_dijkstra(free: np.ndarray, gi: int, gj: int, resolution: float) -> np.ndarray:
    """Shortest 8-connected path length (H, W) from cell (gi, gj) through the ``free`` (H, W)
    cells, moves of length ``resolution`` (straight) or ``resolution·√2`` (diagonal); ``inf``
    where unreachable or blocked."""
    if _jit.enabled():
        out = np.empty(free.shape)
        _dijkstra_kernel(np.ascontiguousarray(free, dtype=np.bool_), int(gi), int(gj), float(resolution), out)
        return out
    h, w = free.shape
    vals = np.full((h, w), np.inf)
    vals[gi, gj] = 0.0
    heap = [(0.0, gi, gj)]
    steps = _steps(resolution)
    while heap:
        d, i, j = heapq.heappop(heap)
        if d > vals[i, j]:
            continue
        for di, dj, c in steps:
            a, b = i + di, j + dj
            if 0 <= a < h and 0 <= b < w and free[a, b]:
                nd = d + c
                if nd < vals[a, b]:
                    vals[a, b] = nd
                    heapq.heappush(heap, (nd, a, b))
    return vals


def grid_reachable(free: np.ndarray, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(L,) whether cell ``goal[l]`` can be reached from cell ``start[l]`` through the free cells
    of grid l, by 8-connected moves.

    Args:
        free: (L, H, W) bool, True where a cell is free.
        start, goal: (L, 2) int cell indices (row i along y, column j along x).

    A blocked start or goal is unreachable. The numpy reference grows every grid's reached set
    by one ring of neighbours per iteration, all grids at once, until each has reached its goal
    or stopped growing; the kernel runs a breadth-first search per grid.
    """
    free = np.ascontiguousarray(free, dtype=np.bool_)
    start = np.ascontiguousarray(start, dtype=np.int64).reshape(-1, 2)
    goal = np.ascontiguousarray(goal, dtype=np.int64).reshape(-1, 2)
    nl, h, w = free.shape
    for name, c in (("start", start), ("goal", goal)):
        if c.shape[0] != nl or np.any(c < 0) or np.any(c[:, 0] >= h) or np.any(c[:, 1] >= w):
            raise ValueError(f"grid_reachable: {name} cells must be (L, 2) indices inside the grid")
    if _jit.enabled():
        out = np.empty(nl, dtype=np.bool_)
        _jit.pick(_reach_kernel, nl)(free, start, goal, out)
        return out
    ar = np.arange(nl)
    reached = np.zeros_like(free)
    reached[ar, start[:, 0], start[:, 1]] = free[ar, start[:, 0], start[:, 1]]
    done = reached[ar, goal[:, 0], goal[:, 1]].copy()
    live = np.flatnonzero(~done & reached.reshape(nl, -1).any(axis=1))
    while live.size:
        r = reached[live]
        grown = r.copy()
        grown[:, 1:] |= r[:, :-1]
        grown[:, :-1] |= r[:, 1:]
        row = grown.copy()  # rows grown; the columns pass then makes it the 8-neighbourhood
        grown[:, :, 1:] |= row[:, :, :-1]
        grown[:, :, :-1] |= row[:, :, 1:]
        grown &= free[live]
        changed = (grown != r).reshape(live.size, -1).any(axis=1)
        reached[live] = grown
        done[live] = grown[np.arange(live.size), goal[live, 0], goal[live, 1]]
        live = live[changed & ~done[live]]
    return done


def _reach(free, start, goal, out):  # pragma: no cover - compiled
    nl, h, w = free.shape
    for l in prange(nl):
        seen = np.zeros((h, w), dtype=np.bool_)
        queue = np.empty(h * w, dtype=np.int64)
        si, sj, gi, gj = start[l, 0], start[l, 1], goal[l, 0], goal[l, 1]
        found = False
        if free[l, si, sj] and free[l, gi, gj]:
            found = si == gi and sj == gj
            seen[si, sj] = True
            queue[0] = si * w + sj
            head, tail = 0, 1
            while head < tail and not found:
                c = queue[head]
                head += 1
                i, j = c // w, c % w
                for di in range(-1, 2):
                    for dj in range(-1, 2):
                        a, b = i + di, j + dj
                        if 0 <= a < h and 0 <= b < w and free[l, a, b] and not seen[a, b]:
                            seen[a, b] = True
                            if a == gi and b == gj:
                                found = True
                            queue[tail] = a * w + b
                            tail += 1
        out[l] = found


def _dijkstra(free, gi, gj, res, out):  # pragma: no cover - compiled
    """The numpy reference's Dijkstra with a binary heap of (distance, cell) pairs."""
    h, w = free.shape
    for i in range(h):
        for j in range(w):
            out[i, j] = np.inf
    cap = 8 * h * w + 1
    hd = np.empty(cap)
    hc = np.empty(cap, dtype=np.int64)
    di = np.array([-1, -1, -1, 0, 0, 1, 1, 1])
    dj = np.array([-1, 0, 1, -1, 1, -1, 0, 1])
    cost = np.empty(8)
    for k in range(8):
        cost[k] = res * math.hypot(di[k], dj[k])
    out[gi, gj] = 0.0
    hd[0], hc[0], n = 0.0, gi * w + gj, 1
    while n > 0:
        d, c = hd[0], hc[0]
        n -= 1
        if n > 0:  # move the last entry to the root and sift it down
            hd[0], hc[0] = hd[n], hc[n]
            p = 0
            while True:
                m, l, r = p, 2 * p + 1, 2 * p + 2
                if l < n and (hd[l] < hd[m] or (hd[l] == hd[m] and hc[l] < hc[m])):
                    m = l
                if r < n and (hd[r] < hd[m] or (hd[r] == hd[m] and hc[r] < hc[m])):
                    m = r
                if m == p:
                    break
                hd[p], hd[m] = hd[m], hd[p]
                hc[p], hc[m] = hc[m], hc[p]
                p = m
        i, j = c // w, c % w
        if d > out[i, j]:
            continue
        for k in range(8):
            a, b = i + di[k], j + dj[k]
            if 0 <= a < h and 0 <= b < w and free[a, b]:
                nd = d + cost[k]
                if nd < out[a, b]:
                    out[a, b] = nd
                    q = n  # push and sift up
                    n += 1
                    hd[q], hc[q] = nd, a * w + b
                    while q > 0:
                        p = (q - 1) // 2
                        if hd[p] < hd[q] or (hd[p] == hd[q] and hc[p] <= hc[q]):
                            break
                        hd[p], hd[q] = hd[q], hd[p]
                        hc[p], hc[q] = hc[q], hc[p]
                        q = p


_reach_kernel = _jit.kernel(_reach)


def _block_capsules(free, xs, ys, parts, boxes):  # pragma: no cover - compiled
    """Clear the cells of ``free`` (H, W) within reach of each capsule: ``parts`` (K, 5) holds
    its ends a (2,), b (2,) and the square of its reach, ``boxes`` (K, 4) int the cell range
    i0, i1, j0, j1 it is tested on. Cell (i, j) stays free where the capsule's distance² from
    (xs[j], ys[i]) exceeds that square, each value computed as ``free_grid``'s numpy code does."""
    for k in range(parts.shape[0]):
        ax, ay, bx, by = parts[k, 0], parts[k, 1], parts[k, 2], parts[k, 3]
        lim = parts[k, 4]
        ex, ey = bx - ax, by - ay
        len2 = ex * ex + ey * ey
        den = len2 if len2 > 0 else 1.0
        for i in range(boxes[k, 0], boxes[k, 1]):
            wy = ys[i] - ay
            for j in range(boxes[k, 2], boxes[k, 3]):
                wx = xs[j] - ax
                t = (wx * ex + wy * ey) / den
                t = min(max(t, 0.0), 1.0)
                qx, qy = wx - t * ex, wy - t * ey
                if not (qx * qx + qy * qy > lim):
                    free[i, j] = False


_block_capsules_kernel = _jit.inline(_block_capsules)


def block_capsules(free: np.ndarray, xs: np.ndarray, ys: np.ndarray, parts: np.ndarray, boxes: np.ndarray) -> None:
    """The compiled half of ``LayoutGenerator.free_grid`` (see ``_block_capsules``): ``free``
    (H, W) bool is cleared in place."""
    _block_capsules_kernel(free, xs, ys, parts, boxes)


_dijkstra_kernel = _jit.inline(_dijkstra)


class RowGeodesicFields:
    """One :class:`GeodesicField` per batch row (procedural layouts), all on one grid.

    ``distance(points)`` takes (B, N, 2) points, row b interpolated in row b's field.
    """

    def __init__(self, num_envs: int) -> None:
        self.fields: list[GeodesicField | None] = [None] * int(num_envs)
        self._stack: np.ndarray | None = None

    def set_row(self, b: int, field: GeodesicField) -> None:
        self.fields[b] = field
        self._stack = None

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Bilinear interpolation (B, ...) of row b's field at ``points[b]`` (B, ..., 2)."""
        if any(f is None for f in self.fields):
            raise ConfigError("geodesic: a row has no layout yet (reset it first)")
        f0 = self.fields[0]
        assert f0 is not None
        if self._stack is None:
            self._stack = np.stack([f.values for f in self.fields])  # type: ignore[union-attr]
        vals = self._stack
        b, h, w = vals.shape
        u = np.clip((points[..., 0] - f0.origin[0]) / f0.resolution, 0.0, w - 1.000001)
        v = np.clip((points[..., 1] - f0.origin[1]) / f0.resolution, 0.0, h - 1.000001)
        i0, j0 = np.floor(v).astype(np.intp), np.floor(u).astype(np.intp)
        fv, fu = v - i0, u - j0
        rows = np.arange(b).reshape((b,) + (1,) * (points.ndim - 2))
        return (
            vals[rows, i0, j0] * (1 - fu) * (1 - fv)
            + vals[rows, i0, j0 + 1] * fu * (1 - fv)
            + vals[rows, i0 + 1, j0] * (1 - fu) * fv
            + vals[rows, i0 + 1, j0 + 1] * fu * fv
        )
