"""numba kernels of the local scheme (DESIGN §4 "Local scheme"; see :mod:`formation_env.law.local`).

* Neighbour search on a uniform grid of cells over the points' bounding box (a sweep along
  the wider axis where the box would need too many cells): pairs within a cut-off and the k
  nearest neighbours, O(N) per row for a team at roughly even density instead of the O(N²) of
  every pair.
* Block accumulation of the field terms: the same formulas as the dense kernels in
  :mod:`formation_env.law._kernels`, adding only into the diagonal blocks J_GG of the constrained
  groups (a flat (B, H) array, laid out by :class:`formation_env.law.local.GroupLayout`), so a
  swarm of free robots holds 4 numbers per robot instead of a 2N × 2N matrix.
* The span of a free robot (its own 2×2 block, T = I) in closed form.

The numpy references are :meth:`formation_env.law.fields.FieldTerm.evaluate_blocks` (the
diagonal blocks of the dense Hessian, vectorised per term) and the brute-force searches in
:mod:`formation_env.law.neighbours`; ``tests/law/test_local_scheme.py`` compares them.
"""

from __future__ import annotations

import numpy as np

from formation_env._jit import _nb, inline, kernel, prange
from formation_env.law._kernels import _firas, _huber


def straight(fn):
    """A straight-line helper (no branches) inlined into its callers at numba's IR level: the
    block updates take many array arguments, and a real call per pair would cost more than the
    pair's arithmetic. (An inlined helper *with* branches compiled to code five times slower
    than the same lines written in the kernel, so the kernels keep their branches.)"""
    if _nb is None:  # pragma: no cover
        return fn
    return _nb.njit(cache=True, nogil=True, inline="always")(fn)

# ----------------------------------------------------------------------------- the grid

#: a dense grid holds at most this many cells per point (else the sweep along an axis is used)
_CELLS_PER_POINT = 16


@inline
def _grid(px, py, h):
    """Points (px, py) sorted into square cells of side ``h`` over their bounding box:
    ``(nx, ny, cx, cy, start, items)``, cell c = cx·ny + cy holding items[start[c]:start[c + 1]]
    in ascending order. nx = −1 when the box needs more than _CELLS_PER_POINT cells per point."""
    n = px.shape[0]
    xmin, xmax, ymin, ymax = px.min(), px.max(), py.min(), py.max()
    fx = (xmax - xmin) / h
    fy = (ymax - ymin) / h
    cx = np.empty(n, dtype=np.int64)
    cy = np.empty(n, dtype=np.int64)
    if not (fx + 1.0) * (fy + 1.0) <= _CELLS_PER_POINT * n + 64:
        return -1, -1, cx, cy, np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
    nx = np.int64(fx) + 1
    ny = np.int64(fy) + 1
    count = np.zeros(nx * ny + 1, dtype=np.int64)
    for i in range(n):
        cx[i] = min(np.int64((px[i] - xmin) / h), nx - 1)
        cy[i] = min(np.int64((py[i] - ymin) / h), ny - 1)
        count[cx[i] * ny + cy[i] + 1] += 1
    for c in range(nx * ny):
        count[c + 1] += count[c]
    fill = count[:-1].copy()
    items = np.empty(n, dtype=np.int64)
    for i in range(n):  # ascending i: each cell lists its points in ascending order
        c = cx[i] * ny + cy[i]
        items[fill[c]] = i
        fill[c] += 1
    return nx, ny, cx, cy, count, items


@inline
def _near_all(px, py, radius, reach):
    """Every pair i < j with |x_j − x_i| < reach + r_i + r_j, in lexicographic order:
    ``(ii, jj, count)``. A grid of cell reach + 2 r_max puts such pairs in adjacent cells; where
    the grid would be too large (points spread far apart), a sweep along the wider axis."""
    n = px.shape[0]
    rmax = 0.0
    for i in range(n):
        rmax = max(rmax, radius[i])
    cap = 8 * n + 16
    ii = np.empty(cap, dtype=np.int64)
    jj = np.empty(cap, dtype=np.int64)
    m = 0
    if n < 2:
        return ii, jj, m
    h = reach + 2.0 * rmax
    nx, ny, cx, cy, start, items = _grid(px, py, h if h > 0.0 else 1.0)
    sweep_x = (px.max() - px.min()) >= (py.max() - py.min())
    axis = px if sweep_x else py
    srt = np.argsort(axis, kind="mergesort") if nx < 0 else np.empty(0, dtype=np.int64)
    rank = np.empty(n if nx < 0 else 0, dtype=np.int64)
    for a in range(rank.shape[0]):
        rank[srt[a]] = a
    buf = np.empty(n, dtype=np.int64)
    for i in range(n):
        got = 0
        if nx >= 0:
            for gx in range(max(cx[i] - 1, 0), min(cx[i] + 2, nx)):
                for gy in range(max(cy[i] - 1, 0), min(cy[i] + 2, ny)):
                    c = gx * ny + gy
                    for a in range(start[c], start[c + 1]):
                        j = items[a]
                        if j > i:
                            dx = px[j] - px[i]
                            dy = py[j] - py[i]
                            if np.sqrt(dx * dx + dy * dy) < reach + radius[i] + radius[j]:
                                buf[got] = j
                                got += 1
        else:
            for step in (-1, 1):  # both directions along the sorted axis, within the cut-off
                a = rank[i] + step
                while 0 <= a < n and abs(axis[srt[a]] - axis[i]) < h:
                    j = srt[a]
                    if j > i:
                        dx = px[j] - px[i]
                        dy = py[j] - py[i]
                        if np.sqrt(dx * dx + dy * dy) < reach + radius[i] + radius[j]:
                            buf[got] = j
                            got += 1
                    a += step
        for a in range(1, got):  # ascending j (insertion sort: a handful per point)
            c = buf[a]
            z = a
            while z > 0 and buf[z - 1] > c:
                buf[z] = buf[z - 1]
                z -= 1
            buf[z] = c
        if m + got > cap:
            cap = 2 * cap + got
            grow_i = np.empty(cap, dtype=np.int64)
            grow_j = np.empty(cap, dtype=np.int64)
            grow_i[:m] = ii[:m]
            grow_j[:m] = jj[:m]
            ii = grow_i
            jj = grow_j
        for a in range(got):
            ii[m + a] = i
            jj[m + a] = buf[a]
        m += got
    return ii, jj, m


def _close_pairs(px, py, radius, reach):
    """:func:`_near_all` of one point set, as a (P, 2) array."""
    ii, jj, m = _near_all(px, py, radius, reach)
    out = np.empty((m, 2), dtype=np.int64)
    for a in range(m):
        out[a, 0] = ii[a]
        out[a, 1] = jj[a]
    return out


close_pairs_kernel = inline(_close_pairs)


@inline
def _knn_row(px, py, k, out):
    """out[i, :k]: the k nearest other points of each point, by (distance, index). Cells hold about
    (k + 1)/2 points, so the 3 × 3 cells around a point usually hold its k nearest; rings of
    cells are added until the k-th distance is below the ring's reach r·h (every point outside
    the rings examined is at least that far)."""
    n = px.shape[0]
    wx = px.max() - px.min()
    wy = py.max() - py.min()
    h = max(np.sqrt((k + 1) * wx * wy / (2.0 * n)), (k + 1) * max(wx, wy) / n)
    if not h > 0.0:
        h = 1.0
    nx, ny, cx, cy, start, items = _grid(px, py, h)
    if nx < 0:  # pragma: no cover - h is chosen for about N / (k + 1) cells
        nx, ny = 1, 1
        cx[:] = 0
        cy[:] = 0
        start = np.array([0, n], dtype=np.int64)
        items = np.arange(n)
    cand = np.empty(k, dtype=np.int64)  # the k nearest so far, sorted by (distance, index)
    cd = np.empty(k)
    rmax = max(nx, ny)
    for i in range(n):
        m = 0
        r = 0
        while True:
            for gx in range(cx[i] - r, cx[i] + r + 1):
                if gx < 0 or gx >= nx:
                    continue
                edge = gx == cx[i] - r or gx == cx[i] + r
                for gy in range(cy[i] - r, cy[i] + r + 1):
                    if gy < 0 or gy >= ny or not (edge or gy == cy[i] - r or gy == cy[i] + r):
                        continue
                    c = gx * ny + gy
                    for a in range(start[c], start[c + 1]):
                        j = items[a]
                        if j != i:
                            dx = px[j] - px[i]
                            dy = py[j] - py[i]
                            d = np.sqrt(dx * dx + dy * dy)
                            if m == k and (d > cd[k - 1] or (d == cd[k - 1] and j > cand[k - 1])):
                                continue  # the k best so far are all nearer
                            z = m if m < k else k - 1  # insertion by (distance, index)
                            while z > 0 and (cd[z - 1] > d or (cd[z - 1] == d and cand[z - 1] > j)):
                                cand[z] = cand[z - 1]
                                cd[z] = cd[z - 1]
                                z -= 1
                            cand[z] = j
                            cd[z] = d
                            m = min(m + 1, k)
            if (m >= k and cd[k - 1] < r * h) or r > rmax:
                break
            r += 1
        for a in range(k):
            out[i, a] = cand[a]


def _knn(pos, k, out):
    """``out`` (B, N, k): each point's k nearest other points of its row, by (distance, index)."""
    nb, n = pos.shape[0], pos.shape[1]
    for b in prange(nb):
        px = np.empty(n)
        py = np.empty(n)
        for i in range(n):
            px[i] = pos[b, i, 0]
            py[i] = pos[b, i, 1]
        _knn_row(px, py, k, out[b])


knn_kernel = kernel(_knn)


# ----------------------------------------------------------------------------- block fields


@straight
def _diag(b, p, kxx, kxy, kyy, blk, rbase, rdim):
    """Add the 2×2 block [[kxx, kxy], [kxy, kyy]] at robot p's own block J_pp."""
    base = rbase[p]
    d = rdim[p]
    blk[b, base] += kxx
    blk[b, base + 1] += kxy
    blk[b, base + d] += kxy
    blk[b, base + d + 1] += kyy


@straight
def _offd(b, p, q, kxx, kxy, kyy, blk, grp, loc, off, gdim):
    """Add the block at robots (p, q) of one group (the caller checked grp[p] == grp[q])."""
    g = grp[p]
    d = gdim[g]
    base = off[g] + 2 * loc[p] * d + 2 * loc[q]
    blk[b, base] += kxx
    blk[b, base + 1] += kxy
    blk[b, base + d] += kxy
    blk[b, base + d + 1] += kyy


@straight
def _pair_grad(b, i, j, gx, gy, grad):
    """The gradient of ψ(x_j − x_i): +g on j, −g on i."""
    grad[b, 2 * j] += gx
    grad[b, 2 * j + 1] += gy
    grad[b, 2 * i] -= gx
    grad[b, 2 * i + 1] -= gy


def _goal_blocks(pos, slots, w, r, vel, moving, val, grad, blk, rbase, rdim, grp, loc, off, gdim, grad_t):
    nb, n = pos.shape[0], pos.shape[1]
    for b in prange(nb):
        for i in range(n):
            v, gx, gy, hxx, hxy, hyy = _huber(
                pos[b, i, 0] - slots[b, i, 0], pos[b, i, 1] - slots[b, i, 1], r
            )
            wi = w[i]
            val[b] += wi * v
            grad[b, 2 * i] += wi * gx
            grad[b, 2 * i + 1] += wi * gy
            _diag(b, i, wi * hxx, wi * hxy, wi * hyy, blk, rbase, rdim)
            if moving:
                grad_t[b, 2 * i] -= wi * (hxx * vel[b, 0] + hxy * vel[b, 1])
                grad_t[b, 2 * i + 1] -= wi * (hxy * vel[b, 0] + hyy * vel[b, 1])


goal_blocks_kernel = kernel(_goal_blocks)


def _centroid_blocks(pos, wgt, target, k, r, vel, moving, val, grad, blk, rbase, rdim, grp, loc, off, gdim, gstart, members, grad_t):
    """``members`` lists the robots group by group (group g: members[gstart[g]:gstart[g + 1]])."""
    nb, n = pos.shape[0], pos.shape[1]
    ng = gstart.shape[0] - 1
    for b in prange(nb):
        cx = 0.0
        cy = 0.0
        for i in range(n):
            cx += wgt[i] * pos[b, i, 0]
            cy += wgt[i] * pos[b, i, 1]
        v, gx, gy, hxx, hxy, hyy = _huber(cx - target[b, 0], cy - target[b, 1], r)
        val[b] += k * v
        for i in range(n):
            grad[b, 2 * i] += k * wgt[i] * gx
            grad[b, 2 * i + 1] += k * wgt[i] * gy
        for g in range(ng):
            for a in range(gstart[g], gstart[g + 1]):
                i = members[a]
                for c in range(gstart[g], gstart[g + 1]):
                    j = members[c]
                    ww = k * wgt[i] * wgt[j]
                    if i == j:
                        _diag(b, i, ww * hxx, ww * hxy, ww * hyy, blk, rbase, rdim)
                    else:
                        _offd(b, i, j, ww * hxx, ww * hxy, ww * hyy, blk, grp, loc, off, gdim)
        if moving:
            tx = -k * (hxx * vel[b, 0] + hxy * vel[b, 1])
            ty = -k * (hxy * vel[b, 0] + hyy * vel[b, 1])
            for i in range(n):
                grad_t[b, 2 * i] += wgt[i] * tx
                grad_t[b, 2 * i + 1] += wgt[i] * ty


centroid_blocks_kernel = kernel(_centroid_blocks)


def _obstacle_blocks(dist, normal, rho, mask, radius, eta, d0, dmin, vel, moving, val, grad, blk, rbase, rdim, grp, loc, off, gdim, grad_t):
    nb, n, kk = dist.shape[0], dist.shape[1], dist.shape[2]
    for b in prange(nb):
        for i in range(n):
            for s in range(kk):
                if not mask[b, i, s]:
                    continue
                p0, p1, p2 = _firas(dist[b, i, s] - radius[i], eta, d0, dmin)
                if p0 == 0.0 and p1 == 0.0 and p2 == 0.0:
                    continue
                ux = normal[b, i, s, 0]
                uy = normal[b, i, s, 1]
                rr = rho[b, i, s]
                inv = 1.0 / rr if (np.isfinite(rr) and rr > 0.0) else 0.0
                c = p1 * inv
                val[b] += p0
                grad[b, 2 * i] += p1 * ux
                grad[b, 2 * i + 1] += p1 * uy
                hxx = p2 * ux * ux + c * (1.0 - ux * ux)
                hxy = p2 * ux * uy - c * ux * uy
                hyy = p2 * uy * uy + c * (1.0 - uy * uy)
                _diag(b, i, hxx, hxy, hyy, blk, rbase, rdim)
                if moving:
                    wx = vel[b, i, s, 0]
                    wy = vel[b, i, s, 1]
                    grad_t[b, 2 * i] -= hxx * wx + hxy * wy
                    grad_t[b, 2 * i + 1] -= hxy * wx + hyy * wy


obstacle_blocks_kernel = kernel(_obstacle_blocks)


def _displacement_blocks(pos, edges, offsets, weights, scale, rotation, val, grad, blk, rbase, rdim, grp, loc, off, gdim):
    nb = pos.shape[0]
    ne = edges.shape[0]
    for b in prange(nb):
        c = np.cos(rotation[b])
        s = np.sin(rotation[b])
        for e in range(ne):
            i = edges[e, 0]
            j = edges[e, 1]
            ox = offsets[b, e, 0]
            oy = offsets[b, e, 1]
            tx = scale[b] * (c * ox - s * oy)
            ty = scale[b] * (s * ox + c * oy)
            rx = pos[b, j, 0] - pos[b, i, 0] - tx
            ry = pos[b, j, 1] - pos[b, i, 1] - ty
            w = weights[b, e]
            val[b] += 0.5 * w * (rx * rx + ry * ry)
            _pair_grad(b, i, j, w * rx, w * ry, grad)
            _diag(b, i, w, 0.0, w, blk, rbase, rdim)
            _diag(b, j, w, 0.0, w, blk, rbase, rdim)
            if grp[i] == grp[j]:
                _offd(b, i, j, -w, 0.0, -w, blk, grp, loc, off, gdim)
                _offd(b, j, i, -w, 0.0, -w, blk, grp, loc, off, gdim)


displacement_blocks_kernel = kernel(_displacement_blocks)


def _distance_blocks(pos, edges, distances, weights, val, grad, blk, rbase, rdim, grp, loc, off, gdim):
    nb = pos.shape[0]
    ne = edges.shape[0]
    for b in prange(nb):
        for e in range(ne):
            i = edges[e, 0]
            j = edges[e, 1]
            ex = pos[b, j, 0] - pos[b, i, 0]
            ey = pos[b, j, 1] - pos[b, i, 1]
            d = distances[b, e]
            w = weights[b, e]
            q = ex * ex + ey * ey - d * d
            val[b] += 0.25 * w * q * q
            kxx = w * (q + 2.0 * ex * ex)
            kxy = w * 2.0 * ex * ey
            kyy = w * (q + 2.0 * ey * ey)
            _pair_grad(b, i, j, w * q * ex, w * q * ey, grad)
            _diag(b, i, kxx, kxy, kyy, blk, rbase, rdim)
            _diag(b, j, kxx, kxy, kyy, blk, rbase, rdim)
            if grp[i] == grp[j]:
                _offd(b, i, j, -kxx, -kxy, -kyy, blk, grp, loc, off, gdim)
                _offd(b, j, i, -kxx, -kxy, -kyy, blk, grp, loc, off, gdim)


distance_blocks_kernel = kernel(_distance_blocks)


def _repulsion_blocks(pos, pairs, all_pairs, radius, eta, d0, dmin, val, grad, blk, rbase, rdim, grp, loc, off, gdim):
    """FIRAS robot repulsion into the group blocks. With ``all_pairs`` the candidate pairs come
    from the grid (cell d0 + 2 r_max: every pair within reach of each other lies in adjacent
    cells), visited in lexicographic order, which is the order of the dense kernel's pair list
    over the pairs that contribute; otherwise the given ``pairs`` (E, 2) in their order."""
    nb, n = pos.shape[0], pos.shape[1]
    for b in prange(nb):
        px = np.empty(n)
        py = np.empty(n)
        for i in range(n):
            px[i] = pos[b, i, 0]
            py[i] = pos[b, i, 1]
        if all_pairs:  # a margin over d0: the FIRAS term itself decides which pairs count
            ii, jj, ne = _near_all(px, py, radius, d0 * (1.0 + 1e-9) + 1e-12)
        else:
            ne = pairs.shape[0]
            ii = np.ascontiguousarray(pairs[:, 0])
            jj = np.ascontiguousarray(pairs[:, 1])
        for e in range(ne):
            i = ii[e]
            j = jj[e]
            ex = px[j] - px[i]
            ey = py[j] - py[i]
            dist = np.sqrt(ex * ex + ey * ey)
            p0, p1, p2 = _firas(dist - radius[i] - radius[j], eta, d0, dmin)
            if p0 == 0.0 and p1 == 0.0 and p2 == 0.0:
                continue
            safe = dist if dist > 0.0 else 1.0
            ux = ex / safe
            uy = ey / safe
            c = p1 / safe
            val[b] += p0
            kxx = p2 * ux * ux + c * (1.0 - ux * ux)
            kxy = (p2 - c) * ux * uy
            kyy = p2 * uy * uy + c * (1.0 - uy * uy)
            _pair_grad(b, i, j, p1 * ux, p1 * uy, grad)
            _diag(b, i, kxx, kxy, kyy, blk, rbase, rdim)
            _diag(b, j, kxx, kxy, kyy, blk, rbase, rdim)
            if grp[i] == grp[j]:
                _offd(b, i, j, -kxx, -kxy, -kyy, blk, grp, loc, off, gdim)
                _offd(b, j, i, -kxx, -kxy, -kyy, blk, grp, loc, off, gdim)


repulsion_blocks_kernel = kernel(_repulsion_blocks)


# ----------------------------------------------------------------------------- span of free robots


def _span_free(grad, blk, robots, boff, mass, mu_floor, tau, grad_t, has_gt, want_modes, h, mu, modes):
    """Step 3 for free robots (a group of one, T = I) in closed form: the pencil (J_ii, m_i I) of
    robot ``robots[r]``, J_ii at ``blk[b, boff[r]:boff[r] + 4]``, has the eigenvalues
    mid ∓ rad of J_ii/m_i and the rotation by θ = ½ atan2(2 J_xy, J_xx − J_yy) as eigenvectors;
    h_i = −Σ_j v_j (v_jᵀ q_i) / (m_i max(|μ_j|, floor)), q = g/τ + ∂g/∂t. ``mu`` (B, R, 2)
    ascending, ``modes`` (B, R, 2, 2) the M-orthonormal modes U = W/√m_i (when ``want_modes``)."""
    nb = grad.shape[0]
    nr = robots.shape[0]
    for b in prange(nb):
        for r in range(nr):
            i = robots[r]
            base = boff[r]
            m = mass[i]
            a = blk[b, base] / m
            c = blk[b, base + 3] / m
            o = 0.5 * (blk[b, base + 1] + blk[b, base + 2]) / m
            mid = 0.5 * (a + c)
            rad = np.hypot(0.5 * (a - c), o)
            lo = mid - rad
            hi = mid + rad
            if o == 0.0:  # axis-aligned: keep the axes, smaller eigenvalue first
                if a <= c:
                    c0, s0 = 1.0, 0.0
                else:
                    c0, s0 = 0.0, 1.0
            else:
                th = 0.5 * np.arctan2(2.0 * o, a - c)  # the direction of the larger eigenvalue
                c0 = -np.sin(th)
                s0 = np.cos(th)
            # v_lo = (c0, s0), v_hi = (s0, −c0)
            qx = grad[b, 2 * i] / tau
            qy = grad[b, 2 * i + 1] / tau
            if has_gt:
                qx += grad_t[b, 2 * i]
                qy += grad_t[b, 2 * i + 1]
            alo = abs(lo)
            ahi = abs(hi)
            flo = 1.0 / (m * (alo if alo > mu_floor else mu_floor))
            fhi = 1.0 / (m * (ahi if ahi > mu_floor else mu_floor))
            plo = (c0 * qx + s0 * qy) * flo
            phi = (s0 * qx - c0 * qy) * fhi
            h[b, 2 * i] = -(c0 * plo + s0 * phi)
            h[b, 2 * i + 1] = -(s0 * plo - c0 * phi)
            mu[b, r, 0] = lo
            mu[b, r, 1] = hi
            if want_modes:
                sm = 1.0 / np.sqrt(m)
                modes[b, r, 0, 0] = c0 * sm
                modes[b, r, 1, 0] = s0 * sm
                modes[b, r, 0, 1] = s0 * sm
                modes[b, r, 1, 1] = -c0 * sm


span_free_kernel = kernel(_span_free)
