"""The span law (paper eq. 12, 18, 19.a; DESIGN §4 steps 2–3).

The paper's span solutions of (J(φ) + l M) Ẋ = 0 (eq. 12) are the modes of the symmetric
pencil (J, M): J v_j = μ_j M v_j, with l_j = −μ_j. Restricted to the tangent space of the
holonomic constraints (eq. 19.a, Δ H = 0) with basis T, the pencil is (TᵀJT, TᵀMT). The
field direction weights every mode by the inverse of its curvature,

    h = −T V diag(1 / max(|μ_j|, μ_floor)) Vᵀ Tᵀ (g / τ + ∂g/∂t),

V M_T-orthonormal: the saddle-free Newton step of φ on the constraint manifold, in the
mass metric. A quadratic well is reached at rate 1/τ along every mode whatever its
stiffness, and negative-curvature modes (near obstacles) are walked away from.
"""

from __future__ import annotations

import numpy as np

from formation_env import _jit
from formation_env.errors import ShapeError
from formation_env.law import _kernels
from formation_env.law._checks import as_float_array, check_positive

__all__ = ["span_direction", "tangent_basis"]


def tangent_basis(jac: np.ndarray, *, rank_tol: float = 1e-9) -> np.ndarray | None:
    """Orthonormal basis T (B, n, m) of null(Δ) for the stacked holonomic Jacobian Δ (B, k, n).

    Returns ``None`` when there are no rows (T = I). The rank is counted with a relative
    singular-value tolerance; m = n − (largest rank in the batch), so every row of the batch
    shares one m (the paper's "3N − d" count, here 2N − d in the plane).
    """
    jac = as_float_array("tangent_basis: jac", jac, (None, None, None))
    return _tangent_basis(jac, rank_tol)


def _tangent_basis(jac: np.ndarray, rank_tol: float) -> np.ndarray | None:
    """:func:`tangent_basis` of an already checked float64 ``jac`` (B, k, n)."""
    if jac.shape[1] == 0:
        return None
    _, s, vh = np.linalg.svd(jac, full_matrices=True)
    scale = np.maximum(s[:, :1], 1.0)
    rank = int(np.max(np.sum(s > rank_tol * scale, axis=-1)))
    return np.ascontiguousarray(vh[:, rank:, :].transpose(0, 2, 1))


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


def _span_compiled(grad, hess, mc, mu_floor, tau, grad_t):
    """The T = I case of :func:`span_direction` by the compiled kernel (inputs already checked)."""
    b, n = grad.shape
    h = np.empty((b, n))
    mu = np.empty((b, n))
    gt = grad if grad_t is None else grad_t
    _jit.pick(_kernels.span_kernel, b)(
        grad, hess, mc, float(mu_floor), float(tau), gt, grad_t is not None, h, mu
    )
    return h, mu


def span_direction(
    grad: np.ndarray,
    hess: np.ndarray,
    mass: np.ndarray,
    *,
    tangent: np.ndarray | None = None,
    mu_floor: float = 1e-2,
    tau: float = 1.0,
    grad_t: np.ndarray | None = None,
    check: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Field direction h (B, n) and modal spectrum μ (B, m) of the span law (eq. 18).

    Args:
        grad: g = ∇φ, (B, n).
        hess: J(φ) = ∇²φ, (B, n, n), symmetric.
        mass: robot masses (N,) or (B, N); M = diag(m_i I2).
        tangent: basis T (B, n, m) of the tangent space of the holonomic constraints
            (any basis of the same subspace gives the same h); ``None`` for T = I.
        mu_floor: lower bound on |μ_j| (units of J/M), so flat modes stay bounded.
        tau: time constant; the field part of h is scaled by 1/τ.
        grad_t: ∂g/∂t (B, n) for time-dependent fields: adds the feed-forward
            −T V |Λ|⁻¹ Vᵀ Tᵀ ∂g/∂t that tracks a moving minimum.
        check: validate shapes and finiteness (the law step validates once and passes False).

    Returns:
        h (B, n) and μ (B, m) ascending; l_j = −μ_j are the paper's constants of eq. (3).
        With no constraints and every μ_j ≥ μ_floor, h = −J⁻¹ g / τ exactly.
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
    q = grad / tau if grad_t is None else grad / tau + grad_t
    if tangent is None and _jit.enabled():
        return _span_compiled(grad, hess, mc, mu_floor, tau, grad_t)
    if tangent is None:
        s = 1.0 / np.sqrt(mc)
        c = s[:, :, None] * hess * s[:, None, :]
        mu, w = np.linalg.eigh(0.5 * (c + c.transpose(0, 2, 1)))
        v = s[:, :, None] * w
    else:
        return _span_tangent(grad, hess, mc, tangent, mu_floor, q, check)
    coef = np.einsum("bnm,bn->bm", v, q) / np.maximum(np.abs(mu), mu_floor)
    h = -np.einsum("bnm,bm->bn", v, coef)
    return h, mu


def _span_tangent(grad, hess, mc, tangent, mu_floor, q, check=False):
    """The T ≠ I case of :func:`span_direction`; ``mc`` (B, n) C-contiguous, ``q`` = g/τ (+ ∂g/∂t)."""
    b, n = grad.shape
    m = tangent.shape[2]
    if m == 0:
        return np.zeros((b, n)), np.zeros((b, 0))
    mt = np.einsum("bnm,bn,bnk->bmk", tangent, mc, tangent)
    if check:
        ev = np.linalg.eigvalsh(mt)
        if np.any(ev[:, 0] <= 1e-12 * np.maximum(ev[:, -1], 1e-300)):
            raise ShapeError(
                f"span_direction: tangent: the {m} columns must be linearly independent (a basis of the "
                f"tangent space, m <= n = {n}); got a rank-deficient basis"
            )
    linv = np.linalg.inv(np.linalg.cholesky(mt))
    jt = tangent.transpose(0, 2, 1) @ hess @ tangent
    c = linv @ jt @ linv.transpose(0, 2, 1)
    mu, w = np.linalg.eigh(0.5 * (c + c.transpose(0, 2, 1)))
    v = tangent @ (linv.transpose(0, 2, 1) @ w)
    coef = np.einsum("bnm,bn->bm", v, q) / np.maximum(np.abs(mu), mu_floor)
    h = -np.einsum("bnm,bm->bn", v, coef)
    return h, mu
