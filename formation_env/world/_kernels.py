"""numba kernels of the world's fast geometry (see :mod:`formation_env._jit`).

The numpy code of :mod:`formation_env.world.fast` and :mod:`formation_env.world.world` is
the reference; these kernels compute the same quantities one batch row per outer loop
iteration (so a batch of k rows equals k runs of one, bit for bit, and the serial and
parallel builds agree bit for bit), and the tests in ``tests/world/test_world_jit.py``
compare the two on random points for every shape kind.

The building block is :func:`_query`, one (point, part) pair with the semantics of
:func:`formation_env.world.fast.pair_query` (signed distance, unit gradient with the
``_TINY`` / face-normal fallbacks, ρ), and :func:`_first_contact`, one swept circle or ray
against one part (:func:`formation_env.world.fast._first_contact`). On them sit whole
queries: part distances with the polygons' bounding-circle cutoff, the world's distance
field (:meth:`World.geometry`) with the compaction into the first K slots, clearances,
robot contacts, the swept collision of :meth:`World.resolve` and the lidar ray cast.

The part tables are packed once per :class:`~formation_env.world.fast.PartTable` by
:func:`pack` (cached in ``table.z``):

* ``pint`` (P, 4) int64: kind, vertex count (polygons), arena-wall side (0 left, 1 right,
  2 bottom, 3 top; −1 for other parts), arena index (−1);
* ``pflt`` (P, 8): rounding radius, bounding-circle centre x, y and radius, arena bounds
  x0, y0, x1, y1 (arena walls only);
* ``geo`` (P, V, 7): circles: row 0 = centre; capsules: row 0 = (ax, ay, ex, ey, nx, ny)
  with e = b − a and n the unit normal, row 1 = (bx, by); polygons: per vertex k
  (vx, vy, ex, ey, nx, ny, 1/|e|²) as in ``PartTable.poly_pack``.
"""

from __future__ import annotations

import math

import numpy as np

from formation_env._jit import kernel, prange

try:
    import numba as _nb
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _nb = None


def inline(fn):
    """Compile a per-pair helper *inlined* into the kernels that call it.

    Unlike :func:`formation_env._jit.inline` (``inline="never"``), these helpers take the
    part tables as array arguments: a real call would increment and decrement the arrays'
    reference counts (atomic operations on shared cache lines) for every (point, part) pair,
    which costs more than the geometry itself and stops the parallel build from scaling.
    """
    if _nb is None:  # pragma: no cover
        return fn
    return _nb.njit(cache=True, nogil=True, inline="always")(fn)


CIRCLE, CAPSULE, POLY = 0, 1, 2  # = formation_env.world.fast.CIRCLE, ... (checked by the tests)
TINY = 1e-12  # = formation_env.world.fast._TINY
INF = np.inf

NO_DISP = np.zeros((1, 1, 2))  # stands for ``disp=None`` (with ``moving=False``)


def pack(table):
    """The kernel tables ``(pint, pflt, geo)`` of a :class:`PartTable` (cached in ``table.z``)."""
    got = table.z.get("kernel")
    if got is not None:
        return got
    p = table.num_parts
    v = max(2, table.poly_v.shape[1] if len(table.poly) else 2)
    pint = np.full((p, 4), -1, dtype=np.int64)
    pflt = np.zeros((p, 8))
    geo = np.zeros((p, v, 7))
    pint[:, 0] = table.kind
    pint[:, 1] = 0
    pflt[:, 0] = table.radius
    pflt[:, 1:3] = table.center
    pflt[:, 3] = table.bound
    geo[table.circ, 0, :2] = table.circ_c
    pint[table.circ, 1] = 1
    geo[table.cap, 0, :2] = table.cap_a
    geo[table.cap, 0, 2:4] = table.cap_b - table.cap_a
    geo[table.cap, 0, 4:6] = table.cap_n
    geo[table.cap, 1, :2] = table.cap_b
    pint[table.cap, 1] = 2
    for q, part in enumerate(table.poly):
        real = np.flatnonzero(table.poly_inv[q] > 0)
        count = int(real[-1]) + 1 if len(real) else 1
        pint[part, 1] = count
        geo[part, :count] = table.z["poly_pack"][q][:, :count].T
    for k, (bounds, ids) in enumerate(table.boxes):
        for side, part in enumerate(ids):
            pint[part, 2] = side
            pint[part, 3] = k
            pflt[part, 4:8] = bounds
    got = (pint, pflt, geo)
    table.z["kernel"] = got
    return got


# ----------------------------------------------------------------------------- one pair


@inline
def _query(pint, pflt, geo, p, x, y):
    """(distance, gx, gy, ρ) of the rest-frame point (x, y) to part p: ``pair_query``."""
    k = pint[p, 0]
    r = pflt[p, 0]
    if k == POLY:
        best = INF
        kb = 0
        tb = 0.0
        qxb = 0.0
        qyb = 0.0
        inside = True
        for j in range(pint[p, 1]):
            wx = x - geo[p, j, 0]
            wy = y - geo[p, j, 1]
            ex = geo[p, j, 2]
            ey = geo[p, j, 3]
            t = min(max((wx * ex + wy * ey) * geo[p, j, 6], 0.0), 1.0)
            qx = wx - t * ex
            qy = wy - t * ey
            d2 = qx * qx + qy * qy
            if d2 < best:
                best = d2
                kb = j
                tb = t
                qxb = qx
                qyb = qy
            if not (wx * geo[p, j, 4] + wy * geo[p, j, 5] <= 0.0):
                inside = False
        dcore = np.sqrt(best)
        signed = -dcore if inside else dcore
        if dcore <= TINY:
            gx = geo[p, kb, 4]
            gy = geo[p, kb, 5]
        else:
            gx = qxb / signed
            gy = qyb / signed
        rho = INF if (inside or not (tb <= 0.0 or tb >= 1.0)) else dcore
        return signed - r, gx, gy, rho
    if k == CIRCLE:
        dx = x - geo[p, 0, 0]
        dy = y - geo[p, 0, 1]
        fx = 0.0
        fy = 1.0  # pymunk's choice at the centre
        corner = True
    else:
        ex = geo[p, 0, 2]
        ey = geo[p, 0, 3]
        wx = x - geo[p, 0, 0]
        wy = y - geo[p, 0, 1]
        ee = ex * ex + ey * ey
        t = min(max((wx * ex + wy * ey) / ee, 0.0), 1.0) if ee > 0.0 else 0.0
        dx = wx - t * ex
        dy = wy - t * ey
        fx = geo[p, 0, 4]
        fy = geo[p, 0, 5]
        corner = t <= 0.0 or t >= 1.0
    dc = np.sqrt(dx * dx + dy * dy)
    if dc <= TINY:
        gx = fx
        gy = fy
    else:
        gx = dx / dc
        gy = dy / dc
    return dc - r, gx, gy, (dc if corner else INF)


@inline
def _in_box(pflt, p, x, y):
    """Whether (x, y) is strictly inside the arena box that part p (a wall) bounds."""
    return pflt[p, 4] < x < pflt[p, 6] and pflt[p, 5] < y < pflt[p, 7]


@inline
def _distance(pint, pflt, geo, p, x, y, cut):
    """``part_distances``' value for part p at the rest-frame point (x, y) (arena walls are
    static: there it is the world point): the arena box shortcut from inside the box, and
    for polygons the bounding-circle lower bound when that is ≥ ``cut``."""
    side = pint[p, 2]
    if side >= 0 and _in_box(pflt, p, x, y):
        if side == 0:
            return x - pflt[p, 4]
        if side == 1:
            return pflt[p, 6] - x
        if side == 2:
            return y - pflt[p, 5]
        return pflt[p, 7] - y
    if pint[p, 0] == POLY:
        lower = math.hypot(x - pflt[p, 1], y - pflt[p, 2]) - pflt[p, 3]
        if not (lower < cut):
            return lower
    return _query(pint, pflt, geo, p, x, y)[0]


@inline
def _ray_circle(ox, oy, dx, dy, cx, cy, r):
    """First s ≥ 0 with |o + s d − c| = r, reached from outside; inf if none (``_ray_circles``)."""
    mx = ox - cx
    my = oy - cy
    a2 = dx * dx + dy * dy
    bq = mx * dx + my * dy
    cq = mx * mx + my * my - r * r
    disc = bq * bq - a2 * cq
    if disc >= 0.0 and a2 > 0.0:
        s = (-bq - np.sqrt(disc)) / a2
        if s >= 0.0:
            return s
    return INF


@inline
def _ray_segment(ox, oy, dx, dy, px, py, ex, ey):
    """First s ≥ 0 with o + s d on p + u e, u ∈ [0, 1]; inf if none or parallel (``_ray_segments``)."""
    qx = px - ox
    qy = py - oy
    den = dx * ey - dy * ex
    if den != 0.0:
        s = (qx * ey - qy * ex) / den
        u = (qx * dy - qy * dx) / den
        if s >= 0.0 and u >= 0.0 and u <= 1.0:
            return s
    return INF


@inline
def _first_contact(pint, geo, p, ox, oy, dx, dy, g):
    """First s ≥ 0 at which o + s d meets part p grown by g, from outside (``_first_contact``)."""
    k = pint[p, 0]
    if k == CIRCLE:
        return _ray_circle(ox, oy, dx, dy, geo[p, 0, 0], geo[p, 0, 1], g)
    if k == CAPSULE:
        ax = geo[p, 0, 0]
        ay = geo[p, 0, 1]
        ex = geo[p, 0, 2]
        ey = geo[p, 0, 3]
        offx = g * geo[p, 0, 4]
        offy = g * geo[p, 0, 5]
        s = min(
            _ray_segment(ox, oy, dx, dy, ax + offx, ay + offy, ex, ey),
            _ray_segment(ox, oy, dx, dy, ax - offx, ay - offy, ex, ey),
        )
        if g > 0.0:
            s = min(
                s,
                min(
                    _ray_circle(ox, oy, dx, dy, ax, ay, g),
                    _ray_circle(ox, oy, dx, dy, geo[p, 1, 0], geo[p, 1, 1], g),
                ),
            )
        return s
    s = INF
    for j in range(pint[p, 1]):
        s = min(
            s,
            _ray_segment(
                ox, oy, dx, dy,
                geo[p, j, 0] + g * geo[p, j, 4], geo[p, j, 1] + g * geo[p, j, 5],
                geo[p, j, 2], geo[p, j, 3],
            ),
        )  # fmt: skip
    if g > 0.0:
        for j in range(pint[p, 1]):
            s = min(s, _ray_circle(ox, oy, dx, dy, geo[p, j, 0], geo[p, j, 1], g))
    return s


@inline
def _toi(pint, pflt, geo, p, ox, oy, dx, dy, inflate):
    """``pair_toi`` of one pair (rest frame): first fraction in [0, 1] of contact, 0 if touching, inf."""
    if _query(pint, pflt, geo, p, ox, oy)[0] <= inflate:
        return 0.0
    s = _first_contact(pint, geo, p, ox, oy, dx, dy, pflt[p, 0] + inflate)
    return s if s <= 1.0 else INF


# ----------------------------------------------------------------------------- flat pair lists


def _pairs(pint, pflt, geo, part, x, dist, normal, rho):
    for m in prange(part.shape[0]):
        d, gx, gy, r = _query(pint, pflt, geo, part[m], x[m, 0], x[m, 1])
        dist[m] = d
        normal[m, 0] = gx
        normal[m, 1] = gy
        rho[m] = r


pairs_kernel = kernel(_pairs)


def _pair_toi(pint, pflt, geo, part, origin, direction, inflate, out):
    for m in prange(part.shape[0]):
        out[m] = _toi(
            pint, pflt, geo, part[m], origin[m, 0], origin[m, 1],
            direction[m, 0], direction[m, 1], inflate[m],
        )  # fmt: skip


pair_toi_kernel = kernel(_pair_toi)


# ----------------------------------------------------------------------------- batched queries


def _part_distances(pint, pflt, geo, points, disp, moving, cut, out):
    """``part_distances``: out (B, N, P); ``cut`` (B, N) (inf: no cutoff)."""
    nb, n, npart = points.shape[0], points.shape[1], pint.shape[0]
    for b in prange(nb):
        for i in range(n):
            px = points[b, i, 0]
            py = points[b, i, 1]
            c = cut[b, i]
            for p in range(npart):
                x = px
                y = py
                if moving:
                    x = px - disp[b, p, 0]
                    y = py - disp[b, p, 1]
                out[b, i, p] = _distance(pint, pflt, geo, p, x, y, c)


part_distances_kernel = kernel(_part_distances)


def _clearance(pint, pflt, geo, points, disp, moving, radius, out):
    """``World.clearance``: smallest surface distance − radius (B, N); polygons whose
    bounding circle lies clearly beyond the best distance so far are skipped."""
    nb, n, npart = points.shape[0], points.shape[1], pint.shape[0]
    for b in prange(nb):
        for i in range(n):
            best = INF
            for p in range(npart):
                x = points[b, i, 0]
                y = points[b, i, 1]
                if moving:
                    x = x - disp[b, p, 0]
                    y = y - disp[b, p, 1]
                if pint[p, 0] == POLY and pint[p, 2] < 0:
                    lower = math.hypot(x - pflt[p, 1], y - pflt[p, 2]) - pflt[p, 3]
                    if lower - 1e-9 * (1.0 + abs(lower)) > best:
                        continue
                d = _distance(pint, pflt, geo, p, x, y, INF)
                if d < best:
                    best = d
            out[b, i] = best - radius[i]


clearance_kernel = kernel(_clearance)


def _contacts(pos, radius, out):
    """``World.robot_contacts`` (fast): how many other robot circles each robot's overlaps."""
    nb, n = pos.shape[0], pos.shape[1]
    for b in prange(nb):
        for i in range(n):
            c = 0
            for j in range(n):
                if j == i:
                    continue
                dx = pos[b, i, 0] - pos[b, j, 0]
                dy = pos[b, i, 1] - pos[b, j, 1]
                if np.sqrt(dx * dx + dy * dy) < radius[i] + radius[j]:
                    c += 1
            out[b, i] = c


contacts_kernel = kernel(_contacts)


@inline
def _geometry_point(pint, pflt, geo, eparts, pos, disp, moving, b, i, ri, influence, sd, sg, sr, se):
    """The distance field's entries of robot i of row b (``World.geometry``): for every element
    within ``influence`` of its surface, in element order, the nearest part's distance, normal,
    ρ and the element into slots 0, 1, … of ``sd``, ``sg``, ``sr``, ``se`` [b, i]; returns the count."""
    ne, mp = eparts.shape[0], eparts.shape[1]
    px = pos[b, i, 0]
    py = pos[b, i, 1]
    cut = influence + ri
    c = 0
    for e in range(ne):
        best = INF
        pb = -1
        for j in range(mp):
            p = eparts[e, j]
            if p < 0:
                break
            x = px
            y = py
            if moving:
                x = px - disp[b, p, 0]
                y = py - disp[b, p, 1]
            d = _distance(pint, pflt, geo, p, x, y, cut)
            if pb < 0 or d < best:
                best = d
                pb = p
        if pb >= 0 and best - ri < influence:
            x = px
            y = py
            if moving:
                x = px - disp[b, pb, 0]
                y = py - disp[b, pb, 1]
            _, gx, gy, rho = _query(pint, pflt, geo, pb, x, y)
            sd[b, i, c] = best
            sg[b, i, c, 0] = gx
            sg[b, i, c, 1] = gy
            sr[b, i, c] = rho
            se[b, i, c] = e
            c += 1
    return c


def _geometry(pint, pflt, geo, eparts, pos, disp, moving, radius, influence):
    """``World.geometry`` (fast) end to end: returns distance, normal, ρ, mask (B, N, K[, 2]) and
    the element of each entry (B, N, K) (−1 on padding)."""
    nb, n, ne = pos.shape[0], pos.shape[1], eparts.shape[0]
    sd = np.empty((nb, n, ne))
    sg = np.empty((nb, n, ne, 2))
    sr = np.empty((nb, n, ne))
    se = np.empty((nb, n, ne), dtype=np.int64)
    count = np.zeros((nb, n), dtype=np.int64)
    for b in prange(nb):
        for i in range(n):
            count[b, i] = _geometry_point(
                pint, pflt, geo, eparts, pos, disp, moving, b, i, radius[i], influence, sd, sg, sr, se
            )
    k = 0
    for b in range(nb):
        for i in range(n):
            if count[b, i] > k:
                k = count[b, i]
    dist = np.full((nb, n, k), INF)
    normal = np.zeros((nb, n, k, 2))
    rho_out = np.full((nb, n, k), INF)
    mask = np.zeros((nb, n, k), dtype=np.bool_)
    elem = np.full((nb, n, k), -1, dtype=np.int64)
    for b in prange(nb):
        for i in range(n):
            for s in range(count[b, i]):
                dist[b, i, s] = sd[b, i, s]
                normal[b, i, s, 0] = sg[b, i, s, 0]
                normal[b, i, s, 1] = sg[b, i, s, 1]
                rho_out[b, i, s] = sr[b, i, s]
                mask[b, i, s] = True
                elem[b, i, s] = se[b, i, s]
    return dist, normal, rho_out, mask, elem


geometry_kernel = kernel(_geometry)


# ----------------------------------------------------------------------------- sweeps (resolve)


@inline
def _row_paths(b, i, start, end, disp0, disp1, moving, pmov, length):
    """Relative path lengths of robot i to every part into ``length[b, i]`` (``_path_lengths``)
    and their upper bound (``_max_path``)."""
    dx = end[b, i, 0] - start[b, i, 0]
    dy = end[b, i, 1] - start[b, i, 1]
    own = np.sqrt(dx * dx + dy * dy)
    big = 0.0
    for p in range(length.shape[2]):
        length[b, i, p] = own
        if moving:
            ddx = disp1[b, p, 0] - disp0[b, p, 0]
            ddy = disp1[b, p, 1] - disp0[b, p, 1]
            sq = ddx * ddx + ddy * ddy
            if p == 0 or sq > big:
                big = sq
            if pmov[p]:
                rx = dx - ddx
                ry = dy - ddy
                length[b, i, p] = np.sqrt(rx * rx + ry * ry)
    return own + np.sqrt(big) if moving else own


@inline
def _row_start(pint, pflt, geo, b, i, start, disp0, moving, ri, cut, c_start):
    """Start clearances of robot i to every part into ``c_start[b, i]`` (cutoff ``cut``)."""
    for p in range(pint.shape[0]):
        x = start[b, i, 0]
        y = start[b, i, 1]
        if moving:
            x = x - disp0[b, p, 0]
            y = y - disp0[b, p, 1]
        c_start[b, i, p] = _distance(pint, pflt, geo, p, x, y, cut) - ri


@inline
def _row_sweep(
    pint, pflt, geo, b, i, start, end, disp0, disp1, moving, ri, radius, c_start, length
):
    """The fast narrow phase of ``World._sweep`` for robot i of row b: (alpha, part)."""
    margin = radius - ri
    alpha = 1.0
    part = -1
    for p in range(pint.shape[0]):
        lp = length[b, i, p]
        cs = c_start[b, i, p]
        if not (lp > 0.0 and cs - lp <= margin + 1e-12):
            continue
        ex = end[b, i, 0]
        ey = end[b, i, 1]
        if moving:
            ex = ex - disp1[b, p, 0]
            ey = ey - disp1[b, p, 1]
        c_end = _query(pint, pflt, geo, p, ex, ey)[0] - ri
        if not (0.5 * (cs + c_end - lp) <= margin + 1e-12):
            continue
        ox = start[b, i, 0]
        oy = start[b, i, 1]
        rx = end[b, i, 0]
        ry = end[b, i, 1]
        if moving:
            rx = rx - (disp1[b, p, 0] - disp0[b, p, 0])
            ry = ry - (disp1[b, p, 1] - disp0[b, p, 1])
        dx = rx - ox
        dy = ry - oy
        if moving:
            ox = ox - disp0[b, p, 0]
            oy = oy - disp0[b, p, 1]
        a = _toi(pint, pflt, geo, p, ox, oy, dx, dy, radius)
        if a < INF and a <= alpha:
            alpha = a
            part = p
    return alpha, part


def _sweep(pint, pflt, geo, pmov, start, end, disp0, disp1, moving, rr, skin, radius, active):
    """``World._sweep`` (fast backend, start clearances and lengths computed here): alpha, part (B, N)."""
    nb, n, npart = start.shape[0], start.shape[1], pint.shape[0]
    alpha = np.ones((nb, n))
    part = np.full((nb, n), -1, dtype=np.int64)
    length = np.empty((nb, n, npart))
    c_start = np.empty((nb, n, npart))
    for b in prange(nb):
        for i in range(n):
            if not active[b, i]:
                continue
            ri = rr[i]
            big = _row_paths(b, i, start, end, disp0, disp1, moving, pmov, length)
            _row_start(
                pint, pflt, geo, b, i, start, disp0, moving, ri, ri + big + 3.0 * skin, c_start
            )
            a, q = _row_sweep(
                pint, pflt, geo, b, i, start, end, disp0, disp1, moving, ri, radius[b, i],
                c_start, length,
            )  # fmt: skip
            alpha[b, i] = a
            part[b, i] = q
    return alpha, part


sweep_kernel = kernel(_sweep)


@inline
def _resolve_start_point(
    pint, pflt, geo, pmov, old, new, disp0, disp1, moving, rr, skin, lim, b, i,
    c0p, length, c0, radius, alpha, part,
):  # fmt: skip
    """:func:`_resolve_start` for robot i of row b (``lim`` = zone·skin)."""
    ri = rr[i]
    big = _row_paths(b, i, old, new, disp0, disp1, moving, pmov, length)
    _row_start(pint, pflt, geo, b, i, old, disp0, moving, ri, ri + big + 3.0 * skin, c0p)
    dx = new[b, i, 0] - old[b, i, 0]
    dy = new[b, i, 1] - old[b, i, 1]
    low = INF
    inward = False
    part_in = -1
    for p in range(pint.shape[0]):
        c = c0p[b, i, p]
        if not (c < lim):
            continue
        if c < low:
            low = c
        x = old[b, i, 0]
        y = old[b, i, 1]
        rx = dx
        ry = dy
        if moving:
            x = x - disp0[b, p, 0]
            y = y - disp0[b, p, 1]
            rx = dx - (disp1[b, p, 0] - disp0[b, p, 0])
            ry = dy - (disp1[b, p, 1] - disp0[b, p, 1])
        _, gx, gy, _ = _query(pint, pflt, geo, p, x, y)
        if gx * rx + gy * ry < -1e-9 * length[b, i, p]:
            inward = True
            part_in = p
    c0[b, i] = low
    margin = skin
    if low < lim:
        margin = low - max(0.5 * abs(low), 1e-12)
    rad = max(ri + margin, 0.0)
    radius[b, i] = rad
    if inward:
        alpha[b, i] = 0.0
        part[b, i] = part_in
    else:
        a, q = _row_sweep(pint, pflt, geo, b, i, old, new, disp0, disp1, moving, ri, rad, c0p, length)
        alpha[b, i] = a
        part[b, i] = q


def _resolve_start(pint, pflt, geo, pmov, old, new, disp0, disp1, moving, rr, skin, zone):
    """Rule 1 of ``World.resolve`` (fast backend): start clearances, contact zone and the sweep.

    Returns ``c0`` (B, N) the smallest start clearance where it is below ``zone·skin`` (else
    inf), ``radius`` (B, N) of the swept circles, ``alpha`` (B, N) and ``part`` (B, N) (robots
    moving into a part they touch: 0 and that part), ``c0p`` and ``length`` (B, N, P).
    """
    nb, n, npart = old.shape[0], old.shape[1], pint.shape[0]
    c0p = np.empty((nb, n, npart))
    length = np.empty((nb, n, npart))
    c0 = np.full((nb, n), INF)
    radius = np.empty((nb, n))
    alpha = np.ones((nb, n))
    part = np.full((nb, n), -1, dtype=np.int64)
    lim = zone * skin
    for b in prange(nb):
        for i in range(n):
            _resolve_start_point(
                pint, pflt, geo, pmov, old, new, disp0, disp1, moving, rr, skin, lim, b, i,
                c0p, length, c0, radius, alpha, part,
            )  # fmt: skip
    return c0, radius, alpha, part, c0p, length


resolve_start_kernel = kernel(_resolve_start)


# ----------------------------------------------------------------------------- lidar


@inline
def _rays_row(pint, pflt, geo, origin, angle0, step, max_range, disp, moving, out, b, cks, sks):
    """:func:`_rays` for row b; ``cks``, ``sks`` (K,) the cosines and sines of ``step·k``."""
    n, nr, npart = origin.shape[1], out.shape[2], pint.shape[0]
    two_pi = 2.0 * np.pi
    inv_range = 1.0 / max_range
    for i in range(n):
        ox = origin[b, i, 0]
        oy = origin[b, i, 1]
        a0 = angle0[b, i]
        c0 = np.cos(a0)
        s0 = np.sin(a0)
        # arena boxes: from inside, a ray leaves through the box's side
        for p in range(npart):
            if pint[p, 2] != 0 or not _in_box(pflt, p, ox, oy):
                continue
            x0 = pflt[p, 4]
            y0 = pflt[p, 5]
            x1 = pflt[p, 6]
            y1 = pflt[p, 7]
            for k in range(nr):
                ck = cks[k]
                sk = sks[k]
                dx = c0 * ck - s0 * sk
                dy = s0 * ck + c0 * sk
                tx = ((x1 - ox) if dx >= 0 else (ox - x0)) / abs(dx) if dx != 0.0 else INF
                ty = ((y1 - oy) if dy >= 0 else (oy - y0)) / abs(dy) if dy != 0.0 else INF
                v = min(tx, ty) * inv_range
                if v < out[b, i, k]:
                    out[b, i, k] = v
        blind = False
        for p in range(npart):
            if pint[p, 3] >= 0 and _in_box(pflt, p, ox, oy):
                continue
            rx = ox
            ry = oy
            if moving:
                rx = ox - disp[b, p, 0]
                ry = oy - disp[b, p, 1]
            tcx = pflt[p, 1] - rx
            tcy = pflt[p, 2] - ry
            dist2 = tcx * tcx + tcy * tcy
            reach = max_range + pflt[p, 3]
            if not (dist2 < reach * reach):
                continue
            dist = np.sqrt(dist2)
            enclosed = dist <= pflt[p, 3]
            if enclosed and _query(pint, pflt, geo, p, rx, ry)[0] <= 0.0:
                blind = True  # inside (or on) a part: the robot sees nothing but it
                break
            if enclosed:
                half = np.pi
            else:
                half = np.arcsin(min(pflt[p, 3] / max(dist, 1e-300), 1.0))
            rel = np.mod(np.arctan2(tcy, tcx) - a0, two_pi)
            for w in range(3):
                shift = (w - 1) * two_pi
                lo = max(np.ceil((rel + shift - half) / step - 1e-9), 0.0)
                hi = min(np.floor((rel + shift + half) / step + 1e-9), nr - 1.0)
                if enclosed:
                    if w != 1:
                        continue
                    lo = 0.0
                    hi = nr - 1.0
                for kf in range(int(lo), int(hi) + 1):
                    ck = cks[kf]
                    sk = sks[kf]
                    dx = max_range * (c0 * ck - s0 * sk)
                    dy = max_range * (s0 * ck + c0 * sk)
                    s = _first_contact(pint, geo, p, rx, ry, dx, dy, pflt[p, 0])
                    if s <= 1.0 and s < out[b, i, kf]:
                        out[b, i, kf] = s
        if blind:
            for k in range(nr):
                out[b, i, k] = 0.0


def _rays(pint, pflt, geo, origin, angle0, step, max_range, disp, moving, out):
    """``ray_cast``: out (B, N, K) preset to 1; the rays in each near part's angular window are cast."""
    nr = out.shape[2]
    ang = step * np.arange(nr).astype(np.float64)
    cks = np.cos(ang)  # ray k = ray 0 turned by step·k (angle-addition formulas, as in numpy)
    sks = np.sin(ang)
    for b in prange(origin.shape[0]):
        _rays_row(pint, pflt, geo, origin, angle0, step, max_range, disp, moving, out, b, cks, sks)


rays_kernel = kernel(_rays)
