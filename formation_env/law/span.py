"""The span law (paper eq. 12, 18, 19.a; DESIGN §4 steps 2–3).

The paper's span solutions of (J(φ) + l M) Ẋ = 0 (eq. 12) are the modes of the symmetric
pencil (J, M): J v_j = μ_j M v_j, with l_j = −μ_j. On the manifold of the holonomic
constraints c(X) = 0 (eq. 19.a, Δ H = 0) the second-order model of φ is the pencil
(J_T, M_T) = (Tᵀ (J − Σ_k ν_k ∇²c_k) T, TᵀMT), T a basis of the tangent space null(Δ) and ν
the multipliers that hold the field's force, ν = (Δ M⁻¹ Δᵀ)⁺ Δ M⁻¹ g: the Σ ν_k ∇²c_k term is
the manifold's curvature (one robot on a circle of radius R, goal at distance D from the
centre: the tangent curvature is D/R, not 1). The field direction weights every mode by the
inverse of its curvature,

    h = −U diag(1 / max(|μ_j|, μ_floor)) Uᵀ (g / τ + ∂g/∂t),      U = T V, UᵀMU = I,

the saddle-free Newton step of φ on the constraint manifold, in the mass metric. A quadratic
well on the manifold is reached at rate 1/τ along every mode whatever its stiffness or the
manifold's curvature, and negative-curvature modes (near obstacles) are walked away from.

The tangent space, its dimension m and everything after are per batch row: a row at a
singular configuration (where the rank of Δ drops) gets the tangent space it has alone.
Arrays that hold modes are padded to the largest m of the batch: ``mu`` with NaN and the
mode matrix ``U`` with zero columns beyond a row's ``dim``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation_env import _jit
from formation_env.errors import ShapeError
from formation_env.law import _eig, _kernels
from formation_env.law._checks import as_float_array, check_positive

__all__ = ["Span", "span_direction", "span_modes", "tangent_basis"]


@dataclass(frozen=True)
class Span:
    """Steps 2–3 of the law at one state (arrays per batch row b).

    * ``h`` (B, n): the field direction.
    * ``mu`` (B, m): modal spectrum ascending (l_j = −μ_j), NaN beyond the row's ``dim``.
    * ``modes`` (B, n, m): U = T V, M-orthonormal modes (UᵀMU = I on the first ``dim``
      columns), zero columns beyond ``dim``; ``None`` when not computed (compiled T = I path
      without velocity rows).
    * ``dim`` (B,) int: the row's tangent dimension (the paper's 3N − d, here 2N − rank Δ).
    * ``field_multipliers`` (B, k): ν = (Δ M⁻¹ Δᵀ)⁺ Δ M⁻¹ g, the multipliers of the holonomic
      constraints that hold the field's force (the internal field eq. 19 solves for); (B, 0)
      without holonomic constraints.
    """

    h: np.ndarray
    mu: np.ndarray
    modes: np.ndarray | None
    dim: np.ndarray
    field_multipliers: np.ndarray

    def curvature(self, mu_floor: float) -> np.ndarray:
        """|μ_j| floored at ``mu_floor`` (B, m); 1 beyond a row's ``dim`` (padding, inert)."""
        return np.where(np.isnan(self.mu), 1.0, np.maximum(np.abs(np.nan_to_num(self.mu)), mu_floor))


def tangent_basis(jac: np.ndarray, *, rank_tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal bases of null(Δ) for the stacked holonomic Jacobian Δ (B, k, n), per row.

    Returns ``(T, dim)``: T (B, n, m) with m the largest tangent dimension of the batch and
    zero columns beyond each row's ``dim`` (B,). A row's rank counts the singular values above
    ``rank_tol`` times its largest one, so each row gets what it gets alone. Without rows
    (k = 0) T is the identity.
    """
    jac = as_float_array("tangent_basis: jac", jac, (None, None, None))
    b, k, n = jac.shape
    if k == 0:
        return np.broadcast_to(np.eye(n), (b, n, n)).copy(), np.full(b, n, dtype=np.int64)
    _, s, vh = np.linalg.svd(jac, full_matrices=True)
    rank = _row_rank(s, rank_tol)
    dim = n - rank
    t = np.zeros((b, n, int(dim.max(initial=0))))
    for r in np.unique(rank):
        rows = np.flatnonzero(rank == r)
        t[rows, :, : n - r] = vh[rows, r:, :].transpose(0, 2, 1)
    return t, dim.astype(np.int64)


def _row_rank(s: np.ndarray, rank_tol: float) -> np.ndarray:
    """Numerical rank (B,) of each row from its singular values s (B, min(k, n)), descending."""
    if s.shape[1] == 0:
        return np.zeros(s.shape[0], dtype=np.int64)
    top = s[:, :1]
    return np.sum(s > rank_tol * np.where(top > 0, top, 1.0), axis=-1).astype(np.int64)


def _coord_mass(mass: np.ndarray, b: int, n: int) -> np.ndarray:
    m = as_float_array("span_direction: mass", mass)
    if m.ndim == 1 and m.shape[0] * 2 == n:
        m = np.broadcast_to(m, (b, n // 2))
    elif not (m.ndim == 2 and m.shape == (b, n // 2)):
        raise ShapeError(
            f"span_direction: mass must have shape ({n // 2},) or ({b}, {n // 2}), got {m.shape}"
        )
    check_positive("span_direction: mass", m)
    return np.repeat(m, 2, axis=-1)


def _span_compiled(grad, hess, mc, mu_floor, tau, grad_t, want_modes=False):
    """The T = I case by the compiled kernel (inputs already checked): (h, mu, modes or None);
    above the eigensolver's crossover (:mod:`formation_env.law._eig`) by LAPACK."""
    b, n = grad.shape
    if _eig.use_lapack(n) and not want_modes:
        # the direction alone, without the modes (formation_env.law._eig.newton_direction); the
        # lower triangle of the scaled J is what LAPACK reads, so no symmetrisation is needed
        q = grad / tau if grad_t is None else grad / tau + grad_t
        mcb = np.broadcast_to(mc, (b, n))
        if np.all(mcb == 1.0):  # unit masses (the common case): M^(−½) J M^(−½) = J
            mu, h = _eig.newton_direction(hess, q, mu_floor)
            return h, mu, None
        s = 1.0 / np.sqrt(mcb)
        mu, h = _eig.newton_direction(s[:, :, None] * hess * s[:, None, :], s * q, mu_floor)
        return s * h, mu, None
    if _eig.use_lapack(n):
        mu, modes = _free_modes(hess, np.broadcast_to(mc, (b, n)), _eig.lapack_eigh)
        q = grad / tau if grad_t is None else grad / tau + grad_t
        h = _weighted(q, modes, np.maximum(np.abs(mu), mu_floor))
        return h, mu, (modes if want_modes else None)
    h = np.empty((b, n))
    mu = np.empty((b, n))
    modes = np.empty((b, n, n)) if want_modes else np.empty((1, 1, 1))
    gt = grad if grad_t is None else grad_t
    _jit.pick(_kernels.span_kernel, b)(
        grad, hess, mc, float(mu_floor), float(tau), gt, grad_t is not None, want_modes, h, mu, modes,
        _jit.nchunk(b),
    )
    return h, mu, (modes if want_modes else None)


def _weighted(q: np.ndarray, modes: np.ndarray, curv: np.ndarray) -> np.ndarray:
    """−U diag(1/curv) Uᵀ q (B, n)."""
    coef = np.einsum("bnm,bn->bm", modes, q) / curv
    return -np.einsum("bnm,bm->bn", modes, coef)


def _free_modes(hess: np.ndarray, mc: np.ndarray, eigh=np.linalg.eigh):
    """Modes of the pencil (J, M) in the whole space: μ (B, n) ascending, U (B, n, n), UᵀMU = I."""
    s = 1.0 / np.sqrt(mc)
    c = s[:, :, None] * hess * s[:, None, :]
    mu, w = eigh(0.5 * (c + c.transpose(0, 2, 1)))
    return mu, s[:, :, None] * w


def _reduced_modes(hess: np.ndarray, mc: np.ndarray, basis: np.ndarray, dim: np.ndarray):
    """Modes of the reduced pencil (ZᵀJZ, I) for M-orthonormal bases Z = ``basis`` (B, n, m)
    of the tangent spaces (ZᵀMZ = I on the first ``dim`` columns): μ (B, m) NaN-padded and
    U = Z W (B, n, m) zero-padded. Rows are processed in groups of equal ``dim``."""
    b, n, m = basis.shape
    mu = np.full((b, m), np.nan)
    modes = np.zeros((b, n, m))
    for d in np.unique(dim):
        d = int(d)
        if d == 0:
            continue
        rows = np.flatnonzero(dim == d)
        z = basis[rows, :, :d]
        jt = z.transpose(0, 2, 1) @ hess[rows] @ z
        lam, w = np.linalg.eigh(0.5 * (jt + jt.transpose(0, 2, 1)))
        mu[rows, :d] = lam
        modes[rows, :, :d] = z @ w
    return mu, modes


def _mass_scaled_tangent(jac: np.ndarray, mc: np.ndarray, grad: np.ndarray, rank_tol: float):
    """One SVD of Δ M^(−1/2) per row gives both the M-orthonormal tangent basis Z = M^(−1/2) N
    (N an orthonormal basis of null(Δ M^(−1/2))) and the field multipliers
    ν = (Δ M⁻¹ Δᵀ)⁺ Δ M⁻¹ g = U_r Σ_r⁻¹ V_rᵀ M^(−1/2) g. Returns (Z (B, n, m), dim (B,), ν (B, k))."""
    b, k, n = jac.shape
    inv_sqrt = 1.0 / np.sqrt(mc)
    c = jac * inv_sqrt[:, None, :]
    u, s, vh = np.linalg.svd(c, full_matrices=True)
    rank = _row_rank(s, rank_tol)
    dim = n - rank
    z = np.zeros((b, n, int(dim.max(initial=0))))
    nu = np.zeros((b, k))
    gs = grad * inv_sqrt
    kk = s.shape[1]
    for r in np.unique(rank):
        r = int(r)
        rows = np.flatnonzero(rank == r)
        z[rows, :, : n - r] = inv_sqrt[rows, :, None] * vh[rows, r:, :].transpose(0, 2, 1)
        if r:
            coef = np.einsum("brn,bn->br", vh[rows, :r, :], gs[rows]) / s[rows, :r]
            nu[rows] = np.einsum("bkr,br->bk", u[rows, :, :r], coef)
    del kk
    return z, dim.astype(np.int64), nu


def span_modes(
    grad: np.ndarray,
    hess: np.ndarray,
    mass: np.ndarray,
    *,
    constraint_jacobian: np.ndarray | None = None,
    constraint_hessian=None,
    mu_floor: float = 1e-2,
    tau: float = 1.0,
    grad_t: np.ndarray | None = None,
    rank_tol: float = 1e-9,
    check: bool = True,
) -> Span:
    """Steps 2–3 of the law: tangent spaces, field multipliers, the reduced pencil with the
    manifold's curvature, its modes and the field direction h (see :class:`Span`).

    Args:
        grad: g = ∇φ, (B, n).
        hess: J(φ) = ∇²φ, (B, n, n), symmetric.
        mass: robot masses (N,) or (B, N); M = diag(m_i I2).
        constraint_jacobian: Δ (B, k, n) of the holonomic constraints, or ``None``.
        constraint_hessian: ``weights (B, k) -> Σ_k w_k ∇²c_k (B, n, n)`` (the manifold's
            curvature; see ``HolonomicConstraint.weighted_hessian``), or a dense array
            (B, k, n, n); ``None`` for linear constraints.
        mu_floor: lower bound on |μ_j| (units of J/M), so flat modes stay bounded.
        tau: time constant; the field part of h is scaled by 1/τ.
        grad_t: ∂g/∂t (B, n) of time-dependent fields (moving goals and obstacles): adds the
            feed-forward −U|Λ|⁻¹Uᵀ ∂g/∂t that tracks a moving minimum.
        rank_tol: relative singular-value tolerance of the rank of Δ (per row).
        check: validate shapes and finiteness.
    """
    if check:
        grad = as_float_array("span_modes: grad", grad, (None, None))
        b, n = grad.shape
        if n % 2:
            raise ShapeError(
                f"span_modes: grad: the coordinate count n = {n} must be even (n = 2N, x and y per robot)"
            )
        hess = as_float_array("span_modes: hess", hess, (b, n, n))
        if grad_t is not None:
            grad_t = as_float_array("span_modes: grad_t", grad_t, (b, n))
        if constraint_jacobian is not None:
            constraint_jacobian = as_float_array(
                "span_modes: constraint_jacobian", constraint_jacobian, (b, None, n)
            )
        if not (np.isfinite(mu_floor) and mu_floor > 0):
            raise ShapeError(f"span_modes: mu_floor must be positive, got {mu_floor}")
        if not (np.isfinite(tau) and tau > 0):
            raise ShapeError(f"span_modes: tau must be positive, got {tau}")
    b, n = grad.shape
    mc = _coord_mass(mass, b, n)
    return _span_modes(grad, hess, mc, constraint_jacobian, constraint_hessian, mu_floor, tau, grad_t, rank_tol)


def _span_modes(grad, hess, mc, jac, con_hess, mu_floor, tau, grad_t, rank_tol) -> Span:
    """:func:`span_modes` on checked inputs; ``mc`` (B, n) the diagonal of M."""
    b, n = grad.shape
    q = grad / tau if grad_t is None else grad / tau + grad_t
    if jac is None or jac.shape[1] == 0:
        mu, modes = _free_modes(hess, mc)
        dim = np.full(b, n, dtype=np.int64)
        nu = np.zeros((b, 0))
    else:
        z, dim, nu = _mass_scaled_tangent(jac, mc, grad, rank_tol)
        curved = hess
        if con_hess is not None:
            if callable(con_hess):
                curved = hess - con_hess(nu)
            else:
                curved = hess - np.einsum("bk,bkmn->bmn", nu, con_hess)
        mu, modes = _reduced_modes(curved, mc, z, dim)
    curv = np.where(np.isnan(mu), 1.0, np.maximum(np.abs(np.nan_to_num(mu)), mu_floor))
    h = _weighted(q, modes, curv)
    return Span(h, mu, modes, dim, nu)


def span_direction(
    grad: np.ndarray,
    hess: np.ndarray,
    mass: np.ndarray,
    *,
    tangent: np.ndarray | None = None,
    tangent_dim: np.ndarray | None = None,
    mu_floor: float = 1e-2,
    tau: float = 1.0,
    grad_t: np.ndarray | None = None,
    check: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Field direction h (B, n) and modal spectrum μ (B, m) of the span law (eq. 18) for a
    given Hessian and tangent basis.

    Args:
        grad: g = ∇φ, (B, n).
        hess: the Hessian whose reduced pencil to use, (B, n, n), symmetric: J(φ), or
            J − Σ ν_k ∇²c_k on a curved constraint manifold (:func:`span_modes` builds it).
        mass: robot masses (N,) or (B, N); M = diag(m_i I2).
        tangent: basis T (B, n, m) of the tangent space of the holonomic constraints
            (any basis of the same subspace gives the same h); ``None`` for T = I.
        tangent_dim: (B,) the number of leading columns of ``tangent`` that are the row's
            basis (the rest is padding); default all m.
        mu_floor: lower bound on |μ_j| (units of J/M), so flat modes stay bounded.
        tau: time constant; the field part of h is scaled by 1/τ.
        grad_t: ∂g/∂t (B, n) for time-dependent fields: adds the feed-forward
            −T V |Λ|⁻¹ Vᵀ Tᵀ ∂g/∂t that tracks a moving minimum.
        check: validate shapes and finiteness.

    Returns:
        h (B, n) and μ (B, m) ascending (NaN beyond a row's ``tangent_dim``); l_j = −μ_j are
        the paper's constants of eq. (3). With no constraints and every μ_j ≥ μ_floor,
        h = −J⁻¹ g / τ exactly.
    """
    if check:
        grad = as_float_array("span_direction: grad", grad, (None, None))
        b, n = grad.shape
        if n % 2:
            raise ShapeError(
                f"span_direction: grad: the coordinate count n = {n} must be even (n = 2N, x and y per robot)"
            )
        hess = as_float_array("span_direction: hess", hess, (b, n, n))
        if grad_t is not None:
            grad_t = as_float_array("span_direction: grad_t", grad_t, (b, n))
        if tangent is not None:
            tangent = as_float_array("span_direction: tangent", tangent, (b, n, None))
        if not (np.isfinite(mu_floor) and mu_floor > 0):
            raise ShapeError(f"span_direction: mu_floor must be positive, got {mu_floor}")
        if not (np.isfinite(tau) and tau > 0):
            raise ShapeError(f"span_direction: tau must be positive, got {tau}")
    b, n = grad.shape
    mc = _coord_mass(mass, b, n)
    if tangent is None:
        if _jit.enabled():
            h, mu, _ = _span_compiled(grad, hess, mc, mu_floor, tau, grad_t)
            return h, mu
        return _span_modes(grad, hess, mc, None, None, mu_floor, tau, grad_t, 1e-9).h, _free_modes(hess, mc)[0]
    m = tangent.shape[2]
    dim = np.full(b, m, dtype=np.int64) if tangent_dim is None else np.asarray(tangent_dim, dtype=np.int64)
    if m == 0:
        return np.zeros((b, n)), np.zeros((b, 0))
    # an M-orthonormal basis of the same subspace per row: Z = T L⁻ᵀ with L Lᵀ = TᵀMT
    z = np.zeros_like(tangent)
    for d in np.unique(dim):
        d = int(d)
        if d == 0:
            continue
        rows = np.flatnonzero(dim == d)
        t = tangent[rows, :, :d]
        mt = np.einsum("bnm,bn,bnk->bmk", t, mc[rows], t)
        if check:
            ev = np.linalg.eigvalsh(mt)
            if np.any(ev[:, 0] <= 1e-12 * np.maximum(ev[:, -1], 1e-300)):
                raise ShapeError(
                    f"span_direction: tangent: the {d} columns must be linearly independent (a basis of the "
                    f"tangent space, m <= n = {n}); got a rank-deficient basis"
                )
        linv = np.linalg.inv(np.linalg.cholesky(mt))
        z[rows, :, :d] = t @ linv.transpose(0, 2, 1)
    q = grad / tau if grad_t is None else grad / tau + grad_t
    mu, modes = _reduced_modes(hess, mc, z, dim)
    curv = np.where(np.isnan(mu), 1.0, np.maximum(np.abs(np.nan_to_num(mu)), mu_floor))
    return _weighted(q, modes, curv), mu
