"""numba kernels of the robot–robot contacts (:mod:`formation_env.world.contacts` is the reference).

* :data:`broad_count_kernel`, :data:`broad_fill_kernel` — the sort-and-sweep broad phase of
  :func:`~formation_env.world.contacts.broad_pairs`, per row: count the candidate pairs,
  then fill them into flat arrays at the row offsets the caller allocated.
* :data:`contact_events_kernel` — :func:`~formation_env.world.contacts.contact_events` per
  row: the same rounds, contact times, reactions, slides (swept against the obstacles with
  rule 1 of resolve, as :func:`formation_env.world.collision.piece_sweep`) and stops.

One batch row per outer iteration (``prange``), so a row gives bit for bit what it gives
alone and the serial and parallel builds agree; ``tests/world/test_world_contacts.py``
compares them with the numpy reference.
"""

from __future__ import annotations

import numpy as np

from formation_env._jit import inline as _jit_inline
from formation_env._jit import kernel, prange
from formation_env.world._kernels import (
    INF,
    _distance,
    _query,
    _toi,
    clearance_kernel,
    inline,
    resolve_start_kernel,
)

APPROACH_TOL = 1e-9  # = contacts.APPROACH_TOL
SLIDE_MIN = 1e-9  # = contacts.SLIDE_MIN
END_TOL = 1e-12  # = contacts.END_TOL
GRAZE = 1e-9  # = contacts.GRAZE


# ----------------------------------------------------------------------------- broad phase


@inline
def _row_axis(o, b):
    """The axis (0 = x, 1 = y) of larger spread of row b's points."""
    n = o.shape[1]
    lox = o[b, 0, 0]
    hix = lox
    loy = o[b, 0, 1]
    hiy = loy
    for i in range(1, n):
        x = o[b, i, 0]
        y = o[b, i, 1]
        lox = min(lox, x)
        hix = max(hix, x)
        loy = min(loy, y)
        hiy = max(hiy, y)
    return 1 if hiy - loy > hix - lox else 0


@inline
def _row_bounds(o, ext, b, lo, hi):
    """Each robot's interval along row b's axis of larger spread into ``lo``, ``hi``."""
    ax = _row_axis(o, b)
    for i in range(o.shape[1]):
        lo[i] = o[b, i, ax] - ext[b, i]
        hi[i] = o[b, i, ax] + ext[b, i]


SMALL = 24  # rows of at most this many robots test all pairs (no sort, no allocation)


@inline
def _row_sweep_pairs(o, ext, b, order, lo, hi, pi, pj, start, fill):
    """Pairs of row b whose discs overlap: count them (``fill`` False) or write them from
    ``start``. Small rows test every pair; larger ones sweep their robots sorted by ``lo``
    (``order[b]``, filled by the caller)."""
    n = o.shape[1]
    c = 0
    if n <= SMALL:
        for i in range(n):
            for j in range(i + 1, n):
                dx = o[b, i, 0] - o[b, j, 0]
                dy = o[b, i, 1] - o[b, j, 1]
                if np.sqrt(dx * dx + dy * dy) <= ext[b, i] + ext[b, j]:
                    if fill:
                        pi[start + c] = i
                        pj[start + c] = j
                    c += 1
        return c
    for k in range(n):
        i = order[b, k]
        for k2 in range(k + 1, n):
            j = order[b, k2]
            if lo[j] > hi[i]:
                break
            dx = o[b, i, 0] - o[b, j, 0]
            dy = o[b, i, 1] - o[b, j, 1]
            if np.sqrt(dx * dx + dy * dy) <= ext[b, i] + ext[b, j]:
                if fill:
                    pi[start + c] = min(i, j)
                    pj[start + c] = max(i, j)
                c += 1
    return c


@inline
def _row_order(o, ext, b, order, lo, hi):
    """Sort row b's robots along its axis of larger spread (rows of at most ``SMALL``
    robots, which test every pair, keep their order)."""
    if o.shape[1] <= SMALL:
        for k in range(o.shape[1]):
            order[b, k] = k
        return
    _row_bounds(o, ext, b, lo, hi)
    idx = np.argsort(lo, kind="mergesort")
    for k in range(o.shape[1]):
        order[b, k] = idx[k]


def _broad_count(o, ext, counts, order):
    """Sort each row's robots along its sweep axis into ``order`` (B, N), count its pairs."""
    nb, n = o.shape[0], o.shape[1]
    lo = np.empty((nb, n))
    hi = np.empty((nb, n))
    dummy = np.zeros(1, dtype=np.int64)
    for b in prange(nb):
        _row_order(o, ext, b, order, lo[b], hi[b])
        counts[b] = _row_sweep_pairs(o, ext, b, order, lo[b], hi[b], dummy, dummy, 0, False)


broad_count_kernel = kernel(_broad_count)


def _broad_fill(o, ext, order, offsets, pi, pj):
    """Write each row's pairs (in the order of :data:`broad_count_kernel`) from ``offsets[b]``."""
    nb, n = o.shape[0], o.shape[1]
    lo = np.empty((nb, n))
    hi = np.empty((nb, n))
    for b in prange(nb):
        if n > SMALL:
            _row_bounds(o, ext, b, lo[b], hi[b])
        _row_sweep_pairs(o, ext, b, order, lo[b], hi[b], pi, pj, offsets[b], True)


broad_fill_kernel = kernel(_broad_fill)


def _quick_count(old, new, pos, radius, skin, counts):
    """Candidate pairs per row for paths from ``old`` that reach at most
    max(|new − old|, |pos − old|): ``contacts.rows_that_may_meet``."""
    nb, n = old.shape[0], old.shape[1]
    ext = np.empty((nb, n))
    lo = np.empty((nb, n))
    hi = np.empty((nb, n))
    order = np.empty((nb, n), dtype=np.int64)
    dummy = np.zeros(1, dtype=np.int64)
    for b in prange(nb):
        for i in range(n):
            dx = new[b, i, 0] - old[b, i, 0]
            dy = new[b, i, 1] - old[b, i, 1]
            ex = pos[b, i, 0] - old[b, i, 0]
            ey = pos[b, i, 1] - old[b, i, 1]
            ext[b, i] = (
                max(np.sqrt(dx * dx + dy * dy), np.sqrt(ex * ex + ey * ey)) + radius[i] + skin
            )
        _row_order(old, ext, b, order, lo[b], hi[b])
        counts[b] = _row_sweep_pairs(old, ext, b, order, lo[b], hi[b], dummy, dummy, 0, False)


quick_count_kernel = kernel(_quick_count)


# ----------------------------------------------------------------------------- paths


@inline
def _pos(o, e1, s1, v2, tau, b, i, s):
    """x(s) of robot i of row b (``contacts.path_position``)."""
    s = min(s, tau[b, i])
    if s < s1[b, i]:
        f = s / s1[b, i]
        return (
            o[b, i, 0] + f * (e1[b, i, 0] - o[b, i, 0]),
            o[b, i, 1] + f * (e1[b, i, 1] - o[b, i, 1]),
        )
    return e1[b, i, 0] + (s - s1[b, i]) * v2[b, i, 0], e1[b, i, 1] + (s - s1[b, i]) * v2[b, i, 1]


@inline
def _vel(o, e1, s1, v2, tau, b, i, m):
    """Velocity of robot i on the interval around m (``contacts.path_velocity``)."""
    if m >= tau[b, i]:
        return 0.0, 0.0
    if m < s1[b, i]:
        return (e1[b, i, 0] - o[b, i, 0]) / s1[b, i], (e1[b, i, 1] - o[b, i, 1]) / s1[b, i]
    return v2[b, i, 0], v2[b, i, 1]


@inline
def _at(ox, oy, ex, ey, s1, vx, vy, tau, s):
    """x(s) of one path from its scalars (``contacts.path_position``)."""
    s = min(s, tau)
    if s < s1:
        f = s / s1
        return ox + f * (ex - ox), oy + f * (ey - oy)
    return ex + (s - s1) * vx, ey + (s - s1) * vy


@inline
def _rate(ox, oy, ex, ey, s1, vx, vy, tau, m):
    """Velocity of one path on the interval around m (``contacts.path_velocity``)."""
    if m >= tau:
        return 0.0, 0.0
    if m < s1:
        return (ex - ox) / s1, (ey - oy) / s1
    return vx, vy


@inline
def _sort4(a, b, c, d):
    """Four numbers in ascending order (a sorting network)."""
    if a > b:
        a, b = b, a
    if c > d:
        c, d = d, c
    if a > c:
        a, c = c, a
    if b > d:
        b, d = d, b
    if b > c:
        b, c = c, b
    return a, b, c, d


@inline
def _interval_hit(dx, dy, wx, wy, length, big_r, zone0):
    """``contacts._interval_hits`` for one interval: s in [0, length) or inf."""
    a = wx * wx + wy * wy
    bq = dx * wx + dy * wy
    dd = dx * dx + dy * dy
    c = dd - big_r * big_r
    if not (length > 0.0 and bq < -APPROACH_TOL * np.sqrt(a * dd)):
        return INF
    if c <= 0.0 or zone0:
        return 0.0
    disc = bq * bq - a * c
    if disc > 2.0 * GRAZE * a * big_r * big_r:
        s = c / (-bq + np.sqrt(disc))
        if s < length - END_TOL:
            return s
    return INF


def _pair_hit(o, e1, s1, v2, tau, b, i, j, big_r, zone):
    """First contact of pair (i, j) of row b (``contacts.pair_hits``): t, nx, ny, vix, viy,
    vjx, vjy. Reads the two paths once and works on scalars from there (an inlined helper
    that takes arrays pays for their reference counts at every call)."""
    iox = o[b, i, 0]
    ioy = o[b, i, 1]
    iex = e1[b, i, 0]
    iey = e1[b, i, 1]
    is1 = s1[b, i]
    ivx = v2[b, i, 0]
    ivy = v2[b, i, 1]
    itau = tau[b, i]
    jox = o[b, j, 0]
    joy = o[b, j, 1]
    jex = e1[b, j, 0]
    jey = e1[b, j, 1]
    js1 = s1[b, j]
    jvx = v2[b, j, 0]
    jvy = v2[b, j, 1]
    jtau = tau[b, j]
    k1, k2, k3, k4 = _sort4(
        min(max(is1, 0.0), 1.0),
        min(max(itau, 0.0), 1.0),
        min(max(js1, 0.0), 1.0),
        min(max(jtau, 0.0), 1.0),
    )
    for k in range(5):
        if k == 0:
            lo, hi = 0.0, k1
        elif k == 1:
            lo, hi = k1, k2
        elif k == 2:
            lo, hi = k2, k3
        elif k == 3:
            lo, hi = k3, k4
        else:
            lo, hi = k4, 1.0
        length = hi - lo
        if not (length > 0.0):
            continue
        mid = 0.5 * (lo + hi)
        xix, xiy = _at(iox, ioy, iex, iey, is1, ivx, ivy, itau, lo)
        xjx, xjy = _at(jox, joy, jex, jey, js1, jvx, jvy, jtau, lo)
        vix, viy = _rate(iox, ioy, iex, iey, is1, ivx, ivy, itau, mid)
        vjx, vjy = _rate(jox, joy, jex, jey, js1, jvx, jvy, jtau, mid)
        dx = xix - xjx
        dy = xiy - xjy
        wx = vix - vjx
        wy = viy - vjy
        s = _interval_hit(dx, dy, wx, wy, length, big_r, zone and lo == 0.0)
        if s < INF:
            hx = dx + s * wx
            hy = dy + s * wy
            nd = np.sqrt(hx * hx + hy * hy)
            if nd > 0.0:
                nx = -hx / nd
                ny = -hy / nd
            else:
                nw = np.sqrt(wx * wx + wy * wy)
                nx = wx / nw
                ny = wy / nw
            return lo + s, nx, ny, vix, viy, vjx, vjy
    return INF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0


_pair_hit = inline(_pair_hit)


# ----------------------------------------------------------------------------- slides


@inline
def _slide_sweep(
    pint, pflt, geo, pmov, disp0, disp1, moving, b, ri, sx, sy, ex, ey, s_a, skin, zone
):
    """Rule 1 of resolve for one slide piece (``collision.piece_sweep``): (alpha, part)."""
    npart = pint.shape[0]
    if npart == 0:
        return 1.0, -1
    dx = ex - sx
    dy = ey - sy
    own = np.sqrt(dx * dx + dy * dy)
    big = 0.0
    if moving:
        for p in range(npart):
            ddx = disp1[b, p, 0] - (disp0[b, p, 0] + s_a * (disp1[b, p, 0] - disp0[b, p, 0]))
            ddy = disp1[b, p, 1] - (disp0[b, p, 1] + s_a * (disp1[b, p, 1] - disp0[b, p, 1]))
            big = max(big, ddx * ddx + ddy * ddy)
    cut = ri + own + np.sqrt(big) + 3.0 * skin
    c0p = np.empty(npart)
    lp = np.empty(npart)
    low = INF
    inward = False
    part_in = -1
    for p in range(npart):
        ax = 0.0
        ay = 0.0
        ddx = 0.0
        ddy = 0.0
        if moving:
            ax = disp0[b, p, 0] + s_a * (disp1[b, p, 0] - disp0[b, p, 0])
            ay = disp0[b, p, 1] + s_a * (disp1[b, p, 1] - disp0[b, p, 1])
            ddx = disp1[b, p, 0] - ax
            ddy = disp1[b, p, 1] - ay
        rx = dx - ddx
        ry = dy - ddy
        lp[p] = np.sqrt(rx * rx + ry * ry) if (moving and pmov[p]) else own
        c = _distance(pint, pflt, geo, p, sx - ax, sy - ay, cut) - ri
        c0p[p] = c
        if c < zone * skin:
            low = min(low, c)
            _, gx, gy, _ = _query(pint, pflt, geo, p, sx - ax, sy - ay)
            if gx * rx + gy * ry < -1e-9 * lp[p]:
                inward = True
                part_in = p
    margin = skin
    if low < zone * skin:
        margin = low - max(0.5 * abs(low), 1e-12)
    rad = max(ri + margin, 0.0)
    if inward:
        return 0.0, part_in
    alpha = 1.0
    part = -1
    for p in range(npart):
        if not (lp[p] > 0.0 and c0p[p] - lp[p] <= margin + 1e-12):
            continue
        bx = 0.0
        by = 0.0
        ax = 0.0
        ay = 0.0
        if moving:
            bx = disp1[b, p, 0]
            by = disp1[b, p, 1]
            ax = disp0[b, p, 0] + s_a * (disp1[b, p, 0] - disp0[b, p, 0])
            ay = disp0[b, p, 1] + s_a * (disp1[b, p, 1] - disp0[b, p, 1])
        c_end = _query(pint, pflt, geo, p, ex - bx, ey - by)[0] - ri
        if not (0.5 * (c0p[p] + c_end - lp[p]) <= margin + 1e-12):
            continue
        a = _toi(pint, pflt, geo, p, sx - ax, sy - ay, dx - (bx - ax), dy - (by - ay), rad)
        if a < INF and a <= alpha:
            alpha = a
            part = p
    return alpha, part


# ----------------------------------------------------------------------------- events


def _row_events(
    pint, pflt, geo, pmov, disp0, disp1, moving,
    o, e1, s1, v2, tau, slid, radius, groups, ngroups, free, snap, skin, zone, slide,
    max_rounds, b, p0, m, pi, pj, big_r, pzone, touched, slide_part,
):  # fmt: skip
    """The contact rounds of row b on its candidate pairs ``pi[p0:p0 + m]`` … (in place)."""
    n = o.shape[1]
    t = np.full(m, INF)
    nrm = np.zeros((m, 2))
    vel = np.zeros((m, 4))
    stale = np.ones(m, dtype=np.bool_)
    first = np.empty(n)
    gfirst = np.empty(ngroups)
    gstop = np.empty(ngroups)
    count = np.zeros(n, dtype=np.int64)
    rnx = np.zeros(n)  # normal of a robot's single reaction (for its slide)
    rny = np.zeros(n)
    rt = np.zeros(n)
    tau0 = np.empty(n)
    slid0 = np.empty(n, dtype=np.bool_)
    rounds = 0
    while True:
        for k in range(m):
            if stale[k]:
                q = p0 + k
                h = _pair_hit(o, e1, s1, v2, tau, b, pi[q], pj[q], big_r[q], pzone[q])
                t[k] = h[0]
                nrm[k, 0] = h[1]
                nrm[k, 1] = h[2]
                vel[k, 0] = h[3]
                vel[k, 1] = h[4]
                vel[k, 2] = h[5]
                vel[k, 3] = h[6]
        live = False
        for k in range(m):
            if t[k] < INF:
                live = True
                break
        if not live:
            break
        rounds += 1
        fallback = rounds > max_rounds
        for i in range(n):
            first[i] = INF
            count[i] = 0
            tau0[i] = tau[b, i]
            slid0[i] = slid[b, i]
        for g in range(ngroups):
            gfirst[g] = INF
            gstop[g] = INF
        for k in range(m):
            q = p0 + k
            first[pi[q]] = min(first[pi[q]], t[k])
            first[pj[q]] = min(first[pj[q]], t[k])
        for i in range(n):
            gfirst[groups[i]] = min(gfirst[groups[i]], first[i])
        # reactions: count them per robot first (a robot with two contacts at once stops)
        for k in range(m):
            q = p0 + k
            i = pi[q]
            j = pj[q]
            if not (t[k] < INF and t[k] <= gfirst[groups[i]] and t[k] <= gfirst[groups[j]]):
                continue
            touched[q] = True
            into_i = vel[k, 0] * nrm[k, 0] + vel[k, 1] * nrm[k, 1] > 0.0
            into_j = vel[k, 2] * nrm[k, 0] + vel[k, 3] * nrm[k, 1] < 0.0
            neither = not into_i and not into_j
            if into_i or neither:
                count[i] += 1
                rnx[i] = nrm[k, 0]
                rny[i] = nrm[k, 1]
                rt[i] = t[k]
            if into_j or neither:
                count[j] += 1
                rnx[j] = -nrm[k, 0]
                rny[j] = -nrm[k, 1]
                rt[j] = t[k]
        # stops (every reaction of a robot that does not slide), then the slides
        for k in range(m):
            q = p0 + k
            i = pi[q]
            j = pj[q]
            if not (t[k] < INF and t[k] <= gfirst[groups[i]] and t[k] <= gfirst[groups[j]]):
                continue
            into_i = vel[k, 0] * nrm[k, 0] + vel[k, 1] * nrm[k, 1] > 0.0
            into_j = vel[k, 2] * nrm[k, 0] + vel[k, 3] * nrm[k, 1] < 0.0
            neither = not into_i and not into_j
            for side in range(2):
                r = i if side == 0 else j
                if side == 0 and not (into_i or neither):
                    continue
                if side == 1 and not (into_j or neither):
                    continue
                if _can_slide(
                    o, e1, s1, slid, free, slide, fallback, count, b, r, t[k], rnx[r], rny[r]
                ):
                    continue
                st = 0.0 if (fallback or snap[groups[r]]) else t[k]
                gstop[groups[r]] = min(gstop[groups[r]], st)
        for i in range(n):
            if gstop[groups[i]] < tau[b, i]:
                tau[b, i] = gstop[groups[i]]
        for r in range(n):
            if count[r] == 0 or not _can_slide(
                o, e1, s1, slid, free, slide, fallback, count, b, r, rt[r], rnx[r], rny[r]
            ):
                continue
            st = rt[r]
            s1r = s1[b, r]
            v1x = (e1[b, r, 0] - o[b, r, 0]) / s1r
            v1y = (e1[b, r, 1] - o[b, r, 1]) / s1r
            dot = v1x * rnx[r] + v1y * rny[r]
            vtx = v1x - dot * rnx[r]
            vty = v1y - dot * rny[r]
            x, y = _pos(o, e1, s1, v2, tau, b, r, st)
            e1[b, r, 0] = x
            e1[b, r, 1] = y
            s1[b, r] = st
            v2[b, r, 0] = vtx
            v2[b, r, 1] = vty
            slid[b, r] = True
            ex = x + (1.0 - st) * vtx
            ey = y + (1.0 - st) * vty
            alpha, part = _slide_sweep(
                pint, pflt, geo, pmov, disp0, disp1, moving, b, radius[r], x, y, ex, ey,
                st, skin, zone,
            )  # fmt: skip
            if alpha < 1.0:
                tau[b, r] = st + alpha * (1.0 - st)
                slide_part[b, r] = part
            else:
                tau[b, r] = 1.0
                slide_part[b, r] = -1
        for k in range(m):
            q = p0 + k
            i = pi[q]
            j = pj[q]
            stale[k] = (
                tau[b, i] != tau0[i] or slid[b, i] != slid0[i]
                or tau[b, j] != tau0[j] or slid[b, j] != slid0[j]
            )  # fmt: skip


# one call per row: a real call (its array arguments' reference counts are paid once a row)
_row_events = _jit_inline(_row_events)


def _contact_events(
    pint, pflt, geo, pmov, disp0, disp1, moving,
    o, e1, s1, v2, tau, slid, radius, groups, ngroups, free, snap, skin, zone, slide,
    max_rounds, offsets, pi, pj, big_r, pzone, touched, slide_part,
):  # fmt: skip
    """``contacts.contact_events`` per row on the flat candidate pairs of each row
    (``offsets`` (B + 1,)); updates the paths in place, flags ``touched`` pairs and the
    obstacle part that ended each slide (``slide_part`` (B, N), preset to −1)."""
    for b in prange(o.shape[0]):
        m = offsets[b + 1] - offsets[b]
        if m > 0:
            _row_events(
                pint, pflt, geo, pmov, disp0, disp1, moving, o, e1, s1, v2, tau, slid,
                radius, groups, ngroups, free, snap, skin, zone, slide, max_rounds, b,
                offsets[b], m, pi, pj, big_r, pzone, touched, slide_part,
            )  # fmt: skip


@inline
def _row_pass(
    pint, pflt, geo, pmov, disp0, disp1, moving,
    o, e1, s1, v2, tau, slid, radius, groups, ngroups, free, snap, skin, zone, slide, max_rounds,
    b, ext, lo, hi, order, slide_part, no_pairs, no_touch,
):  # fmt: skip
    """One contact pass on row b from scratch, as ``collision._contact_pass`` and its numpy glue
    compute it: the reach of the paths as they stand (``contacts.reach``, then + (radius + skin)),
    the broad phase, the pairs' margins (``contacts.pair_margins``) and the contact rounds (the
    paths updated in place, the part that ended a slide into ``slide_part[b]``). Returns the
    candidate pairs (i, j) and which of them touched (``no_pairs``, ``no_touch`` where none)."""
    n = o.shape[1]
    for i in range(n):
        dx = e1[b, i, 0] - o[b, i, 0]
        dy = e1[b, i, 1] - o[b, i, 1]
        d1 = np.sqrt(dx * dx + dy * dy)
        vx = v2[b, i, 0]
        vy = v2[b, i, 1]
        r = d1 + (1.0 - s1[b, i]) * np.sqrt(vx * vx + vy * vy)
        if slide and free[i] and not slid[b, i]:
            full = d1 / s1[b, i] if s1[b, i] > 0 else 0.0
            r = max(r, full)
        ext[b, i] = r + (radius[i] + skin)
    _row_order(o, ext, b, order, lo[b], hi[b])
    m = _row_sweep_pairs(o, ext, b, order, lo[b], hi[b], no_pairs, no_pairs, 0, False)
    if m == 0:
        return no_pairs, no_pairs, no_touch
    pi = np.empty(m, dtype=np.int64)
    pj = np.empty(m, dtype=np.int64)
    _row_sweep_pairs(o, ext, b, order, lo[b], hi[b], pi, pj, 0, True)
    big_r = np.empty(m)
    pzone = np.empty(m, dtype=np.bool_)
    for k in range(m):
        i = pi[k]
        j = pj[k]
        dx = o[b, i, 0] - o[b, j, 0]
        dy = o[b, i, 1] - o[b, j, 1]
        rr = radius[i] + radius[j]
        g0 = np.sqrt(dx * dx + dy * dy) - rr
        pzone[k] = g0 < zone * skin
        big_r[k] = rr + (min(skin, g0) if pzone[k] else skin)
    touched = np.zeros(m, dtype=np.bool_)
    _row_events(
        pint, pflt, geo, pmov, disp0, disp1, moving, o, e1, s1, v2, tau, slid,
        radius, groups, ngroups, free, snap, skin, zone, slide, max_rounds, b, 0, m,
        pi, pj, big_r, pzone, touched, slide_part,
    )  # fmt: skip
    return pi, pj, touched


def _solid_pass(
    pint, pflt, geo, pmov, disp0, disp1, moving,
    o, e1, s1, v2, tau, slid, radius, groups, ngroups, free, skin, zone, slide, max_rounds,
    slide_part, met, end,
):  # fmt: skip
    """One contact pass per row from scratch (:func:`_row_pass`) for teams whose stopped groups
    need no re-projection (``collision._solid_robots``' fast path); ``met`` (B, N) receives how
    many robots each robot met, ``end`` (B, N, 2) where it ends."""
    nb, n = o.shape[0], o.shape[1]
    ext = np.empty((nb, n))
    lo = np.empty((nb, n))
    hi = np.empty((nb, n))
    order = np.empty((nb, n), dtype=np.int64)
    no_pairs = np.zeros(0, dtype=np.int64)
    no_touch = np.zeros(0, dtype=np.bool_)
    snap = np.zeros(ngroups, dtype=np.bool_)
    for b in prange(nb):
        pi, pj, touched = _row_pass(
            pint, pflt, geo, pmov, disp0, disp1, moving, o, e1, s1, v2, tau, slid, radius, groups,
            ngroups, free, snap, skin, zone, slide, max_rounds, b, ext, lo, hi, order, slide_part,
            no_pairs, no_touch,
        )  # fmt: skip
        for k in range(touched.shape[0]):
            if touched[k]:
                met[b, pi[k]] += 1
                met[b, pj[k]] += 1
        for i in range(n):
            x, y = _pos(o, e1, s1, v2, tau, b, i, 1.0)
            end[b, i, 0] = x
            end[b, i, 1] = y


solid_pass_kernel = kernel(_solid_pass)


def _contact_pass(
    pint, pflt, geo, pmov, disp0, disp1, moving,
    o, e1, s1, v2, tau, slid, radius, groups, ngroups, free, snap, skin, zone, slide, max_rounds,
    slide_part, met_pairs,
):  # fmt: skip
    """``collision._contact_pass`` on the fast backend in one launch (:func:`_row_pass` per row),
    for the constrained contact loop: updates the paths in place, ORs each pair that touched into
    ``met_pairs`` (B, N, N) at [b, i, j], i < j, and writes the obstacle part that ended a slide
    into ``slide_part`` (B, N) (kept where none did)."""
    nb, n = o.shape[0], o.shape[1]
    ext = np.empty((nb, n))
    lo = np.empty((nb, n))
    hi = np.empty((nb, n))
    order = np.empty((nb, n), dtype=np.int64)
    part = np.full((nb, n), -1, dtype=np.int64)
    no_pairs = np.zeros(0, dtype=np.int64)
    no_touch = np.zeros(0, dtype=np.bool_)
    for b in prange(nb):
        pi, pj, touched = _row_pass(
            pint, pflt, geo, pmov, disp0, disp1, moving, o, e1, s1, v2, tau, slid, radius, groups,
            ngroups, free, snap, skin, zone, slide, max_rounds, b, ext, lo, hi, order, part,
            no_pairs, no_touch,
        )  # fmt: skip
        for k in range(touched.shape[0]):
            if touched[k]:
                met_pairs[b, pi[k], pj[k]] = True
        for i in range(n):
            if part[b, i] >= 0:
                slide_part[b, i] = part[b, i]


contact_pass_kernel = kernel(_contact_pass)


@inline
def _can_slide(o, e1, s1, slid, free, slide, fallback, count, b, r, t, nx, ny):
    """Whether robot r of row b slides at its (single) reaction at time t with normal n."""
    if not (slide and not fallback and free[r] and not slid[b, r] and t < s1[b, r]):
        return False
    if count[r] != 1:
        return False
    v1x = (e1[b, r, 0] - o[b, r, 0]) / s1[b, r]
    v1y = (e1[b, r, 1] - o[b, r, 1]) / s1[b, r]
    dot = v1x * nx + v1y * ny
    vtx = v1x - dot * nx
    vty = v1y - dot * ny
    return np.sqrt(vtx * vtx + vty * vty) > SLIDE_MIN * np.sqrt(v1x * v1x + v1y * v1y)


contact_events_kernel = kernel(_contact_events)


# ----------------------------------------------------------------------------- one launch for the common step


# the serial builds of the two kernels it fuses (numba compiles calls to them into the fused one)
_resolve_start_serial = resolve_start_kernel[0]
_quick_count_serial = quick_count_kernel[0]
_clearance_serial = clearance_kernel[0]


def _resolve_quick(
    pint, pflt, geo, pmov, old, new, disp0, disp1, moving, rr, skin, zone, solid, counts, clear,
    c0_out, radius_out, alpha_out, part_out,
):
    """Rule 1 of ``World.resolve`` (``_kernels.resolve_start_kernel``) and, when nobody stopped or
    starts inside an obstacle, ``contacts.rows_that_may_meet`` (``quick_count_kernel``, into
    ``counts``) in one launch, for batches small enough to run serially (a single env: the
    Python and launch overhead of two kernels is most of its collision step). Writes c0,
    radius, alpha and part into the caller's ``*_out`` arrays (B, N) — boxing four new arrays
    on the way out cost more than the rest of the launch's overhead at one env — and returns
    whether nobody stopped (``counts`` is filled only then, with ``solid``). When nobody
    stopped and ``clear`` has the batch's rows, it also receives ``World.clearance`` at ``new``
    (``_kernels.clearance_kernel``, the obstacles at ``disp1``): the step's end when no robot
    meets another."""
    c0, radius, alpha, part, _, _ = _resolve_start_serial(
        pint, pflt, geo, pmov, old, new, disp0, disp1, moving, rr, skin, zone
    )
    nb, n = old.shape[0], old.shape[1]
    free_run = True
    for b in range(nb):
        for i in range(n):
            if alpha[b, i] < 1.0 or c0[b, i] < 0.0:
                free_run = False
    if free_run and solid:
        _quick_count_serial(old, new, new, rr, skin, counts)
    if free_run and clear.shape[0] == nb:
        _clearance_serial(pint, pflt, geo, new, disp1, moving, rr, clear)
    c0_out[...] = c0
    radius_out[...] = radius
    alpha_out[...] = alpha
    part_out[...] = part
    return free_run


resolve_quick_kernel = kernel(_resolve_quick)
