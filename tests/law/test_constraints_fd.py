"""Finite-difference checks of the constraints (DESIGN §5).

Holonomic constraints: Jacobian Δ = ∂c/∂X against central differences of the residual c,
plus the residual's meaning (zero exactly on the constraint, in units of length, unit
rows on the constraint). Velocity constraints: ``velocity_jacobian`` against central
differences of ``residual`` in the velocity, ``residual`` = rows·Ẋ for the linear ones,
and homogeneity in Ẋ (degree 1 linear, degree 2 nonlinear), which the per-group speed
saturation relies on (DESIGN §4 step 6).
"""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.law import (
    CircleConstraint,
    DistanceConstraint,
    EqualSpeedConstraint,
    HolonomicConstraint,
    LineConstraint,
    NoSlipConstraint,
    ParallelHeadingConstraint,
    PinConstraint,
    PursuitConstraint,
    RelativePositionConstraint,
    RigidConstraint,
    TowingConstraint,
    VelocityConstraint,
    stack_holonomic,
)

try:  # added concurrently to the law core; checked when present
    from formation_env.law import CollinearConstraint
except ImportError:  # pragma: no cover
    CollinearConstraint = None

STEP = 1e-6
B, N = 6, 4


def fd_jacobian(fun, x: np.ndarray, h: float = STEP) -> np.ndarray:
    """Central differences of ``fun`` (B, N, 2) -> (B, k): (B, k, 2N), every env at once."""
    b = x.shape[0]
    flat = x.reshape(b, -1)
    cols = []
    for j in range(flat.shape[1]):
        xp, xm = flat.copy(), flat.copy()
        xp[:, j] += h
        xm[:, j] -= h
        cols.append((fun(xp.reshape(x.shape)) - fun(xm.reshape(x.shape))) / (2 * h))
    return np.stack(cols, axis=-1)


def assert_jacobian_matches(analytic: np.ndarray, fd: np.ndarray, what: str) -> None:
    assert analytic.shape == fd.shape, (what, analytic.shape, fd.shape)
    scale = np.maximum(1.0, np.abs(analytic).max(axis=-1, keepdims=True))
    err = np.abs(analytic - fd)
    bad = err > 1e-7 * scale
    assert not np.any(bad), (
        f"{what}: first mismatch at {tuple(np.argwhere(bad)[0])}: "
        f"analytic {analytic[tuple(np.argwhere(bad)[0])]}, fd {fd[tuple(np.argwhere(bad)[0])]}"
    )


def random_pos(seed: int, b: int = B, n: int = N) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-2.0, 2.0, size=(b, n, 2))


# ----------------------------------------------------------------------------- holonomic

HOLONOMIC = {
    "circle": CircleConstraint(2, np.array([0.5, -0.3]), 1.4),
    "distance": DistanceConstraint(3, 1, 0.8),
    "rigid": RigidConstraint(np.array([[0, 1], [1, 2], [0, 2], [2, 3]]), [1.0, 1.2, 1.5, 0.7]),
    "rigid-from-positions": RigidConstraint.from_positions(
        np.array([[0.0, 0.0], [1.0, 0.2], [0.4, 1.1], [-0.5, 0.6]])
    ),
    "relative-position": RelativePositionConstraint(0, 3, np.array([0.6, -0.4])),
    "pin": PinConstraint(1, np.array([0.2, 0.9])),
    "line": LineConstraint(0, np.array([1.0, 1.0]), np.array([3.0, -4.0])),
}
if CollinearConstraint is not None:
    HOLONOMIC["collinear"] = CollinearConstraint(3, 1, 0)


@pytest.mark.parametrize("name", list(HOLONOMIC))
def test_holonomic_jacobian_matches_finite_differences(name):
    con: HolonomicConstraint = HOLONOMIC[name]
    pos = random_pos(1)
    c = con.residual(pos)
    jac = con.jacobian(pos)
    assert c.shape == (B, con.num_rows)
    assert jac.shape == (B, con.num_rows, 2 * N)
    assert_jacobian_matches(jac, fd_jacobian(con.residual, pos), name)
    # rows only touch the constrained robots
    touched = np.any(jac.reshape(B, con.num_rows, N, 2) != 0, axis=(0, 1, 3))
    assert set(np.flatnonzero(touched)) <= set(con.robots)
    # batch rows are independent: env k alone gives the same residual and Jacobian
    for k in (0, B - 1):
        np.testing.assert_allclose(con.residual(pos[k : k + 1])[0], c[k], rtol=1e-14)
        np.testing.assert_allclose(con.jacobian(pos[k : k + 1])[0], jac[k], rtol=1e-14)


def _on_constraint(name: str, seed: int) -> np.ndarray:
    """Random configurations (B, N, 2) satisfying HOLONOMIC[name] exactly (to round-off)."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-2, 2, size=(B, N, 2))
    ang = rng.uniform(0, 2 * np.pi, B)
    u = np.stack([np.cos(ang), np.sin(ang)], -1)
    con = HOLONOMIC[name]
    if name == "circle":
        pos[:, 2] = con.center + con.radius * u
    elif name == "distance":
        pos[:, 3] = pos[:, 1] + con.length * u
    elif name == "rigid":
        # a rigid motion of one triangle satisfying the lengths, plus robot 3 at 0.7 from robot 2
        a, b, c = 1.0, 1.2, 1.5  # |x1-x0|, |x2-x1|, |x2-x0|
        cos0 = (a * a + c * c - b * b) / (2 * a * c)
        tri = np.array([[0.0, 0.0], [a, 0.0], [c * cos0, c * np.sqrt(1 - cos0**2)]])
        rot = np.stack([np.stack([u[:, 0], -u[:, 1]], -1), np.stack([u[:, 1], u[:, 0]], -1)], -2)
        pos[:, :3] = np.einsum("bij,nj->bni", rot, tri) + pos[:, :1]
        ang2 = rng.uniform(0, 2 * np.pi, B)
        pos[:, 3] = pos[:, 2] + 0.7 * np.stack([np.cos(ang2), np.sin(ang2)], -1)
    elif name == "rigid-from-positions":
        base = np.array([[0.0, 0.0], [1.0, 0.2], [0.4, 1.1], [-0.5, 0.6]])
        rot = np.stack([np.stack([u[:, 0], -u[:, 1]], -1), np.stack([u[:, 1], u[:, 0]], -1)], -2)
        pos = np.einsum("bij,nj->bni", rot, base) + rng.normal(size=(B, 1, 2))
    elif name == "relative-position":
        pos[:, 3] = pos[:, 0] + con.offset
    elif name == "pin":
        pos[:, 1] = con.point
    elif name == "line":
        pos[:, 0] = con.point + rng.uniform(-3, 3, (B, 1)) * con.direction
    elif name == "collinear":
        pos[:, con.m] = pos[:, con.a] + rng.uniform(-1, 2, (B, 1)) * (pos[:, con.b] - pos[:, con.a])
    return pos


@pytest.mark.parametrize("name", list(HOLONOMIC))
def test_holonomic_residual_vanishes_on_constraint(name):
    con = HOLONOMIC[name]
    on = _on_constraint(name, seed=2)
    np.testing.assert_allclose(con.residual(on), 0.0, atol=1e-12)
    # and only there: moving the constrained robots off it gives a non-zero residual
    off = on.copy()
    off[:, list(con.robots)] += np.random.default_rng(3).normal(
        scale=0.3, size=(B, len(con.robots), 2)
    )
    assert np.all(np.max(np.abs(con.residual(off)), axis=1) > 1e-6)
    # rows are O(1): unit length for the scalar distance-type rows on the constraint
    jac = con.jacobian(on)
    norms = np.linalg.norm(jac, axis=-1)
    if name in ("circle", "line"):
        np.testing.assert_allclose(norms, 1.0, rtol=1e-12)
    elif name == "collinear":  # the middle robot's part of the row is the unit line normal
        m_part = jac.reshape(B, 1, N, 2)[:, 0, con.m]
        np.testing.assert_allclose(np.linalg.norm(m_part, axis=-1), 1.0, rtol=1e-12)
    elif name in ("distance", "rigid", "rigid-from-positions"):
        np.testing.assert_allclose(norms, np.sqrt(2.0), rtol=1e-12)


def test_holonomic_residuals_are_lengths():
    """c is in units of length: to first order the signed distance to the constraint set."""
    eps = np.array([1e-4, -2e-4, 3e-4, 5e-5, -1e-4, 2e-4])
    ang = np.linspace(0, 2 * np.pi, B, endpoint=False)
    u = np.stack([np.cos(ang), np.sin(ang)], -1)
    circ = HOLONOMIC["circle"]
    pos = np.zeros((B, N, 2))
    pos[:, 2] = circ.center + (circ.radius + eps)[:, None] * u
    np.testing.assert_allclose(circ.residual(pos)[:, 0], eps, rtol=1e-3)
    bar = HOLONOMIC["distance"]
    pos = np.zeros((B, N, 2))
    pos[:, 3] = (bar.length + eps)[:, None] * u
    np.testing.assert_allclose(bar.residual(pos)[:, 0], eps, rtol=1e-3)
    line = HOLONOMIC["line"]
    pos = np.zeros((B, N, 2))
    pos[:, 0] = line.point + eps[:, None] * line.normal
    np.testing.assert_allclose(line.residual(pos)[:, 0], eps, rtol=1e-10)
    if "collinear" in HOLONOMIC:  # signed distance of the middle robot from the line a–b
        col = HOLONOMIC["collinear"]
        pos = np.random.default_rng(12).normal(size=(B, N, 2))
        w = pos[:, col.b] - pos[:, col.a]
        normal = np.stack([-w[:, 1], w[:, 0]], -1) / np.linalg.norm(w, axis=-1, keepdims=True)
        pos[:, col.m] = pos[:, col.a] + 0.3 * w + eps[:, None] * normal
        np.testing.assert_allclose(np.abs(col.residual(pos)[:, 0]), np.abs(eps), rtol=1e-10)


def test_rigid_from_positions_lengths_and_pairs():
    base = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]])
    full = RigidConstraint.from_positions(base)
    np.testing.assert_array_equal(full.pairs, [[0, 1], [0, 2], [1, 2]])
    np.testing.assert_allclose(full.lengths, [3.0, 4.0, 5.0])
    some = RigidConstraint.from_positions(base, [(2, 1)])
    np.testing.assert_array_equal(some.pairs, [[2, 1]])
    np.testing.assert_allclose(some.lengths, [5.0])
    assert some.robots == (1, 2) and some.num_rows == 1
    pos = np.random.default_rng(4).normal(size=(B, 3, 2))
    assert_jacobian_matches(some.jacobian(pos), fd_jacobian(some.residual, pos), "from_positions")


def test_stack_holonomic_concatenates_and_matches_fd():
    cons = [HOLONOMIC[k] for k in ("circle", "rigid", "pin", "line", "relative-position")]
    pos = random_pos(5)
    c, jac = stack_holonomic(cons, pos)
    k = sum(con.num_rows for con in cons)
    assert c.shape == (B, k) and jac.shape == (B, k, 2 * N)
    np.testing.assert_array_equal(c, np.concatenate([con.residual(pos) for con in cons], axis=1))
    np.testing.assert_array_equal(jac, np.concatenate([con.jacobian(pos) for con in cons], axis=1))
    assert_jacobian_matches(jac, fd_jacobian(lambda p: stack_holonomic(cons, p)[0], pos), "stack")
    c0, j0 = stack_holonomic([], pos)
    assert c0.shape == (B, 0) and j0.shape == (B, 0, 2 * N)


# ----------------------------------------------------------------------------- velocity level

VELOCITY = {
    "no-slip": NoSlipConstraint(2),
    "pursuit": PursuitConstraint(1, 3),
    "towing": TowingConstraint(0, 2),
    "equal-speed": EqualSpeedConstraint(0, 3),
    "parallel-heading": ParallelHeadingConstraint(1, 2),
}


def _vel_state(seed: int):
    rng = np.random.default_rng(seed)
    return (
        rng.uniform(-2, 2, size=(B, N, 2)),
        rng.uniform(-np.pi, np.pi, size=(B, N)),
        rng.normal(size=(B, N, 2)),
    )


@pytest.mark.parametrize("name", list(VELOCITY))
def test_velocity_jacobian_matches_finite_differences(name):
    con: VelocityConstraint = VELOCITY[name]
    pos, heading, vel = _vel_state(6)
    r = con.residual(pos, heading, vel)
    jac = con.velocity_jacobian(pos, heading, vel)
    assert r.shape == (B, con.num_rows) and jac.shape == (B, con.num_rows, 2 * N)
    fd = fd_jacobian(lambda v: con.residual(pos, heading, v), vel)
    assert_jacobian_matches(jac, fd, name)
    touched = np.any(jac.reshape(B, con.num_rows, N, 2) != 0, axis=(0, 1, 3))
    assert set(np.flatnonzero(touched)) <= set(con.robots)


@pytest.mark.parametrize("name", [k for k, c in VELOCITY.items() if c.linear])
def test_linear_velocity_residual_is_rows_times_velocity(name):
    con = VELOCITY[name]
    pos, heading, vel = _vel_state(7)
    rows = con.rows(pos, heading)
    np.testing.assert_allclose(
        con.residual(pos, heading, vel),
        np.einsum("bkn,bn->bk", rows, vel.reshape(B, -1)),
        rtol=1e-14,
    )
    # the Jacobian of a linear constraint is its rows, whatever the velocity
    np.testing.assert_array_equal(con.velocity_jacobian(pos, heading, 3.0 * vel), rows)


@pytest.mark.parametrize("name", list(VELOCITY))
@pytest.mark.parametrize("s", [-2.5, 0.3, 4.0])
def test_velocity_constraints_are_homogeneous(name, s):
    con = VELOCITY[name]
    pos, heading, vel = _vel_state(8)
    r = con.residual(pos, heading, vel)
    assert np.all(np.abs(r) > 1e-8), "random velocities should violate the constraint"
    degree = 1 if con.linear else 2
    np.testing.assert_allclose(con.residual(pos, heading, s * vel), s**degree * r, rtol=1e-12)


def test_velocity_constraints_vanish_on_admissible_velocities():
    pos, heading, vel = _vel_state(9)
    speed = np.random.default_rng(10).uniform(-2, 2, size=(B, 1))
    # no-slip: any velocity along the heading
    v = vel.copy()
    v[:, 2] = speed * np.stack([np.cos(heading[:, 2]), np.sin(heading[:, 2])], -1)
    np.testing.assert_allclose(VELOCITY["no-slip"].residual(pos, heading, v), 0, atol=1e-14)
    # sideways slip gives the full speed as residual
    v[:, 2] = speed * np.stack([-np.sin(heading[:, 2]), np.cos(heading[:, 2])], -1)
    np.testing.assert_allclose(VELOCITY["no-slip"].residual(pos, heading, v)[:, 0], speed[:, 0])
    # pursuit / towing: the follower moves along the line to its target (either way)
    for name in ("pursuit", "towing"):
        con = VELOCITY[name]
        f, t = con.follower, con.target
        v = vel.copy()
        v[:, f] = speed * (pos[:, t] - pos[:, f])
        np.testing.assert_allclose(con.residual(pos, heading, v), 0, atol=1e-13)
        # the target's own velocity does not enter
        v[:, t] += 5.0
        np.testing.assert_allclose(con.residual(pos, heading, v), 0, atol=1e-13)
    assert VELOCITY["towing"].leader == 2
    # equal speeds in different directions
    con = VELOCITY["equal-speed"]
    v = vel.copy()
    rot = np.array([[0.6, -0.8], [0.8, 0.6]])
    v[:, 3] = v[:, 0] @ rot.T
    np.testing.assert_allclose(con.residual(pos, heading, v), 0, atol=1e-13)
    np.testing.assert_allclose(
        con.residual(pos, heading, vel)[:, 0],
        np.sum(vel[:, 0] ** 2, -1) - np.sum(vel[:, 3] ** 2, -1),
    )
    # parallel headings, same or opposite sense
    con = VELOCITY["parallel-heading"]
    v = vel.copy()
    v[:, 2] = speed * v[:, 1]
    np.testing.assert_allclose(con.residual(pos, heading, v), 0, atol=1e-13)


def test_pursuit_rows_are_unit_and_perpendicular_to_the_line_of_sight():
    pos, heading, _ = _vel_state(11)
    con = VELOCITY["pursuit"]
    row = con.rows(pos, heading).reshape(B, N, 2)[:, con.follower]
    np.testing.assert_allclose(np.linalg.norm(row, axis=-1), 1.0, rtol=1e-12)
    los = pos[:, con.target] - pos[:, con.follower]
    np.testing.assert_allclose(np.einsum("bd,bd->b", row, los), 0, atol=1e-12)


# ----------------------------------------------------------------------------- curvature


@pytest.mark.parametrize("name", list(HOLONOMIC))
def test_holonomic_hessian_matches_finite_differences(name):
    """∇²c_k (the constraint manifold's curvature, DESIGN §4 step 3) against central
    differences of the Jacobian, and the weighted sum Σ w_k ∇²c_k against the dense one."""
    con: HolonomicConstraint = HOLONOMIC[name]
    pos = random_pos(2)
    hess = con.hessian(pos)
    k = con.num_rows
    assert hess.shape == (B, k, 2 * N, 2 * N)
    np.testing.assert_allclose(hess, hess.transpose(0, 1, 3, 2), atol=1e-12)
    fd = fd_jacobian(lambda x: con.jacobian(x).reshape(B, -1), pos).reshape(B, k, 2 * N, 2 * N)
    assert_jacobian_matches(hess.reshape(B, k * 2 * N, 2 * N), fd.reshape(B, k * 2 * N, 2 * N), name)
    w = np.random.default_rng(3).normal(size=(B, k))
    np.testing.assert_allclose(
        con.weighted_hessian(pos, w), np.einsum("bk,bkmn->bmn", w, hess), atol=1e-12
    )


def test_stacked_hessian_and_runs_match_the_constraints():
    from formation_env.law.constraints import _holonomic_stack

    cons = (
        CircleConstraint(0, np.zeros(2), 1.0),
        CircleConstraint(2, np.array([1.0, 0.0]), 2.0),
        DistanceConstraint(0, 1, 0.7),
        DistanceConstraint(2, 3, 1.1),
        HOLONOMIC["rigid"],
        HOLONOMIC["collinear"],
    )
    pos = random_pos(4)
    st = _holonomic_stack(cons)
    dense = np.concatenate([c.hessian(pos) for c in cons], axis=1)
    np.testing.assert_allclose(st.hessian(pos), dense, atol=1e-14)
    w = np.random.default_rng(5).normal(size=(B, dense.shape[1]))
    np.testing.assert_allclose(
        st.weighted_hessian(pos, w), np.einsum("bk,bkmn->bmn", w, dense), atol=1e-12
    )
