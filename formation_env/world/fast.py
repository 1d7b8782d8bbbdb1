"""Vectorised numpy geometry of the world's convex parts (the fast path).

Every obstacle is a union of convex *parts*, each a pymunk shape: a circle, a capsule
(pymunk ``Segment`` with a radius) or a rounded convex polygon (pymunk ``Poly`` with a
radius). :class:`PartTable` holds their rest-pose vertices and radii, read back from the
very pymunk shapes the world queries, and the functions here answer, for whole batches
at once, the questions pymunk answers one call at a time:

* :func:`part_distances` — signed distance from batches of points to every part's surface
  (pymunk ``point_query`` convention: negative inside), with a bounding-circle cutoff;
* :func:`pair_query` — the same for flat lists of (point, part) pairs, plus the unit
  gradient and the distance ρ to the centre of curvature of the nearest boundary point
  (∞ on a flat face);
* :func:`pair_toi` — time of impact of a circle swept along a segment against a part
  (pymunk ``Shape.segment_query`` with a radius), and :func:`ray_cast` built on it (lidar:
  ``segment_query_first`` with radius 0);

Moving parts are handled by a per-row, per-part translation ``disp`` (B, P, 2).
Tests check both against pymunk on thousands of random points.

With the compiled kernels on (:func:`formation_env._jit.enabled`), :func:`part_distances`,
:func:`pair_query`, :func:`pair_toi` and :func:`ray_cast` run the numba kernels of
:mod:`formation_env.world._kernels`; the numpy code here is their reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from formation_env import _jit
from formation_env.world import _kernels

__all__ = [
    "CAPSULE",
    "CIRCLE",
    "POLY",
    "PartTable",
    "pair_query",
    "pair_toi",
    "part_distances",
    "ray_cast",
]

CIRCLE, CAPSULE, POLY = 0, 1, 2
_TINY = 1e-12  # below this distance to the core the gradient is taken from the face normal


def _cx(v: np.ndarray) -> np.ndarray:
    """Plane vectors (..., 2) as complex numbers x + iy (...)."""
    return v[..., 0] + 1j * v[..., 1]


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
    * ``slot`` (P,): each part's row in its type's arrays.
    * ``boxes``: ``(bounds (4,), part ids (4,))`` of static arena walls — capsules of the
      left, right, bottom and top walls whose inner faces are the rectangle ``bounds``.
      From a point strictly inside it their distances are plain coordinate differences,
      and a ray leaves through the rectangle's side.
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
    slot: np.ndarray
    boxes: tuple[tuple[np.ndarray, np.ndarray], ...] = ()
    z: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        # complex copies (x + iy) of the point and vector tables, for the ray kernels
        for name in ("center", "circ_c", "cap_a", "cap_b", "cap_n", "poly_v", "poly_e", "poly_n"):
            self.z[name] = _cx(getattr(self, name))
        v, e, n = self.poly_v, self.poly_e, self.poly_n
        self.z["poly_pack"] = np.stack(
            [v[..., 0], v[..., 1], e[..., 0], e[..., 1], n[..., 0], n[..., 1], self.poly_inv],
            axis=1,
        )
        # circles and capsules share one distance kernel: a circle is a capsule of zero length;
        # arena walls (``boxes``) have their own, cheaper one
        boxed = {int(p) for _, ids in self.boxes for p in ids}
        ids = np.concatenate([self.circ, self.cap]).astype(np.intp)
        a = np.concatenate([self.z["circ_c"], self.z["cap_a"]])
        e = np.concatenate(
            [np.zeros(len(self.circ), dtype=complex), self.z["cap_b"] - self.z["cap_a"]]
        )
        keep = np.array([int(p) not in boxed for p in ids], dtype=bool)
        ids, a, e = ids[keep], a[keep], e[keep]
        self.z["round"] = ids
        self.z["round_a"] = a
        self.z["round_e"] = e
        self.z["round_inv"] = np.where(
            np.abs(e) > 0, 1.0 / np.where(np.abs(e) > 0, np.abs(e) ** 2, 1.0), 0.0
        )

    @property
    def num_parts(self) -> int:
        return int(self.kind.shape[0])

    @staticmethod
    def build(
        kinds: list[int],
        vertices: list[np.ndarray],
        radii: list[float],
        element: list[int],
        boxes: tuple[tuple[np.ndarray, np.ndarray], ...] = (),
    ) -> PartTable:
        """Tables from per-part kind, rest-pose vertices ((1|2|V), 2), radius and owning element.

        ``boxes`` lists arena walls (see the class docstring); each is checked against the
        capsules it names and dropped if they do not bound exactly that rectangle.
        """
        checked = []
        for bounds, ids in boxes:
            x0, y0, x1, y1 = (float(v) for v in bounds)
            # (axis of the face, its coordinate, side of the wall's axis) for left, right, bottom, top
            sides = ((0, x0, -1.0), (0, x1, 1.0), (1, y0, -1.0), (1, y1, 1.0))
            exact = len(ids) == 4
            for p, (ax, face, side) in zip(ids, sides) if exact else ():
                # on Python floats: a world is built per procedural row at every reset
                v, r = vertices[int(p)].tolist(), float(radii[int(p)])
                span = [q[1 - ax] for q in v]
                lo, hi = (y0, y1) if ax == 0 else (x0, x1)
                exact &= bool(
                    kinds[int(p)] == CAPSULE
                    and all(abs(q[ax] - side * r - face) <= 1e-12 for q in v)
                    and min(span) <= lo
                    and max(span) >= hi
                )
            if exact:
                checked.append((np.array([x0, y0, x1, y1]), np.asarray(ids, dtype=np.intp)))
        kind = np.asarray(kinds, dtype=np.int8).reshape(-1)
        radius = np.asarray(radii, dtype=np.float64).reshape(-1)
        center = np.zeros((len(kinds), 2))
        bound = np.zeros(len(kinds))
        counts = np.array([v.shape[0] for v in vertices], dtype=np.intp)
        # circles and segments on Python floats (a procedural layout builds a table per row at
        # every reset): numpy's mean and norm of one or two vertices, operation for operation —
        # the mean adds the vertices and divides by their count, the norm is √(x² + y²)
        cen, bnd = center.tolist(), bound.tolist()
        for p in np.flatnonzero((counts == 1) | (counts == 2)).tolist():
            q = vertices[p].tolist()
            r = float(radius[p])
            if len(q) == 1:
                cen[p] = q[0]
                bnd[p] = 0.0 + r
                continue
            (x0, y0), (x1, y1) = q
            mx, my = (x0 + x1) / 2.0, (y0 + y1) / 2.0
            cen[p] = [mx, my]
            ax, ay, bx, by = x0 - mx, y0 - my, x1 - mx, y1 - my
            bnd[p] = max(math.sqrt(ax * ax + ay * ay), math.sqrt(bx * bx + by * by)) + r
        center = np.array(cen, dtype=np.float64).reshape(-1, 2)
        bound = np.array(bnd, dtype=np.float64).reshape(-1)
        for c in np.unique(counts[(counts != 1) & (counts != 2)]):  # polygons with c vertices at once
            ids = np.flatnonzero(counts == c)
            v = np.stack([vertices[p] for p in ids])  # (m, c, 2)
            mid = v.mean(axis=1)
            center[ids] = mid
            bound[ids] = np.max(np.linalg.norm(v - mid[:, None, :], axis=2), axis=1) + radius[ids]
        circ = np.flatnonzero(kind == CIRCLE)
        cap = np.flatnonzero(kind == CAPSULE)
        poly = np.flatnonzero(kind == POLY)
        circ_c = np.array([vertices[p][0] for p in circ]).reshape(-1, 2)
        cap_a = np.array([vertices[p][0] for p in cap]).reshape(-1, 2)
        cap_b = np.array([vertices[p][1] for p in cap]).reshape(-1, 2)
        d = cap_b - cap_a
        cap_n = (
            _rperp(d / np.linalg.norm(d, axis=1, keepdims=True)) if len(cap) else np.zeros((0, 2))
        )
        vmax = max([vertices[p].shape[0] for p in poly], default=3)
        if not len(poly):  # the arrays the code below gives for no polygon
            empty = np.zeros((0, vmax, 2))
            poly_inv = np.zeros((0, vmax))
            return PartTable._of(
                kind, radius, element, center, bound, circ, circ_c, cap, cap_a, cap_b, cap_n, poly, empty,
                empty.copy(), poly_inv, empty.copy(), checked,
            )  # fmt: skip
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
        return PartTable._of(
            kind, radius, element, center, bound, circ, circ_c, cap, cap_a, cap_b, cap_n, poly, poly_v, poly_e,
            poly_inv, poly_n, checked,
        )  # fmt: skip

    @staticmethod
    def _of(kind, radius, element, center, bound, circ, circ_c, cap, cap_a, cap_b, cap_n, poly, poly_v, poly_e,
            poly_inv, poly_n, checked) -> PartTable:  # fmt: skip
        """The table of :meth:`build`'s arrays, with each part's row in its type's arrays."""
        slot = np.zeros(kind.shape[0], dtype=np.intp)
        for ids in (circ, cap, poly):
            slot[ids] = np.arange(len(ids))
        return PartTable(
            kind, radius, np.asarray(element, dtype=np.intp), center, bound, circ, circ_c, cap, cap_a, cap_b,
            cap_n, poly, poly_v, poly_e, poly_inv, poly_n, slot, tuple(checked),
        )  # fmt: skip


def _poly_query(x: np.ndarray, part_slot: np.ndarray, table: PartTable, normals: bool):
    """Distance (and normal, ρ) of points x (C, 2), rest frame, to rounded convex polygons (pymunk's algorithm)."""
    # one gather of the packed per-edge table: vx, vy, ex, ey, nx, ny, 1/|e|² (C, 7, V)
    vx, vy, ex, ey, nx, ny, inv = table.z["poly_pack"][part_slot].transpose(1, 0, 2)
    r = table.radius[table.poly[part_slot]]
    wx = x[:, 0, None] - vx  # (C, V)
    wy = x[:, 1, None] - vy
    t = np.clip((wx * ex + wy * ey) * inv, 0.0, 1.0)
    qx, qy = wx - t * ex, wy - t * ey
    d2 = qx * qx + qy * qy
    k = np.argmin(d2, axis=1)
    ar = np.arange(x.shape[0])
    dcore = np.sqrt(d2[ar, k])
    inside = np.all(wx * nx + wy * ny <= 0.0, axis=1)
    signed = np.where(inside, -dcore, dcore)
    if not normals:
        return signed - r, None, None
    small = dcore <= _TINY
    den = np.where(small, 1.0, signed)
    g = np.stack([qx[ar, k] / den, qy[ar, k] / den], axis=-1)
    g = np.where(small[:, None], np.stack([nx[ar, k], ny[ar, k]], axis=-1), g)
    tk = t[ar, k]
    vertex = (tk <= 0.0) | (tk >= 1.0)
    rho = np.where(inside | ~vertex, np.inf, dcore)
    return signed - r, g, rho


def part_distances(
    table: PartTable,
    points: np.ndarray,
    disp: np.ndarray | None = None,
    cutoff: np.ndarray | float | None = None,
) -> np.ndarray:
    """Signed distance (B, N, P) from ``points`` to every part's surface (negative inside).

    Args:
        table: the parts.
        points: (B, N, 2) query points (robot centres) [length].
        disp: (B, P, 2) translation of each part in each row, or ``None`` (all at rest).
        cutoff: (B, N) or scalar. Polygon parts whose bounding circle is at least
            ``cutoff`` away are not evaluated exactly; their distance is then a lower
            bound that is itself ``>= cutoff`` (so every distance below ``cutoff`` is exact).
            ``None`` evaluates everything.

    Normals and curvature radii, needed only for a few pairs, come from :func:`pair_query`.
    """
    if _jit.enabled():
        return _compiled_part_distances(table, points, disp, cutoff)
    return _part_distances(table, points, disp, cutoff, details=False)[0]


def _contiguous(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def _disp_arg(disp: np.ndarray | None) -> tuple[np.ndarray, bool]:
    """``disp`` as a kernel argument: (array, moving)."""
    if disp is None:
        return _kernels.NO_DISP, False
    return _contiguous(disp), True


def _compiled_part_distances(table, points, disp, cutoff) -> np.ndarray:
    points = _contiguous(points)
    b, n = points.shape[:2]
    if cutoff is None:
        cut = np.full((b, n), np.inf)
    else:
        cut = _contiguous(np.broadcast_to(np.asarray(cutoff, dtype=np.float64), (b, n)))
    d, moving = _disp_arg(disp)
    out = np.empty((b, n, table.num_parts))
    _jit.pick(_kernels.part_distances_kernel, b)(*_kernels.pack(table), points, d, moving, cut, out)
    return out


def _part_distances(
    table: PartTable,
    points: np.ndarray,
    disp: np.ndarray | None,
    cutoff: np.ndarray | float | None,
    details: bool,
):
    """:func:`part_distances`; with ``details`` also each evaluated polygon pair's normal and ρ:
    returns ``(dist, lookup (B, N, Pp) int (−1 if not evaluated), normal (C, 2), rho (C,))``."""
    b, n = points.shape[:2]
    dist = np.empty((b, n, table.num_parts))
    lookup = np.full((b, n, len(table.poly)), -1, dtype=np.intp) if details else None
    poly_normal, poly_rho = np.zeros((0, 2)), np.zeros(0)
    # complex coordinates halve the number of array operations on these (B, N, Q) blocks
    z = (points[..., 0] + 1j * points[..., 1])[..., None]  # (B, N, 1)
    dz = None if disp is None else disp[..., 0] + 1j * disp[..., 1]  # (B, P)

    def rest_frame(ids: np.ndarray) -> np.ndarray:
        """Points in the rest frames of parts ``ids``, (B, N, Q) complex."""
        return z if dz is None else z - dz[:, None, ids]

    ids = table.z["round"]
    if len(ids):
        e = table.z["round_e"]
        w = rest_frame(ids) - table.z["round_a"]
        t = np.clip((w.real * e.real + w.imag * e.imag) * table.z["round_inv"], 0.0, 1.0)
        dist[:, :, ids] = np.abs(w - t * e) - table.radius[ids]
    for (x0, y0, x1, y1), ids in table.boxes:
        x, y = points[..., 0], points[..., 1]
        dist[:, :, ids[0]] = x - x0
        dist[:, :, ids[1]] = x1 - x
        dist[:, :, ids[2]] = y - y0
        dist[:, :, ids[3]] = y1 - y
        bo, no = np.nonzero(~((x > x0) & (x < x1) & (y > y0) & (y < y1)))
        if len(bo):  # outside the rectangle: the walls' own capsule distances
            pb, pn, pp = np.repeat(bo, 4), np.repeat(no, 4), np.tile(ids, len(bo))
            dist[pb, pn, pp] = pair_query(table, pp, points[pb, pn])[0]
    if len(table.poly):
        ids = table.poly
        rel = np.broadcast_to(rest_frame(ids), (b, n, len(ids)))
        sub = np.abs(rel - table.z["center"][ids]) - table.bound[ids]  # lower bound
        if cutoff is None:
            bi, ni, qi = (a.reshape(-1) for a in np.indices(sub.shape))
        else:
            cut = np.asarray(cutoff, dtype=np.float64)
            bi, ni, qi = np.nonzero(sub < (cut[..., None] if cut.ndim == 2 else cut))
        if len(bi):
            zr = rel[bi, ni, qi]
            dd, poly_normal, poly_rho = _poly_query(
                np.stack([zr.real, zr.imag], axis=-1), qi, table, details
            )
            sub[bi, ni, qi] = dd
            if details:
                lookup[bi, ni, qi] = np.arange(len(bi))
        dist[:, :, ids] = sub
    return dist, lookup, poly_normal, poly_rho


def pair_query(table: PartTable, part: np.ndarray, x: np.ndarray, normals: bool = False):
    """Flat lists of (point, part) pairs: points ``x`` (M, 2), in the rest frame, parts ``part`` (M,).

    Returns ``dist`` (M,) signed distance to the part's surface and, with ``normals``,
    ``normal`` (M, 2) its unit gradient and ``rho`` (M,) the distance to the centre of
    curvature of the nearest boundary point — circle: |x − centre|; a polygon's or
    capsule's corner: |x − corner| (= distance + rounding radius); a flat face, or inside a
    polygon's core: ``inf`` (else ``None`` for both).
    """
    m = part.shape[0]
    if _jit.enabled():
        dist, normal, rho = np.empty(m), np.empty((m, 2)), np.empty(m)
        _jit.pick(_kernels.pairs_kernel, m)(
            *_kernels.pack(table), np.ascontiguousarray(part, dtype=np.intp), _contiguous(x),
            dist, normal, rho,
        )  # fmt: skip
        return (dist, normal, rho) if normals else (dist, None, None)
    dist = np.empty(m)
    normal = np.zeros((m, 2)) if normals else None
    rho = np.full(m, np.inf) if normals else None
    kind = table.kind[part]
    slot = table.slot[part]
    for k in (CIRCLE, CAPSULE, POLY):
        sel = np.flatnonzero(kind == k)
        if len(sel) == 0:
            continue
        q, xs = slot[sel], x[sel]
        if k == POLY:
            d, g, r = _poly_query(xs, q, table, normals)
        else:
            if k == CIRCLE:
                diff = xs - table.circ_c[q]
                corner = np.ones(len(sel), dtype=bool)
                face = np.tile([0.0, 1.0], (len(sel), 1))  # pymunk's choice at the centre
            else:
                a, e = table.cap_a[q], table.cap_b[q] - table.cap_a[q]
                w = xs - a
                t = np.clip(np.sum(w * e, axis=-1) / np.sum(e * e, axis=-1), 0.0, 1.0)
                diff = w - t[:, None] * e
                corner = (t <= 0.0) | (t >= 1.0)
                face = table.cap_n[q]
            dc = np.sqrt(np.sum(diff * diff, axis=-1))
            d = dc - table.radius[part[sel]]
            if normals:
                small = dc <= _TINY
                g = np.where(small[:, None], face, diff / np.where(small, 1.0, dc)[:, None])
                r = np.where(corner, dc, np.inf)
        dist[sel] = d
        if normals:
            normal[sel] = g
            rho[sel] = r
    return dist, normal, rho


# ----------------------------------------------------------------------------- sweeps and rays
# Complex numbers x + iy stand for plane vectors here: fewer, larger array operations.


def _ray_circles(
    o: np.ndarray,
    d: np.ndarray,
    c: np.ndarray,
    r: np.ndarray | float,
    valid: np.ndarray | bool = True,
) -> np.ndarray:
    """First s ≥ 0 with |o + s d − c| = r (complex o, d, c; any |d|), reached from outside; inf if none."""
    m = o - c
    a2 = d.real * d.real + d.imag * d.imag
    bq = m.real * d.real + m.imag * d.imag
    cq = m.real * m.real + m.imag * m.imag - r * r
    disc = bq * bq - a2 * cq
    ok = valid & (disc >= 0.0) & (a2 > 0.0)
    s = (-bq - np.sqrt(np.where(ok, disc, 0.0))) / np.where(ok, a2, 1.0)
    return np.where(ok & (s >= 0.0), s, np.inf)


def _ray_segments(
    o: np.ndarray, d: np.ndarray, p0: np.ndarray, e: np.ndarray, valid: np.ndarray | bool = True
) -> np.ndarray:
    """First s ≥ 0 with o + s d on the segment p0 + u e, u ∈ [0, 1] (complex); inf if none or parallel."""
    q = p0 - o
    den = d.real * e.imag - d.imag * e.real
    ok = valid & (den != 0.0)
    den = np.where(ok, den, 1.0)
    s = (q.real * e.imag - q.imag * e.real) / den
    u = (q.real * d.imag - q.imag * d.real) / den
    return np.where(ok & (s >= 0.0) & (u >= 0.0) & (u <= 1.0), s, np.inf)


def _first_contact(
    table: PartTable, part: np.ndarray, o: np.ndarray, d: np.ndarray, grow: np.ndarray
) -> np.ndarray:
    """First s ≥ 0 at which o + s d (complex, (M,)) meets part ``part`` grown by ``grow`` (M,), from outside.

    The grown part is the core's edges pushed out by ``grow`` plus a circle of radius
    ``grow`` at each corner; a path from outside meets its surface first on one of them.
    """
    out = np.full(part.shape[0], np.inf)
    kind = table.kind[part]
    slot = table.slot[part]
    sel = np.flatnonzero(kind == CIRCLE)
    if len(sel):
        out[sel] = _ray_circles(o[sel], d[sel], table.z["circ_c"][slot[sel]], grow[sel])
    sel = np.flatnonzero(kind == CAPSULE)
    if len(sel):
        q, g = slot[sel], grow[sel]
        a, b = table.z["cap_a"][q], table.z["cap_b"][q]
        e, off = b - a, g * table.z["cap_n"][q]
        oo, dd = o[sel], d[sel]
        s = np.minimum(_ray_segments(oo, dd, a + off, e), _ray_segments(oo, dd, a - off, e))
        rounded = g > 0
        s = np.minimum(
            s, np.minimum(_ray_circles(oo, dd, a, g, rounded), _ray_circles(oo, dd, b, g, rounded))
        )
        out[sel] = s
    sel = np.flatnonzero(kind == POLY)
    if len(sel):
        q, g = slot[sel], grow[sel]
        v, e, ok = table.z["poly_v"][q], table.z["poly_e"][q], table.poly_inv[q] > 0
        oo, dd = o[sel, None], d[sel, None]
        s = _ray_segments(oo, dd, v + g[:, None] * table.z["poly_n"][q], e, ok).min(axis=1)
        r = np.flatnonzero(g > 0)  # only rounded corners need their circles
        if len(r):
            s[r] = np.minimum(s[r], _ray_circles(oo[r], dd[r], v[r], g[r, None], ok[r]).min(axis=1))
        out[sel] = s
    return out


def pair_toi(
    table: PartTable,
    part: np.ndarray,
    origin: np.ndarray,
    direction: np.ndarray,
    inflate: np.ndarray | float,
) -> np.ndarray:
    """Time of impact of circles swept against parts, in the parts' rest frames.

    A circle of radius ``inflate`` (M,) moves from ``origin`` (M, 2) to ``origin +
    direction`` (M, 2); the result (M,) is the first fraction s ∈ [0, 1] at which it touches
    part ``part`` (M,), ``inf`` if it never does, and 0 if it touches already at the start
    (pymunk's ``Shape.segment_query`` conventions; ``inflate`` = 0 is a ray cast).
    """
    inflate = np.broadcast_to(np.asarray(inflate, dtype=np.float64), part.shape)
    if _jit.enabled():
        out = np.empty(part.shape[0])
        _jit.pick(_kernels.pair_toi_kernel, part.shape[0])(
            *_kernels.pack(table), np.ascontiguousarray(part, dtype=np.intp), _contiguous(origin),
            _contiguous(direction), _contiguous(inflate), out,
        )  # fmt: skip
        return out
    s = _first_contact(table, part, _cx(origin), _cx(direction), table.radius[part] + inflate)
    inside = pair_query(table, part, origin)[0] <= inflate
    s = np.where(inside, 0.0, s)
    return np.where(s <= 1.0, s, np.inf)


def ray_cast(
    table: PartTable,
    origin: np.ndarray,
    angle0: np.ndarray,
    step: float,
    num_rays: int,
    max_range: float,
    disp: np.ndarray | None = None,
) -> np.ndarray:
    """Fraction of ``max_range`` at which each ray first meets a part surface; 1 if none.

    Args:
        origin: (B, N, 2) ray origins (robot centres).
        angle0: (B, N) direction [rad] of ray 0; ray k points at ``angle0 + k * step``.
        num_rays: K; max_range: ray length [length].
        disp: (B, P, 2) part translations or ``None``.

    Returns (B, N, K). A ray whose origin lies inside (or on) a part reads 0, like pymunk.
    Only the rays that point into a part's bounding circle (an angular window per robot
    and part) are cast exactly.
    """
    b, n, k = origin.shape[0], origin.shape[1], int(num_rays)
    out = np.ones((b, n, k))
    if table.num_parts == 0:
        return out
    if _jit.enabled():
        d, moving = _disp_arg(disp)
        _jit.pick(_kernels.rays_kernel, b)(
            *_kernels.pack(table), _contiguous(origin), _contiguous(angle0), float(step),
            float(max_range), d, moving, out,
        )  # fmt: skip
        return out
    # ray directions by the angle-addition formulas: trigonometry on (B, N) and (K,) only
    c0, s0 = np.cos(angle0)[..., None], np.sin(angle0)[..., None]
    ck, sk = np.cos(step * np.arange(k)), np.sin(step * np.arange(k))
    dx, dy = c0 * ck - s0 * sk, s0 * ck + c0 * sk  # (B, N, K)
    oz = _cx(origin)  # (B, N)
    rel = oz[:, :, None] if disp is None else oz[:, :, None] - _cx(disp)[:, None, :]
    rel = np.broadcast_to(rel, (b, n, table.num_parts))
    to_c = table.z["center"] - rel  # (B, N, P)
    dist2 = to_c.real * to_c.real + to_c.imag * to_c.imag
    near = dist2 < (max_range + table.bound) ** 2
    with np.errstate(divide="ignore"):
        for bounds, ids in table.boxes:  # from inside an arena a ray leaves through its side
            x0, y0, x1, y1 = bounds
            ox, oy = origin[..., 0, None], origin[..., 1, None]
            inside = (ox > x0) & (ox < x1) & (oy > y0) & (oy < y1)  # (B, N, 1)
            # distance to the wall ahead on each axis (inf along an axis the ray does not move on)
            tx = np.where(dx >= 0, x1 - ox, ox - x0) / np.abs(dx)
            ty = np.where(dy >= 0, y1 - oy, oy - y0) / np.abs(dy)
            out = np.where(inside, np.minimum(out, np.minimum(tx, ty) * (1.0 / max_range)), out)
            near[..., ids] &= ~inside
    bi, ni, pi = np.nonzero(near)
    if len(bi) == 0:
        return out
    o_rel = rel[bi, ni, pi]  # (C,)
    dist = np.sqrt(dist2[bi, ni, pi])
    enclosed = dist <= table.bound[pi]
    # a robot inside (or touching) a part sees nothing but it
    inside = np.zeros(len(bi), dtype=bool)
    ei = np.flatnonzero(enclosed)
    inside[ei] = (
        pair_query(table, pi[ei], np.stack([o_rel[ei].real, o_rel[ei].imag], axis=-1))[0] <= 0.0
    )
    out[bi[inside], ni[inside]] = 0.0
    keep = ~inside
    bi, ni, pi, o_rel, dist, enclosed = (
        bi[keep],
        ni[keep],
        pi[keep],
        o_rel[keep],
        dist[keep],
        enclosed[keep],
    )
    # the rays that point into the bounding circle: an angular window around its direction
    tc = to_c[bi, ni, pi]
    half = np.where(
        enclosed, np.pi, np.arcsin(np.minimum(table.bound[pi] / np.maximum(dist, 1e-300), 1.0))
    )
    rel_ang = np.mod(np.angle(tc) - angle0[bi, ni], 2 * np.pi)  # in [0, 2π)
    pieces = []
    for shift in (-2 * np.pi, 0.0, 2 * np.pi):
        lo = np.ceil((rel_ang + shift - half) / step - 1e-9)
        hi = np.floor((rel_ang + shift + half) / step + 1e-9)
        lo, hi = np.maximum(lo, 0), np.minimum(hi, k - 1)
        if shift != 0.0:  # a window enclosing the origin is cast once, on all rays
            hi = np.where(enclosed, lo - 1, hi)
        else:
            lo, hi = np.where(enclosed, 0, lo), np.where(enclosed, k - 1, hi)
        pieces.append((lo.astype(np.intp), np.maximum(hi - lo + 1, 0).astype(np.intp)))
    lo = np.concatenate([p[0] for p in pieces])
    cnt = np.concatenate([p[1] for p in pieces])
    pair = np.tile(np.arange(len(bi)), 3)
    total = int(cnt.sum())
    if total == 0:
        return out
    pair = np.repeat(pair, cnt)
    start = np.repeat(np.cumsum(cnt) - cnt, cnt)
    ray = np.repeat(lo, cnt) + (np.arange(total) - start)
    cb, cn, cp = bi[pair], ni[pair], pi[pair]
    dvec = max_range * (dx[cb, cn, ray] + 1j * dy[cb, cn, ray])
    s = _first_contact(table, cp, o_rel[pair], dvec, table.radius[cp])
    np.minimum.at(out.reshape(-1), (cb * n + cn) * k + ray, np.where(s <= 1.0, s, np.inf))
    return out
