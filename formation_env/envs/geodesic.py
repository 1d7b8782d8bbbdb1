"""Geodesic (shortest free-path) distance to a static goal, for the ``progress`` reward.

With ``reward.progress_metric: geodesic`` the progress term rewards the decrease of the distance
to the goal measured *around* the static obstacles, as navigation benchmarks do (Habitat's
geodesic distance): moving around a U-shaped trap then counts as progress, moving into it does
not. The field is computed once per (scenario, goal) on a grid — Dijkstra on an 8-connected
grid whose blocked cells are those within half a robot radius of an obstacle, distances from
the world's own distance field — and interpolated bilinearly. The law never sees it: it shapes
only the reward, never the dynamics, so the pure law stalls exactly as before.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from formation_env.errors import ConfigError

__all__ = ["GeodesicField", "geodesic_field"]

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
    values = np.full((h, w), np.inf)
    values[gi, gj] = 0.0
    heap = [(0.0, gi, gj)]
    steps = [
        (di, dj, resolution * math.hypot(di, dj))
        for di in (-1, 0, 1)
        for dj in (-1, 0, 1)
        if di or dj
    ]
    vals = values  # local alias for speed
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
