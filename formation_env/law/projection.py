"""Projections (DESIGN §4 steps 5 and 8).

* :func:`project_velocity`: the M-weighted least change of a desired velocity that meets
  every velocity-level constraint at once — linear rows exactly, nonlinear rows by
  Gauss–Newton — in the least-squares sense when rows are redundant or conflict. The
  multipliers ν are the constraint forces M(Ẋ − Ẋ_des) = −Cᵀν: the internal field that
  the paper solves eq. (19) for.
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
    multipliers: np.ndarray  # (B, k) constraint forces ν: M(vel − vel_des) = −Cᵀ ν
    residual: np.ndarray  # (B,) max |row residual|
    iterations: np.ndarray  # (B,) Gauss–Newton iterations used


def project_velocity(
    vel_des: np.ndarray,
    mass_coord: np.ndarray,
    pos: np.ndarray,
    heading: np.ndarray,
    *,
    linear_rows: np.ndarray,
    nonlinear: Sequence[VelocityConstraint] = (),
    rcond: float = 1e-10,
    gn_iters: int = 20,
    gn_tol: float = 1e-12,
) -> VelocityProjection:
    """Least M-weighted change of ``vel_des`` (B, n) meeting ``linear_rows`` (B, k, n) Ẋ = 0 and
    every nonlinear constraint r(X, Ẋ) = 0.

    ``mass_coord`` (B, n) or (n,) is the diagonal of M. Gauss–Newton linearises the nonlinear rows
    at the current iterate and re-solves from ``vel_des`` with all rows stacked; each batch row stops
    (and is frozen, so results never depend on the batch) once its max residual is under ``gn_tol``.
    """
    b, n = vel_des.shape
    k_lin = linear_rows.shape[1]
    if k_lin == 0 and not nonlinear:  # nothing to meet: the desired velocity as it is
        return VelocityProjection(
            vel_des, np.zeros((b, 0)), np.zeros(b), np.zeros(b, dtype=np.int64)
        )
    inv_sqrt_m = 1.0 / np.sqrt(mass_coord)
    # (n,): one row that the products broadcast over every env; (B, n): per env
    inv_sqrt_m = inv_sqrt_m[None] if inv_sqrt_m.ndim == 1 else np.broadcast_to(inv_sqrt_m, (b, n))
    vel = vel_des
    nu = np.zeros((b, k_lin))
    if k_lin:
        rhs = -np.einsum("bkn,bn->bk", linear_rows, vel_des)
        dv, nu = _min_norm_correction(linear_rows, rhs, inv_sqrt_m, rcond)
        vel = vel_des + dv
    iters = np.zeros(b, dtype=np.int64)
    k_nl = sum(c.num_rows for c in nonlinear)
    if k_nl == 0:
        res = (
            np.max(np.abs(np.einsum("bkn,bn->bk", linear_rows, vel)), axis=1)
            if k_lin
            else np.zeros(b)
        )
        return VelocityProjection(vel, nu, res, iters)
    # Newton on the KKT conditions of min ½|v − v_des|²_M s.t. A v = 0, r(v) = 0. From ν_nl = 0 the
    # first iterate is the Gauss–Newton step; the Lagrangian's curvature Σ ν_k ∇²r_k then makes the
    # convergence quadratic. Each batch row stops (and is frozen) once it meets the tolerance.
    mc = np.broadcast_to(mass_coord, (b, n))
    nu = np.concatenate([nu, np.zeros((b, k_nl))], axis=1)
    vel = vel.copy()
    done = np.zeros(b, dtype=bool)
    for _ in range(gn_iters):
        vel3 = vel.reshape(b, -1, 2)
        r = np.concatenate([c.residual(pos, heading, vel3) for c in nonlinear], axis=1)
        jac = np.concatenate([c.velocity_jacobian(pos, heading, vel3) for c in nonlinear], axis=1)
        rows = np.concatenate([linear_rows, jac], axis=1)
        stat = mc * (vel - vel_des) + np.einsum("bkn,bk->bn", rows, nu)
        lin_res = np.einsum("bkn,bn->bk", linear_rows, vel)
        err = np.max(np.abs(np.concatenate([r, lin_res], axis=1)), axis=1)
        done |= (err < gn_tol) & (
            np.max(np.abs(stat), axis=1) < 1e3 * gn_tol * (1.0 + np.max(np.abs(vel_des), axis=1))
        )
        act = ~done
        if not np.any(act):
            break
        hess = np.concatenate([c.velocity_hessian(pos, heading, vel3) for c in nonlinear], axis=1)
        lag = np.einsum("bk,bkmn->bmn", nu[act, k_lin:], hess[act]) + mc[act][:, :, None] * np.eye(
            n
        )
        ra = rows[act]
        k = ra.shape[1]
        kkt = np.concatenate(
            [
                np.concatenate([lag, ra.transpose(0, 2, 1)], 2),
                np.concatenate([ra, np.zeros((ra.shape[0], k, k))], 2),
            ],
            1,
        )
        rhs = -np.concatenate([stat[act], lin_res[act], r[act]], axis=1)
        step = np.einsum("bij,bj->bi", np.linalg.pinv(kkt, rcond=rcond), rhs)
        vel[act] += step[:, :n]
        nu[act] += step[:, n:]
        iters[act] += 1
    vel3 = vel.reshape(b, -1, 2)
    r = np.concatenate([c.residual(pos, heading, vel3) for c in nonlinear], axis=1)
    res = np.max(np.abs(r), axis=1)
    if k_lin:
        res = np.maximum(res, np.max(np.abs(np.einsum("bkn,bn->bk", linear_rows, vel)), axis=1))
    return VelocityProjection(vel, nu, res, iters)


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
