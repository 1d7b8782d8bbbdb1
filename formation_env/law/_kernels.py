"""numba kernels of the field terms and the span direction (see :mod:`formation_env._jit`).

Every field kernel *adds* its term into accumulators ``val`` (B,), ``grad`` (B, n) and
``hess`` (B, n, n) (and ``grad_t`` (B, n) for moving targets), with the formulas of the
numpy terms in :mod:`formation_env.law.fields`; the span kernel is
:func:`formation_env.law.span.span_direction` without a tangent basis.
"""

from __future__ import annotations

import numpy as np

from formation_env._jit import chunk, inline, kernel, prange


@inline
def _firas(d, eta, d0, dmin):
    if d >= d0:
        return 0.0, 0.0, 0.0
    de = d if d > dmin else dmin
    q = 1.0 / de - 1.0 / d0
    p0 = 0.5 * eta * q * q
    p1 = -eta * q / de**2
    p2 = eta * (1.0 / de**4 + 2.0 * q / de**3)
    dd = d - dmin if d < dmin else 0.0
    return p0 + p1 * dd + 0.5 * p2 * dd * dd, p1 + p2 * dd, p2


@inline
def _huber(ex, ey, r):
    """value, gradient (2), Hessian (xx, xy, yy) of ½|e|² or Huber beyond r (r <= 0: quadratic)."""
    sq = ex * ex + ey * ey
    if r > 0.0:
        norm = np.sqrt(sq)
        if norm > r:
            ux = ex / norm
            uy = ey / norm
            c = r / norm
            return (
                r * (norm - 0.5 * r),
                r * ux,
                r * uy,
                c * (1.0 - ux * ux),
                -c * ux * uy,
                c * (1.0 - uy * uy),
            )
    return 0.5 * sq, ex, ey, 1.0, 0.0, 1.0


@inline
def _add_block(b, p, q, kxx, kxy, kyy, hess):
    hess[b, 2 * p, 2 * q] += kxx
    hess[b, 2 * p, 2 * q + 1] += kxy
    hess[b, 2 * p + 1, 2 * q] += kxy
    hess[b, 2 * p + 1, 2 * q + 1] += kyy


@inline
def _add_pair(b, i, j, gx, gy, kxx, kxy, kyy, grad, hess):
    """Add ψ(x_j − x_i) with gradient g and Hessian k (per edge) into row b."""
    grad[b, 2 * j] += gx
    grad[b, 2 * j + 1] += gy
    grad[b, 2 * i] -= gx
    grad[b, 2 * i + 1] -= gy
    _add_block(b, i, i, kxx, kxy, kyy, hess)
    _add_block(b, j, j, kxx, kxy, kyy, hess)
    _add_block(b, i, j, -kxx, -kxy, -kyy, hess)
    _add_block(b, j, i, -kxx, -kxy, -kyy, hess)


def _goal(pos, slots, w, r, vel, moving, val, grad, hess, grad_t):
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
            hess[b, 2 * i, 2 * i] += wi * hxx
            hess[b, 2 * i, 2 * i + 1] += wi * hxy
            hess[b, 2 * i + 1, 2 * i] += wi * hxy
            hess[b, 2 * i + 1, 2 * i + 1] += wi * hyy
            if moving:
                grad_t[b, 2 * i] -= wi * (hxx * vel[b, 0] + hxy * vel[b, 1])
                grad_t[b, 2 * i + 1] -= wi * (hxy * vel[b, 0] + hyy * vel[b, 1])


goal_kernel = kernel(_goal)


def _centroid(pos, wgt, target, k, r, vel, moving, val, grad, hess, grad_t):
    nb, n = pos.shape[0], pos.shape[1]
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
            for j in range(n):
                ww = k * wgt[i] * wgt[j]
                hess[b, 2 * i, 2 * j] += ww * hxx
                hess[b, 2 * i, 2 * j + 1] += ww * hxy
                hess[b, 2 * i + 1, 2 * j] += ww * hxy
                hess[b, 2 * i + 1, 2 * j + 1] += ww * hyy
        if moving:
            tx = -k * (hxx * vel[b, 0] + hxy * vel[b, 1])
            ty = -k * (hxy * vel[b, 0] + hyy * vel[b, 1])
            for i in range(n):
                grad_t[b, 2 * i] += wgt[i] * tx
                grad_t[b, 2 * i + 1] += wgt[i] * ty


centroid_kernel = kernel(_centroid)


def _obstacle(dist, normal, rho, mask, radius, eta, d0, dmin, vel, moving, val, grad, hess, grad_t):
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
                hess[b, 2 * i, 2 * i] += hxx
                hess[b, 2 * i, 2 * i + 1] += hxy
                hess[b, 2 * i + 1, 2 * i] += hxy
                hess[b, 2 * i + 1, 2 * i + 1] += hyy
                if moving:  # φ(x − s(t)): ∂g/∂t = −∇²φ ṡ
                    wx = vel[b, i, s, 0]
                    wy = vel[b, i, s, 1]
                    grad_t[b, 2 * i] -= hxx * wx + hxy * wy
                    grad_t[b, 2 * i + 1] -= hxy * wx + hyy * wy


obstacle_kernel = kernel(_obstacle)


def _displacement(pos, edges, offsets, weights, scale, rotation, val, grad, hess):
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
            _add_pair(b, i, j, w * rx, w * ry, w, 0.0, w, grad, hess)


displacement_kernel = kernel(_displacement)


def _distance(pos, edges, distances, weights, val, grad, hess):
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
            _add_pair(
                b,
                i,
                j,
                w * q * ex,
                w * q * ey,
                w * (q + 2.0 * ex * ex),
                w * 2.0 * ex * ey,
                w * (q + 2.0 * ey * ey),
                grad,
                hess,
            )


distance_kernel = kernel(_distance)


def _repulsion(pos, pairs, radius, eta, d0, dmin, val, grad, hess):
    nb = pos.shape[0]
    ne = pairs.shape[0]
    for b in prange(nb):
        for e in range(ne):
            i = pairs[e, 0]
            j = pairs[e, 1]
            ex = pos[b, j, 0] - pos[b, i, 0]
            ey = pos[b, j, 1] - pos[b, i, 1]
            dist = np.sqrt(ex * ex + ey * ey)
            p0, p1, p2 = _firas(dist - radius[i] - radius[j], eta, d0, dmin)
            if p0 == 0.0 and p1 == 0.0 and p2 == 0.0:
                continue
            safe = dist if dist > 0.0 else 1.0
            ux = ex / safe
            uy = ey / safe
            c = p1 / safe
            val[b] += p0
            _add_pair(
                b,
                i,
                j,
                p1 * ux,
                p1 * uy,
                p2 * ux * ux + c * (1.0 - ux * ux),
                (p2 - c) * ux * uy,
                p2 * uy * uy + c * (1.0 - uy * uy),
                grad,
                hess,
            )


repulsion_kernel = kernel(_repulsion)


@inline
def _sym_eig_t(A, d, W, e):
    """:func:`_sym_eig` with the eigenvectors as the *rows* of ``W`` (W = Vᵀ): the same
    floating-point operations in the same order (bit-identical results), with every inner loop
    running along contiguous memory, so the QL rotations and the Householder updates vectorise."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            W[j, i] = A[i, j]
    for j in range(n):
        d[j] = W[j, n - 1]
    # tred2
    for i in range(n - 1, 0, -1):
        scale = 0.0
        h = 0.0
        for k in range(i):
            scale += abs(d[k])
        if scale == 0.0:
            e[i] = d[i - 1]
            for j in range(i):
                d[j] = W[j, i - 1]
                W[j, i] = 0.0
                W[i, j] = 0.0
        else:
            for k in range(i):
                d[k] /= scale
                h += d[k] * d[k]
            f = d[i - 1]
            g = np.sqrt(h)
            if f > 0:
                g = -g
            e[i] = scale * g
            h = h - f * g
            d[i - 1] = f - g
            for j in range(i):
                e[j] = 0.0
            for j in range(i):
                f = d[j]
                W[i, j] = f
                g = e[j] + W[j, j] * f
                for k in range(j + 1, i):
                    g += W[j, k] * d[k]
                    e[k] += W[j, k] * f
                e[j] = g
            f = 0.0
            for j in range(i):
                e[j] /= h
                f += e[j] * d[j]
            hh = f / (h + h)
            for j in range(i):
                e[j] -= hh * d[j]
            for j in range(i):
                f = d[j]
                g = e[j]
                for k in range(j, i):
                    W[j, k] -= f * e[k] + g * d[k]
                d[j] = W[j, i - 1]
                W[j, i] = 0.0
        d[i] = h
    for i in range(n - 1):
        W[i, n - 1] = W[i, i]
        W[i, i] = 1.0
        h = d[i + 1]
        if h != 0.0:
            for k in range(i + 1):
                d[k] = W[i + 1, k] / h
            for j in range(i + 1):
                g = 0.0
                for k in range(i + 1):
                    g += W[i + 1, k] * W[j, k]
                for k in range(i + 1):
                    W[j, k] -= g * d[k]
        for k in range(i + 1):
            W[i + 1, k] = 0.0
    for j in range(n):
        d[j] = W[j, n - 1]
        W[j, n - 1] = 0.0
    W[n - 1, n - 1] = 1.0
    e[0] = 0.0
    # tql2
    for i in range(1, n):
        e[i - 1] = e[i]
    e[n - 1] = 0.0
    f = 0.0
    tst1 = 0.0
    eps = 2.0**-52
    for l in range(n):
        tst1 = max(tst1, abs(d[l]) + abs(e[l]))
        m = l
        while m < n:
            if abs(e[m]) <= eps * tst1:
                break
            m += 1
        if m > l:
            for _ in range(64):  # converges in 1–3 iterations per eigenvalue in practice
                g = d[l]
                p = (d[l + 1] - g) / (2.0 * e[l])
                r = np.hypot(p, 1.0)
                if p < 0:
                    r = -r
                d[l] = e[l] / (p + r)
                d[l + 1] = e[l] * (p + r)
                dl1 = d[l + 1]
                h = g - d[l]
                for i in range(l + 2, n):
                    d[i] -= h
                f += h
                p = d[m]
                c = 1.0
                c2 = c
                c3 = c
                el1 = e[l + 1]
                s = 0.0
                s2 = 0.0
                for i in range(m - 1, l - 1, -1):
                    c3 = c2
                    c2 = c
                    s2 = s
                    g = c * e[i]
                    h = c * p
                    r = np.hypot(p, e[i])
                    e[i + 1] = s * r
                    s = e[i] / r
                    c = p / r
                    p = c * d[i] - s * g
                    d[i + 1] = h + s * (c * g + s * d[i])
                    for k in range(n):
                        h = W[i + 1, k]
                        W[i + 1, k] = s * W[i, k] + c * h
                        W[i, k] = c * W[i, k] - s * h
                p = -s * s2 * c3 * el1 * e[l] / dl1
                e[l] = s * p
                d[l] = c * p
                if not (abs(e[l]) > eps * tst1):
                    break
        d[l] = d[l] + f
        e[l] = 0.0
    # sort ascending
    for i in range(n - 1):
        k = i
        p = d[i]
        for j in range(i + 1, n):
            if d[j] < p:
                k = j
                p = d[j]
        if k != i:
            d[k] = d[i]
            d[i] = p
            for j in range(n):
                p = W[i, j]
                W[i, j] = W[k, j]
                W[k, j] = p



@inline
def _sym_eig(A, d, V, e):
    """Eigenvalues ``d`` (n,) ascending and orthonormal eigenvectors ``V`` (n, n, columns) of the
    symmetric ``A`` (n, n, read only); ``e`` (n,) is work space.

    Householder tridiagonalisation and the implicit QL method with shifts: the ``tred2`` and
    ``tql2`` routines of EISPACK as given in JAMA (public domain), with an iteration cap.
    Written out rather than calling LAPACK: for the small matrices of a team it is faster
    than numba's ``np.linalg.eigh`` (no workspace queries or copies) and needs no SciPy.
    """
    n = A.shape[0]
    w = np.empty((n, n))
    _sym_eig_t(A, d, w, e)
    for i in range(n):
        for j in range(n):
            V[i, j] = w[j, i]


@inline
def _span_row(b, grad, hess, mc, mu_floor, tau, grad_t, has_gt, want_modes, h, mu, modes, s, c, lam, wt, e, coef):
    """One row of :func:`_span` (``s``, ``c``, ``lam``, ``wt``, ``e``, ``coef``: scratch, every
    entry written before it is read)."""
    n = grad.shape[1]
    mrow = mc[b] if mc.shape[0] > 1 else mc[0]  # masses per env, or one row for all
    for a in range(n):
        s[a] = 1.0 / np.sqrt(mrow[a])
    for a in range(n):
        for k in range(n):
            c[a, k] = 0.5 * (s[a] * hess[b, a, k] * s[k] + s[k] * hess[b, k, a] * s[a])
    _sym_eig_t(c, lam, wt, e)  # eigenvectors as the rows of wt
    for m in range(n):
        mu[b, m] = lam[m]
    for m in range(n):
        acc = 0.0
        for a in range(n):
            q = grad[b, a] / tau
            if has_gt:
                q += grad_t[b, a]
            acc += s[a] * wt[m, a] * q
        am = abs(lam[m])
        coef[m] = acc / (am if am > mu_floor else mu_floor)
    for a in range(n):
        acc = 0.0
        for m in range(n):
            acc += wt[m, a] * coef[m]
        h[b, a] = -s[a] * acc
    if want_modes:
        for a in range(n):
            for m in range(n):
                modes[b, a, m] = s[a] * wt[m, a]


def _span(grad, hess, mc, mu_floor, tau, grad_t, has_gt, want_modes, h, mu, modes, nchunk):
    """h = −U diag(1/max(|μ|, floor)) Uᵀ q for the pencil (J, M), U = M^(−1/2) W M-orthonormal
    (T = I); the modes U into ``modes`` (B, n, n) when ``want_modes``. Rows in ``nchunk``
    chunks (:func:`formation_env._jit.nchunk`), one set of scratch buffers each."""
    nb, n = grad.shape[0], grad.shape[1]
    for ch in prange(nchunk):
        r0, r1 = chunk(ch, nchunk, nb)
        s = np.empty(n)
        c = np.empty((n, n))
        lam = np.empty(n)
        wt = np.empty((n, n))
        e = np.empty(n)
        coef = np.empty(n)
        for b in range(r0, r1):
            _span_row(b, grad, hess, mc, mu_floor, tau, grad_t, has_gt, want_modes, h, mu, modes, s, c, lam, wt, e, coef)


span_kernel = kernel(_span)


@inline
def _block_curvature_row(b, hess, mass, out):
    """One row of :func:`_block_curvature`."""
    for i in range(out.shape[1]):
        a = hess[b, 2 * i, 2 * i] / mass[i]
        c = hess[b, 2 * i + 1, 2 * i + 1] / mass[i]
        off = 0.5 * (hess[b, 2 * i, 2 * i + 1] / mass[i] + hess[b, 2 * i + 1, 2 * i] / mass[i])
        mid = 0.5 * (a + c)
        rad = np.hypot(0.5 * (a - c), off)
        out[b, i, 0] = mid - rad
        out[b, i, 1] = mid + rad


def _block_curvature(hess, mass, out):
    """Ascending eigenvalues (B, N, 2) of each robot's own block M_i⁻¹ J_ii (closed form)."""
    for b in prange(out.shape[0]):
        _block_curvature_row(b, hess, mass, out)


block_curvature_kernel = kernel(_block_curvature)


def _free_stage(h, lam, has_lam, vel, has_vel, vmax, dt, pos, q, vel_des, vel_out, sat, pos_out):
    """One Euler step of an unconstrained team of holonomic robots (steps 4, 6, 7 of the law):
    v_des = λ h (or the velocity action), v = v_des saturated at each robot's v_max (all robots at
    the smallest factor where per-robot factors would turn descent, qᵀv ≤ 0, into ascent),
    x' = x + dt v. The numpy reference is the general path of ``step._law_step``."""
    nb, n = h.shape[0], h.shape[1]
    for b in prange(nb):
        before = 0.0
        after = 0.0
        smin = 1.0
        for i in range(n):
            bx = vel[b, i, 0] if has_vel else h[b, i, 0]
            by = vel[b, i, 1] if has_vel else h[b, i, 1]
            if has_lam:
                vx = lam[b, i, 0, 0] * bx + lam[b, i, 0, 1] * by
                vy = lam[b, i, 1, 0] * bx + lam[b, i, 1, 1] * by
            else:
                vx = bx
                vy = by
            vel_des[b, i, 0] = vx
            vel_des[b, i, 1] = vy
            speed = np.hypot(vx, vy)
            s = vmax[i] / (speed if speed > 0.0 else 1.0) if speed > vmax[i] else 1.0
            sat[b, i] = s
            smin = min(smin, s)
            qv = q[b, 2 * i] * vx + q[b, 2 * i + 1] * vy
            before += qv
            after += s * qv
        if before <= 0.0 and after > 0.0:
            for i in range(n):
                sat[b, i] = smin
        for i in range(n):
            s = sat[b, i]
            vx = vel_des[b, i, 0] * s
            vy = vel_des[b, i, 1] * s
            vel_out[b, i, 0] = vx
            vel_out[b, i, 1] = vy
            pos_out[b, i, 0] = pos[b, i, 0] + dt * vx
            pos_out[b, i, 1] = pos[b, i, 1] + dt * vy


free_stage_kernel = kernel(_free_stage)


def _lambda_from_actions(actions, sigma_max, alpha_max, lam):
    """λ_i = σ_i R(α_i) from actions in [-1, 1] (clipped): σ = 1 + a0 (σ_max − 1) for a0 ≥ 0,
    else 1 + a0; α = a1 α_max (DESIGN §6). Reference: ``FormationCore.decode`` and
    ``lambda_blocks``."""
    nb, n = actions.shape[0], actions.shape[1]
    for b in prange(nb):
        for i in range(n):
            a0 = min(max(actions[b, i, 0], -1.0), 1.0)
            a1 = min(max(actions[b, i, 1], -1.0), 1.0)
            sigma = 1.0 + a0 * (sigma_max - 1.0) if a0 >= 0 else 1.0 + a0
            angle = a1 * alpha_max
            c = sigma * np.cos(angle)
            s = sigma * np.sin(angle)
            lam[b, i, 0, 0] = c
            lam[b, i, 0, 1] = -s
            lam[b, i, 1, 0] = s
            lam[b, i, 1, 1] = c


lambda_kernel = kernel(_lambda_from_actions)
