"""Projections (DESIGN §4 steps 5 and 8).

* :func:`project_velocity`: the least change of a desired velocity that meets every
  velocity-level constraint at once, in the metric of the step (the saddle-free Newton metric
  of the span's modes; the mass metric M when no modes are given) — linear rows exactly,
  nonlinear (quadratic) rows to their true least-change solution — in the least-squares
  sense when rows are redundant or conflict. Its multipliers are the correction's forces.
* :func:`project_positions`: M-weighted Newton iterations back onto c(X) = 0, so holonomic
  constraints do not drift over long episodes.

Every correction is solved by one batched SVD of the mass-scaled rows C M^{-1/2}; rows whose
singular values fall under ``rcond`` times the largest are dropped (pseudo-inverse).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from formation_env.law.constraints import (
    HolonomicConstraint,
    VelocityConstraint,
    _holonomic_stack,
)

__all__ = ["PositionProjection", "VelocityProjection", "project_positions", "project_velocity"]


def _min_norm_correction(rows: np.ndarray, rhs: np.ndarray, inv_sqrt_m: np.ndarray, rcond: float):
    """Least M-norm dv with rows·dv = rhs (least squares if inconsistent); also ν = (C M⁻¹ Cᵀ)⁺ (−rhs).

    rows (B, k, n), rhs (B, k), inv_sqrt_m (B, n) or (1, n) (broadcast). Returns dv (B, n), nu (B, k).
    """
    c = rows * inv_sqrt_m[:, None, :]
    u, s, vh = np.linalg.svd(c, full_matrices=False)
    keep = s > rcond * np.maximum(s[:, :1], 1e-300)
    s_inv = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    ur = np.einsum("bkr,bk->br", u, rhs)
    dy = np.einsum("brn,br->bn", vh, s_inv * ur)
    nu = -np.einsum("bkr,br->bk", u, s_inv * s_inv * ur)
    return dy * inv_sqrt_m, nu


@dataclass(frozen=True)
class VelocityProjection:
    """Result of :func:`project_velocity`."""

    vel: np.ndarray  # (B, n)
    multipliers: np.ndarray  # (B, k_lin + k_nl) multipliers of the correction, in the step's metric
    residual: np.ndarray  # (B,) max |row residual| in velocity units
    iterations: np.ndarray  # (B,) iterations of the nonlinear solve (0 without nonlinear rows)


def _coords(vel_des, mass_coord, modes, curvature):
    """The step's metric as modal coordinates: y_d (B, m), D (B, m), and maps of rows and back."""
    b, n = vel_des.shape
    if modes is None:  # the M metric in the whole space: y = M^½ Ẋ, D = 1
        sqrt_m = np.sqrt(np.broadcast_to(mass_coord, (b, n)))
        inv = 1.0 / sqrt_m
        return (
            sqrt_m * vel_des,
            np.ones((b, n)),
            lambda rows: rows * inv[:, None, :],
            lambda y: inv * y,
            lambda q: inv[:, :, None] * q * inv[:, None, :],
        )
    mc = np.broadcast_to(mass_coord, (b, n))
    y_des = np.einsum("bnm,bn->bm", modes, mc * vel_des)  # M-orthogonal part on the modes
    return (
        y_des,
        curvature,
        lambda rows: rows @ modes,
        lambda y: np.einsum("bnm,bm->bn", modes, y),
        lambda q: modes.transpose(0, 2, 1) @ q @ modes,
    )


def project_velocity(
    vel_des: np.ndarray,
    mass_coord: np.ndarray,
    pos: np.ndarray,
    heading: np.ndarray,
    *,
    linear_rows: np.ndarray,
    nonlinear: Sequence[VelocityConstraint] = (),
    modes: np.ndarray | None = None,
    curvature: np.ndarray | None = None,
    rcond: float = 1e-10,
    gn_iters: int = 20,
    gn_tol: float = 1e-12,
) -> VelocityProjection:
    """Least change of ``vel_des`` (B, n) that meets ``linear_rows`` (B, k, n) Ẋ = 0 and every
    nonlinear (quadratic, homogeneous) constraint r(X, Ẋ) = 0, in the step's metric (DESIGN §4
    step 5).

    The metric: with ``modes`` U (B, n, m) (M-orthonormal modes of the step's pencil, zero
    columns for padding) and ``curvature`` D (B, m) (|μ_j| floored, 1 on padding), the result is
    Ẋ = U y with y minimising Σ_j D_j (y_j − y_d,j)², y_d = UᵀM Ẋ_des: the saddle-free Newton
    metric S = M_T V |Λ| Vᵀ M_T on the tangent space, in which the pure law's result never
    climbs a static φ. Without ``modes``, the M metric in the whole space (``mass_coord`` (B, n)
    or (n,), the diagonal of M). Linear rows are met exactly (least squares where they are
    redundant or conflict); nonlinear rows are solved to their true least-change solution
    (:mod:`formation_env.law._quadratic`: exact for one row, a globalised Newton method for
    several). ``gn_iters`` is kept for compatibility; ``gn_tol`` is the tolerance of the
    nonlinear rows in velocity units (relative to max(1, |Ẋ_des|)).
    """
    b = vel_des.shape[0]
    k_lin = linear_rows.shape[1]
    if k_lin == 0 and not nonlinear and modes is None:  # nothing to meet: the desired velocity
        return VelocityProjection(
            vel_des, np.zeros((b, 0)), np.zeros(b), np.zeros(b, dtype=np.int64)
        )
    y_des, dcurv, rows_in, back, form_in = _coords(vel_des, mass_coord, modes, curvature)
    rows_y = rows_in(linear_rows) if k_lin else np.zeros((b, 0, y_des.shape[1]))
    y = y_des
    nu = np.zeros((b, k_lin))
    if k_lin:
        rhs = -np.einsum("bkm,bm->bk", rows_y, y_des)
        dy, nu = _min_norm_correction(rows_y, rhs, 1.0 / np.sqrt(dcurv), rcond)
        y = y_des + dy
    iters = np.zeros(b, dtype=np.int64)
    k_nl = sum(c.num_rows for c in nonlinear)
    nu_nl = np.zeros((b, k_nl))
    if k_nl:
        from formation_env.law import _quadratic

        forms = [form_in(q) for c in nonlinear for q in _split_rows(c.quadratic_form(pos, heading))]
        live = np.any(rows_y != 0, axis=1) | (y_des != 0) if modes is None else np.any(modes != 0, axis=1)
        y = y.copy()
        scale = np.maximum(1.0, np.max(np.abs(vel_des), axis=1))
        for r in range(b):
            cols = np.flatnonzero(live[r]) if modes is not None else np.arange(y.shape[1])
            yr, mr, it = _quadratic.solve_row(
                y_des[r, cols],
                dcurv[r, cols],
                rows_y[r][:, cols],
                [f[r][np.ix_(cols, cols)] for f in forms],
                rcond=rcond,
                tol=gn_tol * scale[r] * 1e-3,
            )
            y[r] = 0.0
            y[r, cols] = yr
            nu_nl[r] = mr
            iters[r] = it
            if k_lin:  # the linear rows' multipliers at the nonlinear solution (least squares)
                stat = dcurv[r] * (y[r] - y_des[r]) + sum(
                    2.0 * mk * (f[r] @ y[r]) for mk, f in zip(mr, forms)
                )
                nu[r] = np.linalg.lstsq(rows_y[r].T, -stat, rcond=rcond)[0]
    vel = back(y)
    res = np.zeros(b)
    if k_lin:
        res = np.max(np.abs(np.einsum("bkn,bn->bk", linear_rows, vel)), axis=1)
    vel3 = vel.reshape(b, -1, 2)
    for c in nonlinear:
        res = np.maximum(res, np.max(np.abs(c.velocity_residual(pos, heading, vel3)), axis=1))
    return VelocityProjection(vel, np.concatenate([nu, nu_nl], axis=1), res, iters)


def _split_rows(q: np.ndarray) -> list[np.ndarray]:
    """(B, k, n, n) quadratic forms -> k arrays (B, n, n)."""
    return [q[:, k] for k in range(q.shape[1])]


@dataclass(frozen=True)
class PositionProjection:
    """Result of :func:`project_positions`."""

    pos: np.ndarray  # (B, N, 2)
    residual: np.ndarray  # (B,) max |c(X)| after projection
    iterations: np.ndarray  # (B,)


def project_positions(
    pos: np.ndarray,
    mass_coord: np.ndarray,
    constraints: Sequence[HolonomicConstraint],
    *,
    tol: float = 1e-10,
    max_iter: int = 30,
    rcond: float = 1e-10,
) -> PositionProjection:
    """M-weighted Newton projection of ``pos`` (B, N, 2) onto c(X) = 0 (stops per row at ``tol``)."""
    b, n_rob = pos.shape[:2]
    iters = np.zeros(b, dtype=np.int64)
    if not constraints:
        return PositionProjection(pos, np.zeros(b), iters)
    inv_sqrt_m = 1.0 / np.sqrt(mass_coord)
    if inv_sqrt_m.ndim == 1:  # (n,): one row shared by every env (the products broadcast)
        inv_sqrt_m = inv_sqrt_m[None]
    else:
        inv_sqrt_m = np.broadcast_to(inv_sqrt_m, (b, 2 * n_rob))
    stack = _holonomic_stack(constraints)
    x = pos.reshape(b, -1).copy()
    converged = False
    for _ in range(max_iter):
        x3 = x.reshape(b, n_rob, 2)
        c = stack.residual(x3)
        active = np.max(np.abs(c), axis=1) >= tol
        if active.all():  # every row moves: no row selection needed
            jac = stack.jacobian(x3)
            dx, _ = _min_norm_correction(jac, -c, inv_sqrt_m, rcond)
            x += dx
            iters += 1
            continue
        if not np.any(active):
            converged = True  # x is unchanged since c was computed
            break
        jac = stack.jacobian(x3)
        w = inv_sqrt_m if inv_sqrt_m.shape[0] == 1 else inv_sqrt_m[active]
        dx, _ = _min_norm_correction(jac[active], -c[active], w, rcond)
        x[active] += dx
        iters[active] += 1
    if not converged:
        c = stack.residual(x.reshape(b, n_rob, 2))
    return PositionProjection(x.reshape(b, n_rob, 2), np.max(np.abs(c), axis=1), iters)
