"""Velocity and position projections (DESIGN §4 steps 5 and 8)."""

import numpy as np
import pytest

from formation_env.law import (
    CircleConstraint,
    DistanceConstraint,
    EqualSpeedConstraint,
    ParallelHeadingConstraint,
    RigidConstraint,
    project_positions,
    project_velocity,
    stack_holonomic,
)


def _kkt_check(vel, vel_des, mc, rows, nu):
    """Optimality of min ½|v − v_des|²_M s.t. rows v = …: M(v − v_des) = −rowsᵀ ν."""
    lhs = mc * (vel - vel_des)
    rhs = -np.einsum("bkn,bk->bn", rows, nu)
    np.testing.assert_allclose(lhs, rhs, atol=1e-10)


def test_linear_projection_is_m_weighted_least_change():
    rng = np.random.default_rng(0)
    b, n_rob, k = 6, 4, 3
    n = 2 * n_rob
    rows = rng.normal(size=(b, k, n))
    mc = np.repeat(rng.uniform(0.5, 3.0, n_rob), 2)
    vd = rng.normal(size=(b, n))
    pos = np.zeros((b, n_rob, 2))
    out = project_velocity(vd, mc, pos, np.zeros((b, n_rob)), linear_rows=rows)
    np.testing.assert_allclose(np.einsum("bkn,bn->bk", rows, out.vel), 0.0, atol=1e-12)
    _kkt_check(out.vel, vd, mc, rows, out.multipliers)
    # independent solution by the KKT system
    for j in range(b):
        m = np.diag(mc)
        kkt = np.block([[m, rows[j].T], [rows[j], np.zeros((k, k))]])
        sol = np.linalg.solve(kkt, np.concatenate([m @ vd[j], np.zeros(k)]))
        np.testing.assert_allclose(out.vel[j], sol[:n], atol=1e-11)
        np.testing.assert_allclose(out.multipliers[j], sol[n:], atol=1e-10)


def test_redundant_rows_change_nothing():
    rng = np.random.default_rng(1)
    b, n = 4, 6
    rows = rng.normal(size=(b, 2, n))
    redundant = np.concatenate([rows, rows[:, :1] * 3.0, rows.sum(1, keepdims=True)], axis=1)
    mc = np.ones(n)
    vd = rng.normal(size=(b, n))
    z = np.zeros((b, 3, 2))
    a = project_velocity(vd, mc, z, z[..., 0], linear_rows=rows)
    c = project_velocity(vd, mc, z, z[..., 0], linear_rows=redundant)
    np.testing.assert_allclose(c.vel, a.vel, atol=1e-12)
    # the forces agree even though the multipliers are not unique
    np.testing.assert_allclose(
        np.einsum("bkn,bk->bn", redundant, c.multipliers),
        np.einsum("bkn,bk->bn", rows, a.multipliers),
        atol=1e-10,
    )


def test_conflicting_rows_give_the_only_feasible_velocity():
    # n independent rows force v = 0; a conflicting nonhomogeneous row is solved in least squares
    b, n = 2, 4
    rows = np.tile(np.eye(n), (b, 1, 1))
    z = np.zeros((b, 2, 2))
    out = project_velocity(np.ones((b, n)), np.ones(n), z, z[..., 0], linear_rows=rows)
    np.testing.assert_allclose(out.vel, 0.0, atol=1e-14)
    np.testing.assert_allclose(out.multipliers, 1.0)


@pytest.mark.parametrize("kind", ["equal_speed", "parallel", "both"])
def test_nonlinear_rows_by_gauss_newton(kind):
    rng = np.random.default_rng(2)
    b, n_rob = 16, 3
    n = 2 * n_rob
    cons = {
        "equal_speed": [EqualSpeedConstraint(0, 1), EqualSpeedConstraint(1, 2)],
        "parallel": [ParallelHeadingConstraint(0, 1)],
        "both": [EqualSpeedConstraint(0, 1), ParallelHeadingConstraint(0, 2)],
    }[kind]
    pos = rng.normal(size=(b, n_rob, 2))
    circle = CircleConstraint(2, np.zeros(2), 1.0)
    pos[:, 2] /= np.linalg.norm(pos[:, 2], axis=-1, keepdims=True)
    _, lin = stack_holonomic([circle], pos)
    mc = np.repeat(rng.uniform(0.5, 2, n_rob), 2)
    vd = rng.normal(size=(b, n))
    out = project_velocity(vd, mc, pos, np.zeros((b, n_rob)), linear_rows=lin, nonlinear=cons)
    v3 = out.vel.reshape(b, n_rob, 2)
    res = np.concatenate([c.residual(pos, None, v3) for c in cons], axis=1)
    assert np.max(np.abs(res)) < 1e-11
    assert np.max(np.abs(np.einsum("bkn,bn->bk", lin, out.vel))) < 1e-12
    assert np.all(out.residual < 1e-11)
    # KKT at the solution with the linearised rows
    jac = np.concatenate([lin, *[c.velocity_jacobian(pos, None, v3) for c in cons]], axis=1)
    _kkt_check(out.vel, vd, mc, jac, out.multipliers)
    # the projection is a least change: it never moves farther than a feasible candidate
    cand = np.zeros_like(vd)  # v = 0 meets every homogeneous row
    assert np.all(np.sum(mc * (out.vel - vd) ** 2, 1) <= np.sum(mc * (cand - vd) ** 2, 1) + 1e-12)


def test_position_projection_converges_and_is_batch_independent():
    rng = np.random.default_rng(3)
    b, n_rob = 12, 4
    base = rng.normal(size=(n_rob, 2)) * 2
    rigid = RigidConstraint.from_positions(base)  # 6 rows, rank 5: redundant
    circle = CircleConstraint(0, np.zeros(2), np.linalg.norm(base[0]))
    cons = [rigid, circle]
    rot = rng.uniform(0, 2 * np.pi, b)
    r = np.stack(
        [np.stack([np.cos(rot), -np.sin(rot)], -1), np.stack([np.sin(rot), np.cos(rot)], -1)], -2
    )
    pos = np.einsum("bij,nj->bni", r, base) + 0.05 * rng.normal(size=(b, n_rob, 2))
    mc = np.repeat(rng.uniform(0.5, 2, n_rob), 2)
    out = project_positions(pos, mc, cons, tol=1e-12)
    assert np.all(out.residual < 1e-12)
    c, _ = stack_holonomic(cons, out.pos)
    assert np.max(np.abs(c)) < 1e-12
    assert np.max(np.abs(out.pos - pos)) < 0.5
    singles = [project_positions(pos[k : k + 1], mc, cons, tol=1e-12).pos for k in range(b)]
    np.testing.assert_array_equal(np.concatenate(singles), out.pos)


def test_position_projection_is_mass_weighted():
    # a bar between a heavy and a light robot: the light one moves (almost) all the way
    pos = np.array([[[0.0, 0.0], [1.2, 0.0]]])
    mc = np.repeat([1000.0, 1.0], 2)
    out = project_positions(pos, mc, [DistanceConstraint(0, 1, 1.0)], tol=1e-13)
    np.testing.assert_allclose(np.linalg.norm(out.pos[0, 1] - out.pos[0, 0]), 1.0, atol=1e-12)
    assert abs(out.pos[0, 0, 0]) < 1e-3 and abs(out.pos[0, 1, 0] - 1.0) < 1e-3
