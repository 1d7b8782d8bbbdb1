"""Least change under homogeneous quadratic velocity constraints (DESIGN §4 step 5), one row.

Solves, for one batch row,

    min_y ½ (y − y_d)ᵀ D (y − y_d)   s.t.   B y = 0,   yᵀ Q_k y = 0  (k = 1 … K),

with D > 0 diagonal (the step's metric in modal coordinates), B linear rows and Q_k symmetric
(equal speeds |v_i|² − |v_j|², parallel headings v_i × v_j). The linear rows are eliminated
(z = D^½ y = N s, N an orthonormal basis of null(B D^−½)), leaving
min ½‖s − a‖² subject to quadratic forms in s.

* One quadratic row: exact and global. By the S-lemma (a single quadratic constraint has no
  duality gap) the solution is p = a / (1 + ν θ) in the eigenbasis of the form, with ν in the
  interval where 1 + ν θ ≥ 0 and Σ θ p² = 0; ψ(ν) = Σ θ a²/(1 + ν θ)² is monotone there, so ν
  is found by bisection to machine precision, including the "hard case" where the root sits
  at an end of the interval (e.g. a robot asked to stand still paired by equal speeds with one
  asked to move: its velocity is then any vector of the right length along the end's
  eigenvector).
* Several quadratic rows: a globalised Newton method — an augmented Lagrangian whose inner
  problems are solved by trust-region Newton steps with the exact Hessian (which walk out of
  the saddle points where a row's gradient vanishes), polished by Newton on the KKT system,
  from several starts (the linear solution and each row's exact single-row solution); the
  best feasible result wins, and y = 0 (feasible for every homogeneous row) is the fallback.
"""

from __future__ import annotations

import numpy as np

_CLUSTER = 1e-12  # eigenvalues within this (relative) of the extreme one share its pole


def _null_basis(rows: np.ndarray, m: int, rcond: float) -> np.ndarray:
    """Orthonormal basis (m, m') of null(rows) (rows (k, m)), rank by relative tolerance."""
    if rows.shape[0] == 0:
        return np.eye(m)
    _, s, vh = np.linalg.svd(rows, full_matrices=True)
    top = s[0] if s.size and s[0] > 0 else 1.0
    rank = int(np.sum(s > rcond * top))
    return vh[rank:].T


def one_form(a: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, float, int]:
    """min ½‖p − a‖² s.t. Σ θ_i p_i² = 0 (θ: the form's eigenvalues); returns (p, ν, iters) with
    p (1 + ν θ) = a on every index outside a hard-case eigenspace."""
    scale = float(np.max(np.abs(theta), initial=0.0))
    if scale == 0.0:
        return a.copy(), 0.0, 0
    th = theta / scale
    pos, neg = th > _CLUSTER, th < -_CLUSTER
    if not np.any(pos) or not np.any(neg):  # semidefinite: every curved coordinate must vanish
        return np.where(pos | neg, 0.0, a), 0.0, 0
    psi0 = float(np.sum(th * a * a))
    if psi0 == 0.0:
        return a.copy(), 0.0, 0
    t_max, t_min = float(th.max()), float(th.min())
    lo, hi = -1.0 / t_max, -1.0 / t_min
    e_max = th >= t_max * (1.0 - 1e-9)
    e_min = th <= t_min * (1.0 - 1e-9)
    norm_a = float(np.sqrt(np.sum(a * a)))
    tiny = 1e-14 * max(norm_a, 1e-300)

    def psi(nu: float, skip: np.ndarray | None = None) -> float:
        den = 1.0 + nu * th
        if skip is not None:  # the skipped entries' denominators vanish at the end of the interval
            den = np.where(skip, 1.0, den)
        terms = th * a * a / (den * den)
        if skip is not None:
            terms = np.where(skip, 0.0, terms)
        return float(np.sum(terms))

    for end, e_set, t_end, sign in ((lo, e_max, t_max, 1.0), (hi, e_min, t_min, -1.0)):
        if np.sqrt(np.sum(a[e_set] ** 2)) > tiny:
            continue  # a real pole at this end: the root lies inside
        rest = psi(end, e_set)
        if sign * rest <= 0.0:  # ψ never reaches 0 inside: the hard case at this end
            p = np.where(e_set, 0.0, a / np.where(e_set, 1.0, 1.0 + end * th))
            first = int(np.flatnonzero(e_set)[0])
            p[first] = np.sqrt(max(-rest / t_end, 0.0))
            return p, end / scale, 0
    left, right = lo, hi
    iters = 0
    for _ in range(200):  # ψ decreasing on (lo, hi): positive left of the root
        mid = 0.5 * (left + right)
        if mid <= left or mid >= right:
            break
        iters += 1
        if psi(mid) > 0.0:
            left = mid
        else:
            right = mid
    nu = 0.5 * (left + right)
    return a / (1.0 + nu * th), nu / scale, iters


def _forms_in(basis_z: np.ndarray, d_isqrt: np.ndarray, forms: list[np.ndarray]) -> list[np.ndarray]:
    """Quadratic forms Q_k (m, m) in y as forms in s, with y = D^−½ N s."""
    out = []
    for q in forms:
        g = d_isqrt[:, None] * q * d_isqrt[None, :]
        f = basis_z.T @ g @ basis_z
        out.append(0.5 * (f + f.T))
    return out


def _tr_step(grad: np.ndarray, hess: np.ndarray, radius: float) -> np.ndarray:
    """Trust-region Newton step: min gᵀp + ½pᵀHp, ‖p‖ ≤ radius (exact, by eigendecomposition)."""
    lam, vec = np.linalg.eigh(hess)
    gq = vec.T @ grad
    if lam[0] > 0:
        p = -gq / lam
        if np.linalg.norm(p) <= radius:
            return vec @ p
    lo = max(0.0, -lam[0])

    def norm_at(sig: float) -> float:
        return float(np.linalg.norm(gq / (lam + sig)))

    if abs(gq[0]) <= 1e-14 * max(np.linalg.norm(gq), 1e-300):
        shift = lam + lo
        safe = np.where(np.abs(shift) > 1e-14 * max(abs(lam).max(), 1.0), shift, np.inf)
        p = -gq / safe
        gap = radius**2 - float(p @ p)
        if gap >= 0:  # the hard case: move along the softest eigenvector to the boundary
            p[0] += np.sqrt(gap)
            return vec @ p
    left = lo + 1e-300
    right = lo + 1.0
    while norm_at(right) > radius:
        right = lo + 2.0 * (right - lo)
    for _ in range(200):
        mid = 0.5 * (left + right)
        if norm_at(mid) > radius:
            left = mid
        else:
            right = mid
        if right - left <= 1e-15 * right:
            break
    return vec @ (-gq / (lam + right))


def _al_solve(a: np.ndarray, forms: list[np.ndarray], start: np.ndarray, tol: float) -> tuple[np.ndarray, int]:
    """Augmented-Lagrangian + trust-region Newton for min ½‖s − a‖² s.t. sᵀA_k s = 0."""
    s = start.copy()
    lam = np.zeros(len(forms))
    rho = 10.0
    iters = 0
    prev = np.inf
    for _outer in range(40):
        radius = max(1.0, float(np.linalg.norm(s)))
        for _inner in range(100):
            iters += 1
            r = np.array([s @ f @ s for f in forms])
            gr = np.stack([2.0 * f @ s for f in forms])  # (K, m)
            w = lam + rho * r
            g = (s - a) + gr.T @ w
            h = np.eye(len(s)) + sum(2.0 * wk * f for wk, f in zip(w, forms)) + rho * gr.T @ gr
            if np.linalg.norm(g) <= 1e-14 * max(1.0, np.linalg.norm(a)):
                break
            p = _tr_step(g, h, radius)

            def merit(x: np.ndarray, lam=lam, rho=rho) -> float:
                rr = np.array([x @ f @ x for f in forms])
                return 0.5 * float((x - a) @ (x - a)) + float(lam @ rr) + 0.5 * rho * float(rr @ rr)

            pred = -(g @ p + 0.5 * p @ h @ p)
            actual = merit(s) - merit(s + p)
            ratio = actual / pred if pred > 0 else -1.0
            if ratio > 0.1:
                s = s + p
            if ratio < 0.25:
                radius *= 0.25
            elif ratio > 0.75 and np.linalg.norm(p) >= 0.99 * radius:
                radius *= 2.0
            if radius < 1e-16 * max(1.0, np.linalg.norm(s)):
                break
        r = np.array([s @ f @ s for f in forms])
        viol = float(np.max(np.abs(r)))
        if viol <= tol:
            break
        lam = lam + rho * r
        if viol > 0.25 * prev:
            rho *= 10.0
        prev = viol
    return _kkt_polish(a, forms, s, lam + rho * np.array([s @ f @ s for f in forms])), iters


def _kkt_polish(a: np.ndarray, forms: list[np.ndarray], s: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Newton on the KKT system of min ½‖s − a‖² s.t. sᵀA_k s = 0, kept only if it helps."""
    m, k = len(s), len(forms)
    best = s
    best_viol = float(np.max(np.abs([s @ f @ s for f in forms])))
    for _ in range(8):
        r = np.array([s @ f @ s for f in forms])
        gr = np.stack([2.0 * f @ s for f in forms])
        lag = np.eye(m) + sum(2.0 * lk * f for lk, f in zip(lam, forms))
        kkt = np.block([[lag, gr.T], [gr, np.zeros((k, k))]])
        rhs = -np.concatenate([(s - a) + gr.T @ lam, r])
        step = np.linalg.lstsq(kkt, rhs, rcond=1e-13)[0]
        s, lam = s + step[:m], lam + step[m:]
        viol = float(np.max(np.abs([s @ f @ s for f in forms])))
        if viol < best_viol:
            best, best_viol = s, viol
    return best


def solve_row(
    y_des: np.ndarray,
    curvature: np.ndarray,
    lin_rows: np.ndarray,
    forms: list[np.ndarray],
    *,
    rcond: float = 1e-10,
    tol: float = 1e-13,
) -> tuple[np.ndarray, np.ndarray, int]:
    """One batch row: (y (m,), multipliers of the quadratic rows (K,), iterations).

    ``y_des`` (m,), ``curvature`` D (m,) > 0, ``lin_rows`` (k, m), ``forms`` K symmetric (m, m).
    The multiplier ν_k of row k is the one of yᵀQ_k y = 0 in D(y − y_d) + Bᵀλ + Σ 2ν_k Q_k y = 0.
    """
    m = y_des.shape[0]
    d_isqrt = 1.0 / np.sqrt(curvature)
    lin_z = lin_rows * d_isqrt[None, :]
    basis = _null_basis(lin_z, m, rcond)
    z_des = np.sqrt(curvature) * y_des
    a0 = basis.T @ z_des
    red = _forms_in(basis, d_isqrt, forms)
    if basis.shape[1] == 0:
        return np.zeros(m), np.zeros(len(forms)), 0
    if len(forms) == 1:
        theta, pvec = np.linalg.eigh(red[0])
        p, nu, iters = one_form(pvec.T @ a0, theta)
        s = pvec @ p
        mults = np.array([0.5 * nu])
    else:
        scale_r = max(1.0, float(a0 @ a0))
        tol_r = tol * scale_r
        cands = [np.zeros_like(a0)]
        iters = 0
        starts = [a0]
        for f in red:
            theta, pvec = np.linalg.eigh(f)
            starts.append(pvec @ one_form(pvec.T @ a0, theta)[0])
        for st in starts:
            s_k, it = _al_solve(a0, red, st, tol_r)
            iters += it
            cands.append(s_k)
        feas = [c for c in cands if max(abs(c @ f @ c) for f in red) <= 1e3 * tol_r]
        s = min(feas, key=lambda c: float((c - a0) @ (c - a0)))
        mults = _quadratic_multipliers(s, a0, red)
    y = d_isqrt * (basis @ s)
    return y, mults, iters


def _quadratic_multipliers(s: np.ndarray, a: np.ndarray, forms: list[np.ndarray]) -> np.ndarray:
    """Least-squares ν with (s − a) + Σ 2ν_k A_k s = 0 (0 where the rows' gradients vanish)."""
    gr = np.stack([2.0 * f @ s for f in forms], axis=1)
    if not np.any(gr):
        return np.zeros(len(forms))
    return np.linalg.lstsq(gr, -(s - a), rcond=1e-12)[0]
