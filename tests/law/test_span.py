"""The span law: h = −T V |Λ|⁻¹ Vᵀ Tᵀ g (eq. 12, 18, 19.a)."""

import numpy as np
import pytest
import scipy.linalg as sla

from formation_env.law import (
    CircleConstraint,
    DistanceConstraint,
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    StaticTarget,
    law_step,
    span_direction,
    stack_holonomic,
    tangent_basis,
)


def _spd(rng, b, n, shift=2.0):
    a = rng.normal(size=(b, n, n))
    return a @ a.transpose(0, 2, 1) + shift * np.eye(n)


def _sym(rng, b, n):
    a = rng.normal(size=(b, n, n))
    return 0.5 * (a + a.transpose(0, 2, 1))


@pytest.mark.parametrize("n_rob", [1, 3, 6])
def test_spd_unconstrained_is_newton_step(n_rob):
    rng = np.random.default_rng(1)
    b, n = 8, 2 * n_rob
    mass = rng.uniform(0.5, 2.0, n_rob)
    j = _spd(rng, b, n)
    g = rng.normal(size=(b, n))
    h, mu = span_direction(g, j, mass, mu_floor=1e-3, tau=0.7)
    assert mu.shape == (b, n) and np.all(mu > 1e-3)
    expected = -np.linalg.solve(j, g[..., None])[..., 0] / 0.7
    np.testing.assert_allclose(h, expected, rtol=1e-10, atol=1e-12)


def test_indefinite_is_saddle_free_newton():
    rng = np.random.default_rng(2)
    b, n_rob = 6, 4
    n = 2 * n_rob
    mass = rng.uniform(0.5, 3.0, n_rob)
    m = np.diag(np.repeat(mass, 2))
    j = _sym(rng, b, n) * 3.0
    g = rng.normal(size=(b, n))
    h, mu = span_direction(g, j, mass, mu_floor=1e-6)
    for k in range(b):
        lam, v = sla.eigh(j[k], m)  # generalized pencil, M-orthonormal V
        assert np.any(lam < 0)
        np.testing.assert_allclose(mu[k], lam, rtol=1e-10, atol=1e-10)
        expected = -v @ ((v.T @ g[k]) / np.abs(lam))
        np.testing.assert_allclose(h[k], expected, rtol=1e-9, atol=1e-10)
    # the negative-curvature modes are walked away from: φ decreases to first order
    # and the step has positive curvature-weighted descent along every mode
    assert np.all(np.einsum("bn,bn->b", g, h) < 0)


def test_mu_floor_bounds_flat_modes():
    b, n_rob = 3, 2
    mass = np.ones(n_rob)
    j = np.zeros((b, 4, 4))
    j[:, 0, 0] = 2.0  # one curved coordinate, three flat ones
    g = np.ones((b, 4))
    h, _ = span_direction(g, j, mass, mu_floor=0.5)
    np.testing.assert_allclose(h[:, 0], -0.5)
    np.testing.assert_allclose(h[:, 1:], -2.0)


def _circle_jac(rng, b, n_rob, radius=2.0):
    ang = rng.uniform(0, 2 * np.pi, (b, n_rob))
    pos = radius * np.stack([np.cos(ang), np.sin(ang)], -1)
    cons = [CircleConstraint(i, np.zeros(2), radius) for i in range(n_rob)]
    return pos, cons


def test_constrained_direction_lies_in_null_space_and_matches_reduced_newton():
    rng = np.random.default_rng(3)
    b, n_rob = 5, 3
    n = 2 * n_rob
    pos, cons = _circle_jac(rng, b, n_rob)
    cons = [*cons, DistanceConstraint(0, 1, 1.0)]
    # distance 0-1 must be consistent: place robot 1 at distance 1 from robot 0 on the circle
    a0 = np.arctan2(pos[:, 0, 1], pos[:, 0, 0])
    da = 2 * np.arcsin(0.25)
    pos[:, 1] = 2.0 * np.stack([np.cos(a0 + da), np.sin(a0 + da)], -1)
    _, jac = stack_holonomic(cons, pos)
    t, dim = tangent_basis(jac)
    assert t.shape == (b, n, n - 4) and np.all(dim == n - 4)
    mass = rng.uniform(0.5, 2.0, n_rob)
    j = _sym(rng, b, n)
    g = rng.normal(size=(b, n))
    h, mu = span_direction(g, j, mass, tangent=t, mu_floor=1e-8)
    np.testing.assert_allclose(np.einsum("bkn,bn->bk", jac, h), 0.0, atol=1e-12)
    m = np.diag(np.repeat(mass, 2))
    for k in range(b):
        z = sla.null_space(jac[k])  # an independent basis of the same subspace
        lam, w = sla.eigh(z.T @ j[k] @ z, z.T @ m @ z)
        expected = -(z @ w) @ ((w.T @ z.T @ g[k]) / np.abs(lam))
        np.testing.assert_allclose(h[k], expected, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(mu[k], lam, rtol=1e-8, atol=1e-10)
    # any basis of the tangent space gives the same h
    q = np.linalg.qr(rng.normal(size=(b, n - 4, n - 4)))[0]
    h2, _ = span_direction(g, j, mass, tangent=t @ q, mu_floor=1e-8)
    np.testing.assert_allclose(h2, h, rtol=1e-9, atol=1e-11)


def test_fully_constrained_gives_zero_direction():
    pos = np.array([[[0.0, 0.0]]])
    from formation_env.law import PinConstraint

    _, jac = stack_holonomic([PinConstraint(0, np.zeros(2))], pos)
    t, dim = tangent_basis(jac)
    assert t.shape == (1, 2, 0) and dim.tolist() == [0]
    h, mu = span_direction(np.ones((1, 2)), np.eye(2)[None], np.ones(1), tangent=t)
    assert mu.shape == (1, 0)
    np.testing.assert_array_equal(h, 0.0)


def _single_well(stiffness, *, newton=True, steps=40):
    params = LawParams(dt=0.05, tau=0.5, mu_floor=1e-6)
    goal = GoalAttraction(stiffness, StaticTarget(np.zeros(2)), np.zeros((1, 2)))
    model = FormationModel(np.array([1.7]), (goal,), params=params)
    state = LawState.at_rest(np.array([[[3.0, -4.0]]]))
    for _ in range(steps):
        if newton:
            state, _ = law_step(model, state)
        else:  # plain gradient flow ẋ = −∇φ with the same dt, for contrast
            state = LawState.at_rest(state.pos - params.dt * stiffness * state.pos)
    return np.linalg.norm(state.pos)


def test_well_reached_at_the_same_rate_whatever_its_stiffness():
    dists = [_single_well(k) for k in (1e-2, 1.0, 30.0, 1e3)]
    expected = 5.0 * (1 - 0.05 / 0.5) ** 40  # Euler on ẋ = −x/τ
    np.testing.assert_allclose(dists, expected, rtol=1e-9)
    flow = [_single_well(k, newton=False) for k in (1e-2, 1.0, 5.0)]
    assert flow[0] > 4.5 and flow[2] < 1e-3  # gradient flow: rate proportional to stiffness


def test_anisotropic_team_well_every_mode_same_rate():
    # two robots, slots with very different stiffness per robot, coupled only through M
    params = LawParams(dt=0.05, tau=1.0, mu_floor=1e-9)
    goals = GoalAttraction(
        1.0, StaticTarget(np.zeros(2)), np.zeros((2, 2)), weights=np.array([1e-3, 1e3])
    )
    model = FormationModel(np.array([1.0, 5.0]), (goals,), params=params)
    state = LawState.at_rest(np.array([[[1.0, 2.0], [-3.0, 0.5]]]))
    start = state.pos.copy()
    for _ in range(10):
        state, _ = law_step(model, state)
    np.testing.assert_allclose(state.pos, start * 0.95**10, rtol=1e-10)
