"""Vectorised numpy geometry of the world's convex parts (the fast path).

Every obstacle is a union of convex *parts*, each a pymunk shape: a circle, a capsule
(pymunk ``Segment`` with a radius) or a rounded convex polygon (pymunk ``Poly`` with a
radius). :class:`PartTable` holds their rest-pose vertices and radii, read back from the
very pymunk shapes the world queries, and the functions here answer, for whole batches
at once, the questions pymunk answers one call at a time:

* :func:`part_distances` — signed distance from points to each part's surface (pymunk
  ``point_query`` convention: negative inside), its unit gradient, and the distance ρ
  to the centre of curvature of the nearest boundary point (∞ on a flat face);
* :func:`ray_cast` — first hit of rays against the parts (pymunk ``segment_query_first``
  with radius 0).

Moving parts are handled by a per-row, per-part translation ``disp`` (B, P, 2).
Tests check both against pymunk on thousands of random points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CAPSULE", "CIRCLE", "POLY", "PartTable", "part_distances", "ray_cast", "ray_circles", "ray_primitives"]

CIRCLE, CAPSULE, POLY = 0, 1, 2
_TINY = 1e-12  # below this distance to the core the gradient is taken from the face normal


def _rperp(v: np.ndarray) -> np.ndarray:
    return np.stack([v[..., 1], -v[..., 0]], axis=-1)


@dataclass(frozen=True)
class PartTable:
    """Rest-pose geometry of P convex parts, grouped by type for vectorised queries.

    * ``kind`` (P,) CIRCLE / CAPSULE / POLY; ``radius`` (P,) rounding radius;
      ``element`` (P,) the distance-field term (obstacle or arena wall) owning each part;
      ``center`` (P, 2), ``bound`` (P,) a bounding circle (rounding included).
    * circles: ``circ`` (Pc,) part ids and ``circ_c`` (Pc, 2) centres.
    * capsules: ``cap`` (Ps,) ids, axis ends ``cap_a``, ``cap_b`` (Ps, 2), normal ``cap_n``.
    * polygons: ``poly`` (Pp,) ids; ``poly_v`` (Pp, V, 2) counter-clockwise vertices padded
      by repeating the last one; ``poly_e`` edges v[k+1] − v[k]; ``poly_inv`` 1/|e|² (0 on
      padding); ``poly_n`` outward unit edge normals (0 on padding).
    """

    kind: np.ndarray
    radius: np.ndarray
    element: np.ndarray
    center: np.ndarray
    bound: np.ndarray
    circ: np.ndarray
    circ_c: np.ndarray
    cap: np.ndarray
    cap_a: np.ndarray
    cap_b: np.ndarray
    cap_n: np.ndarray
    poly: np.ndarray
    poly_v: np.ndarray
    poly_e: np.ndarray
    poly_inv: np.ndarray
    poly_n: np.ndarray

    @property
    def num_parts(self) -> int:
        return int(self.kind.shape[0])

    @staticmethod
    def build(kinds: list[int], vertices: list[np.ndarray], radii: list[float], element: list[int]) -> PartTable:
        """Tables from per-part kind, rest-pose vertices ((1|2|V), 2), radius and owning element."""
        kind = np.asarray(kinds, dtype=np.int8).reshape(-1)
        radius = np.asarray(radii, dtype=np.float64).reshape(-1)
        center = np.zeros((len(kinds), 2))
        bound = np.zeros(len(kinds))
        for p, v in enumerate(vertices):
            c = v.mean(axis=0)
            center[p] = c
            bound[p] = float(np.max(np.linalg.norm(v - c, axis=1))) + radius[p]
        circ = np.flatnonzero(kind == CIRCLE)
        cap = np.flatnonzero(kind == CAPSULE)
        poly = np.flatnonzero(kind == POLY)
        circ_c = np.array([vertices[p][0] for p in circ]).reshape(-1, 2)
        cap_a = np.array([vertices[p][0] for p in cap]).reshape(-1, 2)
        cap_b = np.array([vertices[p][1] for p in cap]).reshape(-1, 2)
        d = cap_b - cap_a
        cap_n = _rperp(d / np.linalg.norm(d, axis=1, keepdims=True)) if len(cap) else np.zeros((0, 2))
        vmax = max([vertices[p].shape[0] for p in poly], default=3)
        poly_v = np.zeros((len(poly), vmax, 2))
        for k, p in enumerate(poly):
            v = vertices[p]
            poly_v[k, : len(v)] = v
            poly_v[k, len(v) :] = v[-1]
        poly_e = np.roll(poly_v, -1, axis=1) - poly_v
        if len(poly):
            # the closing edge v[last] → v[0] sits at index count−1; padded edges have zero length
            for k, p in enumerate(poly):
                c = vertices[p].shape[0]
                poly_e[k, c - 1] = poly_v[k, 0] - poly_v[k, c - 1]
                poly_e[k, c:] = 0.0
        len2 = np.sum(poly_e * poly_e, axis=-1)
        poly_inv = np.where(len2 > 0, 1.0 / np.where(len2 > 0, len2, 1.0), 0.0)
        poly_n = _rperp(poly_e) * np.sqrt(poly_inv)[..., None]
        return PartTable(kind, radius, np.asarray(element, dtype=np.intp), center, bound,
                         circ, circ_c, cap, cap_a, cap_b, cap_n, poly, poly_v, poly_e, poly_inv, poly_n)


def _shifted(points: np.ndarray, disp: np.ndarray | None, ids: np.ndarray) -> np.ndarray:
    """(B, N, Q, 2) points minus the translation of parts ``ids``: positions in each part's rest frame."""
    rel = points[:, :, None, :]
    if disp is not None:
        rel = rel - disp[:, None, ids, :]
    return rel


def _poly_query(x: np.ndarray, v: np.ndarray, e: np.ndarray, inv: np.ndarray, n: np.ndarray, r: np.ndarray):
    """Distance, normal, ρ of points x (C, 2) to rounded convex polygons (C, V, 2) (pymunk's algorithm)."""
    w = x[:, None, :] - v  # (C, V, 2)
    t = np.clip(np.einsum("cvk,cvk->cv", w, e) * inv, 0.0, 1.0)
    diff = w - t[..., None] * e
    d2 = np.einsum("cvk,cvk->cv", diff, diff)
    k = np.argmin(d2, axis=1)
    ar = np.arange(x.shape[0])
    dcore = np.sqrt(d2[ar, k])
    inside = np.all(np.einsum("cvk,cvk->cv", w, n) <= 0.0, axis=1)
    signed = np.where(inside, -dcore, dcore)
    small = dcore <= _TINY
    g = diff[ar, k] / np.where(small, 1.0, signed)[:, None]
    g = np.where(small[:, None], n[ar, k], g)
    tk = t[ar, k]
    vertex = (tk <= 0.0) | (tk >= 1.0)
    rho = np.where(inside | ~vertex, np.inf, dcore)
    return signed - r, g, rho


def part_distances(
    table: PartTable,
    points: np.ndarray,
    disp: np.ndarray | None = None,
    cutoff: np.ndarray | float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed distance, unit gradient and curvature radius from ``points`` to every part.

    Args:
        table: the parts.
        points: (B, N, 2) query points (robot centres) [length].
        disp: (B, P, 2) translation of each part in each row, or ``None`` (all at rest).
        cutoff: (B, N) or scalar. Polygon parts whose bounding circle is at least
            ``cutoff`` away are not evaluated exactly; their distance is then a lower
            bound that is itself ``>= cutoff`` (so every distance below ``cutoff`` is exact).
            ``None`` evaluates everything.

    Returns:
        ``dist`` (B, N, P): distance from the point to the part's surface (negative inside);
        ``normal`` (B, N, P, 2): its gradient (unit, pointing away from the part);
        ``rho`` (B, N, P): distance to the centre of curvature of the nearest boundary
        point — circle: |x − centre|; corner of a polygon or capsule: |x − corner|
        (= distance + rounding radius); flat face or inside a polygon core: ``inf``.
    """
    b, n = points.shape[:2]
    p = table.num_parts
    dist = np.empty((b, n, p))
    normal = np.zeros((b, n, p, 2))
    rho = np.full((b, n, p), np.inf)
    if len(table.circ):
        ids = table.circ
        rel = _shifted(points, disp, ids) - table.circ_c
        d = np.sqrt(np.einsum("bnqk,bnqk->bnq", rel, rel))
        small = d <= _TINY
        g = rel / np.where(small, 1.0, d)[..., None]
        g[small] = (0.0, 1.0)  # pymunk's choice at the centre
        dist[:, :, ids] = d - table.radius[ids]
        normal[:, :, ids] = g
        rho[:, :, ids] = d
    if len(table.cap):
        ids = table.cap
        w = _shifted(points, disp, ids) - table.cap_a
        e = table.cap_b - table.cap_a
        t = np.clip(np.einsum("bnqk,qk->bnq", w, e) / np.sum(e * e, axis=-1), 0.0, 1.0)
        diff = w - t[..., None] * e
        d = np.sqrt(np.einsum("bnqk,bnqk->bnq", diff, diff))
        small = d <= _TINY
        g = diff / np.where(small, 1.0, d)[..., None]
        g = np.where(small[..., None], table.cap_n, g)
        dist[:, :, ids] = d - table.radius[ids]
        normal[:, :, ids] = g
        rho[:, :, ids] = np.where((t <= 0.0) | (t >= 1.0), d, np.inf)
    if len(table.poly):
        ids = table.poly
        rel = _shifted(points, disp, ids)  # (B, N, Pp, 2) in rest frames
        rel = np.broadcast_to(rel, (b, n, len(ids), 2))
        lower = np.linalg.norm(rel - table.center[ids], axis=-1) - table.bound[ids]
        if cutoff is None:
            sel = np.ones(lower.shape, dtype=bool)
        else:
            cut = np.asarray(cutoff, dtype=np.float64)
            cut = cut[..., None] if cut.ndim == 2 else cut
            sel = lower < cut
        sub = dist[:, :, ids]
        sub[...] = lower
        nsub = np.zeros((b, n, len(ids), 2))
        rsub = np.full((b, n, len(ids)), np.inf)
        bi, ni, qi = np.nonzero(sel)
        if len(bi):
            dd, gg, rr = _poly_query(rel[bi, ni, qi], table.poly_v[qi], table.poly_e[qi],
                                     table.poly_inv[qi], table.poly_n[qi], table.radius[ids][qi])
            sub[bi, ni, qi] = dd
            nsub[bi, ni, qi] = gg
            rsub[bi, ni, qi] = rr
        dist[:, :, ids] = sub
        normal[:, :, ids] = nsub
        rho[:, :, ids] = rsub
    return dist, normal, rho


# ----------------------------------------------------------------------------- rays


def ray_circles(o: np.ndarray, d: np.ndarray, c: np.ndarray, r: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """First hit s ≥ 0 of rays o + s d (…, 2), |d| = 1, on circles c (…, 2) of radius r; inf if none.

    A ray starting inside a circle hits at 0 (pymunk's convention).
    """
    m = o - c
    bq = np.sum(m * d, axis=-1)
    cq = np.sum(m * m, axis=-1) - r * r
    disc = bq * bq - cq
    s = -bq - np.sqrt(np.maximum(disc, 0.0))
    hit = valid & (disc >= 0.0) & (s >= 0.0)
    out = np.where(hit, s, np.inf)
    return np.where(valid & (cq <= 0.0), 0.0, out)


def _ray_segments(o: np.ndarray, d: np.ndarray, p0: np.ndarray, p1: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """First hit s ≥ 0 of rays o + s d on segments [p0, p1]; inf if none or parallel."""
    e = p1 - p0
    q = p0 - o
    den = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    ok = valid & (np.abs(den) > 1e-300)
    den = np.where(ok, den, 1.0)
    s = (q[..., 0] * e[..., 1] - q[..., 1] * e[..., 0]) / den
    u = (q[..., 0] * d[..., 1] - q[..., 1] * d[..., 0]) / den
    hit = ok & (s >= 0.0) & (u >= 0.0) & (u <= 1.0)
    return np.where(hit, s, np.inf)


@dataclass(frozen=True)
class _RayPrimitives:
    """Per part, the circles and segments whose union covers its boundary (padded, with masks)."""

    circ_c: np.ndarray  # (P, Qc, 2)
    circ_r: np.ndarray  # (P, Qc)
    circ_ok: np.ndarray  # (P, Qc)
    seg_a: np.ndarray  # (P, Qs, 2)
    seg_b: np.ndarray  # (P, Qs, 2)
    seg_ok: np.ndarray  # (P, Qs)


def ray_primitives(table: PartTable) -> _RayPrimitives:
    """Boundary primitives: a rounded shape is its core's edges pushed out by the radius plus a
    circle at each corner; a ray from outside meets the surface first on one of them."""
    circles: list[list[tuple[np.ndarray, float]]] = [[] for _ in range(table.num_parts)]
    segs: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(table.num_parts)]
    for q, p in enumerate(table.circ):
        circles[p].append((table.circ_c[q], float(table.radius[p])))
    for q, p in enumerate(table.cap):
        a, b, nrm, r = table.cap_a[q], table.cap_b[q], table.cap_n[q], float(table.radius[p])
        if r > 0:
            circles[p] += [(a, r), (b, r)]
            segs[p] += [(a + r * nrm, b + r * nrm), (a - r * nrm, b - r * nrm)]
        else:
            segs[p].append((a, b))
    for q, p in enumerate(table.poly):
        r = float(table.radius[p])
        for k in range(table.poly_v.shape[1]):
            if table.poly_inv[q, k] == 0:
                continue
            v0 = table.poly_v[q, k]
            v1 = v0 + table.poly_e[q, k]
            off = r * table.poly_n[q, k]
            segs[p].append((v0 + off, v1 + off))
            if r > 0:
                circles[p].append((v0, r))
    qc = max(1, max((len(c) for c in circles), default=0))
    qs = max(1, max((len(s) for s in segs), default=0))
    pnum = table.num_parts
    cc, cr, cok = np.zeros((pnum, qc, 2)), np.zeros((pnum, qc)), np.zeros((pnum, qc), dtype=bool)
    sa, sb, sok = np.zeros((pnum, qs, 2)), np.zeros((pnum, qs, 2)), np.zeros((pnum, qs), dtype=bool)
    for p in range(pnum):
        for k, (c, r) in enumerate(circles[p]):
            cc[p, k], cr[p, k], cok[p, k] = c, r, True
        for k, (a, b) in enumerate(segs[p]):
            sa[p, k], sb[p, k], sok[p, k] = a, b, True
    return _RayPrimitives(cc, cr, cok, sa, sb, sok)


def ray_cast(
    table: PartTable,
    prims: _RayPrimitives,
    origin: np.ndarray,
    direction: np.ndarray,
    max_range: float,
    disp: np.ndarray | None = None,
) -> np.ndarray:
    """Distance along each ray to the first part surface, ``inf`` beyond ``max_range``.

    Args:
        origin: (B, N, 2) ray origins (robot centres); direction: (B, N, K, 2) unit vectors.
        disp: (B, P, 2) part translations or ``None``.

    A ray whose origin lies inside a part reads 0, like pymunk. Only parts whose bounding
    circle comes within ``max_range`` of the origin are tested.
    """
    b, n, k = direction.shape[:3]
    out = np.full((b, n, k), np.inf)
    pnum = table.num_parts
    if pnum == 0:
        return out
    rel = origin[:, :, None, :] if disp is None else origin[:, :, None, :] - disp[:, None, :, :]
    rel = np.broadcast_to(rel, (b, n, pnum, 2))
    near = np.linalg.norm(rel - table.center, axis=-1) - table.bound < max_range
    bi, ni, pi = np.nonzero(near)
    if len(bi) == 0:
        return out
    o = rel[bi, ni, pi][:, None, None, :]  # (C, 1, 1, 2) origin in the part's rest frame
    dvec = direction[bi, ni][:, :, None, :]  # (C, K, 1, 2)
    sc = ray_circles(o, dvec, prims.circ_c[pi][:, None], prims.circ_r[pi][:, None], prims.circ_ok[pi][:, None])
    ss = _ray_segments(o, dvec, prims.seg_a[pi][:, None], prims.seg_b[pi][:, None], prims.seg_ok[pi][:, None])
    hit = np.minimum(sc.min(axis=-1), ss.min(axis=-1))  # (C, K)
    # np.nonzero is ordered by (b, n): reduce each robot's candidates in one pass
    key = bi * n + ni
    start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    best = np.minimum.reduceat(hit, start, axis=0)
    out[bi[start], ni[start]] = best
    return np.where(out <= max_range, out, np.inf)
