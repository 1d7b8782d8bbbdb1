"""numba kernels of the field terms and the span direction (see :mod:`formation_env._jit`).

Every field kernel *adds* its term into accumulators ``val`` (B,), ``grad`` (B, n) and
``hess`` (B, n, n) (and ``grad_t`` (B, n) for moving targets), with the formulas of the
numpy terms in :mod:`formation_env.law.fields`; the span kernel is
:func:`formation_env.law.span.span_direction` without a tangent basis.
"""

from __future__ import annotations

import numpy as np

from formation_env._jit import inline, kernel, prange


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


def _obstacle(dist, normal, rho, mask, radius, eta, d0, dmin, val, grad, hess):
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
                hess[b, 2 * i, 2 * i] += p2 * ux * ux + c * (1.0 - ux * ux)
                hxy = p2 * ux * uy - c * ux * uy
                hess[b, 2 * i, 2 * i + 1] += hxy
                hess[b, 2 * i + 1, 2 * i] += hxy
                hess[b, 2 * i + 1, 2 * i + 1] += p2 * uy * uy + c * (1.0 - uy * uy)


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


def _span(grad, hess, mc, mu_floor, tau, grad_t, has_gt, h, mu):
    """h = −V diag(1/max(|μ|, floor)) Vᵀ q for the pencil (J, M), V M-orthonormal (T = I)."""
    nb, n = grad.shape[0], grad.shape[1]
    for b in prange(nb):
        mb = b if mc.shape[0] > 1 else 0  # masses per env, or one row for all
        s = np.empty(n)
        for a in range(n):
            s[a] = 1.0 / np.sqrt(mc[mb, a])
        c = np.empty((n, n))
        for a in range(n):
            for k in range(n):
                c[a, k] = 0.5 * (s[a] * hess[b, a, k] * s[k] + s[k] * hess[b, k, a] * s[a])
        lam, w = np.linalg.eigh(c)
        for m in range(n):
            mu[b, m] = lam[m]
        coef = np.zeros(n)
        for m in range(n):
            acc = 0.0
            for a in range(n):
                q = grad[b, a] / tau
                if has_gt:
                    q += grad_t[b, a]
                acc += s[a] * w[a, m] * q
            am = abs(lam[m])
            coef[m] = acc / (am if am > mu_floor else mu_floor)
        for a in range(n):
            acc = 0.0
            for m in range(n):
                acc += w[a, m] * coef[m]
            h[b, a] = -s[a] * acc


span_kernel = kernel(_span)


def _block_curvature(hess, mass, out):
    """Ascending eigenvalues (B, N, 2) of each robot's own block M_i⁻¹ J_ii (closed form)."""
    nb, n = out.shape[0], out.shape[1]
    for b in prange(nb):
        for i in range(n):
            a = hess[b, 2 * i, 2 * i] / mass[i]
            c = hess[b, 2 * i + 1, 2 * i + 1] / mass[i]
            off = 0.5 * (hess[b, 2 * i, 2 * i + 1] / mass[i] + hess[b, 2 * i + 1, 2 * i] / mass[i])
            mid = 0.5 * (a + c)
            rad = np.hypot(0.5 * (a - c), off)
            out[b, i, 0] = mid - rad
            out[b, i, 1] = mid + rad


block_curvature_kernel = kernel(_block_curvature)
