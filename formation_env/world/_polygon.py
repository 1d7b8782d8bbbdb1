"""Plane polygon helpers: validation, orientation and an exact convex decomposition.

A concave obstacle is split into convex parts (pymunk shapes are convex) by ear
clipping followed by Hertel–Mehlhorn merging: the union of the parts is exactly the
polygon, and there are at most 4× as many parts as the optimum (usually 1–3 here).
Vertices are (V, 2) float arrays; every function returns new arrays.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "convex_decomposition",
    "drop_collinear",
    "is_convex",
    "polygon_problem",
    "signed_area",
]


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def signed_area(v: np.ndarray) -> float:
    """Shoelace area, positive for counter-clockwise vertices."""
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _segments_intersect(
    p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray, eps: float
) -> bool:
    """Closed segments [p1, p2] and [q1, q2] touch or cross (collinear overlap included)."""
    d1, d2 = _cross(q1, q2, p1), _cross(q1, q2, p2)
    d3, d4 = _cross(p1, p2, q1), _cross(p1, p2, q2)
    if ((d1 > eps and d2 < -eps) or (d1 < -eps and d2 > eps)) and (
        (d3 > eps and d4 < -eps) or (d3 < -eps and d4 > eps)
    ):
        return True

    def on_segment(a: np.ndarray, b: np.ndarray, p: np.ndarray, d: float) -> bool:
        return (
            abs(d) <= eps
            and min(a[0], b[0]) - eps <= p[0] <= max(a[0], b[0]) + eps
            and (min(a[1], b[1]) - eps <= p[1] <= max(a[1], b[1]) + eps)
        )

    return (
        on_segment(q1, q2, p1, d1)
        or on_segment(q1, q2, p2, d2)
        or on_segment(p1, p2, q1, d3)
        or on_segment(p1, p2, q2, d4)
    )


def polygon_problem(v: np.ndarray) -> str | None:
    """Why the vertex list (V, 2) is not a simple polygon with positive area, or ``None``.

    Checks, in order: at least 3 vertices, finite coordinates, no repeated consecutive
    vertex, not all collinear, no two edges touching except consecutive ones at their
    shared vertex (self-intersection, including an edge folding back over its
    neighbour), non-zero area.
    """
    if v.ndim != 2 or v.shape[1] != 2:
        return f"vertices must have shape (V, 2), got {v.shape}"
    n = v.shape[0]
    if n < 3:
        return f"needs at least 3 vertices, got {n}"
    if not np.all(np.isfinite(v)):
        k = int(np.argwhere(~np.isfinite(v))[0, 0])
        return f"vertex {k} is not finite: {v[k].tolist()}"
    scale = float(np.max(np.ptp(v, axis=0)))
    edge = np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1)
    if np.any(edge <= 1e-12 * max(scale, 1e-300)):
        k = int(np.argmax(edge <= 1e-12 * max(scale, 1e-300)))
        return f"vertices {k} and {(k + 1) % n} coincide ({v[k].tolist()})"
    sv = np.linalg.svd(v - v.mean(axis=0), compute_uv=False)
    if sv[-1] <= 1e-10 * max(sv[0], 1e-300):
        return f"has zero area (all {n} vertices are collinear)"
    eps = 1e-12 * scale * scale
    for i in range(n):
        a1, a2 = v[i], v[(i + 1) % n]
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                # neighbours share a vertex; they only intersect if one folds back onto the other
                k_shared = (i + 1) % n if j == i + 1 else 0
                other_a = v[i] if j == i + 1 else v[1]
                other_b = v[(j + 1) % n] if j == i + 1 else v[n - 1]
                c = v[k_shared]
                if (
                    abs(_cross(c, other_a, other_b)) <= eps
                    and float(np.dot(other_a - c, other_b - c)) > 0
                ):
                    return f"is self-intersecting (edges {i} and {j} overlap)"
                continue
            if _segments_intersect(a1, a2, v[j], v[(j + 1) % n], eps):
                return f"is self-intersecting (edges {i} and {j} cross)"
    if abs(signed_area(v)) <= 1e-10 * scale * scale:
        return "has zero area"
    return None


def drop_collinear(v: np.ndarray, rel_tol: float = 1e-12) -> np.ndarray:
    """Remove vertices whose two edges are collinear (pymunk's hull drops them too)."""
    scale = float(np.max(np.ptp(v, axis=0)))
    keep = []
    n = v.shape[0]
    for i in range(n):
        if abs(_cross(v[i - 1], v[i], v[(i + 1) % n])) > rel_tol * scale * scale:
            keep.append(i)
    return v[keep]


def is_convex(v: np.ndarray, rel_tol: float = 1e-12) -> bool:
    """Counter-clockwise ``v`` has no reflex vertex."""
    scale = float(np.max(np.ptp(v, axis=0)))
    n = v.shape[0]
    return all(_cross(v[i - 1], v[i], v[(i + 1) % n]) >= -rel_tol * scale * scale for i in range(n))


def _point_in_triangle(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, eps: float
) -> bool:
    return _cross(a, b, p) >= -eps and _cross(b, c, p) >= -eps and _cross(c, a, p) >= -eps


def _ear_clip(v: np.ndarray) -> list[list[int]]:
    """Triangulate a simple counter-clockwise polygon without collinear vertices."""
    scale = float(np.max(np.ptp(v, axis=0)))
    eps = 1e-12 * scale * scale
    idx = list(range(v.shape[0]))
    tris: list[list[int]] = []
    while len(idx) > 3:
        m = len(idx)
        for k in range(m):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % m]
            a, b, c = v[i0], v[i1], v[i2]
            if _cross(a, b, c) <= eps:
                continue  # reflex (or flat) corner: not an ear
            if any(_point_in_triangle(v[j], a, b, c, eps) for j in idx if j not in (i0, i1, i2)):
                continue
            tris.append([i0, i1, i2])
            del idx[k]
            break
        else:  # pragma: no cover - a simple polygon always has an ear
            raise ValueError("ear clipping failed: polygon is not simple")
    tris.append(idx)
    return tris


def _merge(a: list[int], b: list[int], u: int, w: int) -> list[int]:
    """Merge CCW index polygons ``a`` (holding edge u→w) and ``b`` (holding w→u)."""
    ia = a.index(w)
    a_rot = a[ia:] + a[:ia]  # starts at w, ends at u
    ib = b.index(u)
    b_rot = b[ib:] + b[:ib]  # starts at u, ends at w
    return a_rot + b_rot[1:-1]


def convex_decomposition(v: np.ndarray) -> list[np.ndarray]:
    """Split a simple counter-clockwise polygon (V, 2) into convex CCW parts covering it exactly."""
    v = drop_collinear(v)
    if is_convex(v):
        return [v]
    parts = _ear_clip(v)
    merged = True
    while merged:
        merged = False
        for ia in range(len(parts)):
            pa = parts[ia]
            edges_a = {(pa[k], pa[(k + 1) % len(pa)]) for k in range(len(pa))}
            for ib in range(len(parts)):
                if ib == ia:
                    continue
                pb = parts[ib]
                shared = [(pb[(k + 1) % len(pb)], pb[k]) for k in range(len(pb))]
                hit = next((e for e in shared if e in edges_a), None)
                if hit is None:
                    continue
                cand = _merge(pa, pb, hit[0], hit[1])
                if is_convex(v[cand]):
                    parts[ia] = cand
                    del parts[ib]
                    merged = True
                    break
            if merged:
                break
    return [drop_collinear(v[p]) for p in parts]
