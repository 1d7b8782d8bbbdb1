"""The law on curved constraint manifolds (issue 11 items 1–3; DESIGN §4 steps 2–3).

The second-order model of φ on c(X) = 0 is the reduced pencil of J − Σ_k ν_k ∇²c_k with
ν = (Δ M⁻¹ Δᵀ)⁺ Δ M⁻¹ g: without the curvature term a far goal makes the step overshoot, and a
robot on a unit circle with the goal 30 radii away settled into a period-2 cycle of ±0.4665 rad
with μ = 1 reported (the true curvature is D/R = 30).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from formation_env.law import (
    CircleConstraint,
    DistanceConstraint,
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    LineConstraint,
    RigidConstraint,
    StaticTarget,
    UniformField,
    diagnose,
    lambda_blocks,
    law_step,
    span_modes,
    stack_holonomic,
)

DT, TAU = 0.05, 0.5
# the rate claim holds for every mode above the curvature floor: keep the floor below the
# softest stiffness tried (0.01 over masses up to 2)
PARAMS = LawParams(dt=DT, tau=TAU, mu_floor=1e-6)


def _circle_model(goal_distance: float, stiffness: float = 1.0, radius: float = 1.0):
    goal = GoalAttraction(stiffness, StaticTarget(np.array([0.0, goal_distance])), np.zeros((1, 2)))
    cons = (CircleConstraint(0, np.zeros(2), radius),)
    return FormationModel(np.ones(1), (goal,), cons, params=PARAMS)


def _on_circle(angle_from_top: float, radius: float = 1.0) -> LawState:
    a = np.pi / 2 - angle_from_top
    return LawState.at_rest(radius * np.array([[[np.cos(a), np.sin(a)]]]))


def test_far_goal_on_a_circle_converges_and_reports_its_curvature():
    """The issue's reproducer: unit circle, goal at (0, 30), dt 0.05, τ 0.5, 0.2 rad off."""
    model = _circle_model(30.0)
    state = _on_circle(0.2)
    for _ in range(200):
        state, info = law_step(model, state)
    angle = np.arctan2(state.pos[0, 0, 1], state.pos[0, 0, 0]) - np.pi / 2
    assert abs(angle) < 1e-8, angle  # no period-2 cycle
    np.testing.assert_allclose(info.mu, [[30.0]], rtol=1e-6)  # D/R at the minimum
    assert info.tangent_dim.tolist() == [1]


@pytest.mark.parametrize("goal_distance", [1.0, 3.0, 10.0, 30.0, 100.0])
@pytest.mark.parametrize("stiffness", [0.01, 1.0, 100.0])
def test_circle_well_reached_at_rate_one_over_tau(goal_distance, stiffness):
    """Along the circle the angle to the minimum shrinks by (1 − dt/τ) per step (Euler on
    θ̇ = −θ/τ), to within 5% of the rate, whatever the goal distance (1 to 100 R) and stiffness."""
    model = _circle_model(goal_distance, stiffness)
    state = _on_circle(0.02)
    angles = []
    for _ in range(10):
        state, _ = law_step(model, state)
        angles.append(np.arctan2(state.pos[0, 0, 1], state.pos[0, 0, 0]) - np.pi / 2)
    factor = (abs(angles[-1]) / 0.02) ** (1 / 10)
    rate = (1 - factor) / DT
    assert abs(rate - 1 / TAU) <= 0.05 / TAU, (rate, 1 / TAU)


def _rate(model, state, target, steps=10):
    """Per-step rate (1 − factor)/dt of the M-norm distance to the minimum ``target`` (N, 2)."""
    mc = np.repeat(model.mass, 2)
    err0 = np.sqrt(np.sum(mc * (state.pos[0] - target).ravel() ** 2))
    for _ in range(steps):
        state, info = law_step(model, state)
        assert info.holonomic_residual.max() <= 1e-9
    err = np.sqrt(np.sum(mc * (state.pos[0] - target).ravel() ** 2))
    return (1 - (err / err0) ** (1 / steps)) / DT


@pytest.mark.parametrize("scale", [1.0, 10.0, 100.0])
@pytest.mark.parametrize("stiffness", [0.01, 1.0, 100.0])
def test_line_and_bar_well_reached_at_rate_one_over_tau(scale, stiffness):
    """An ellipse-like set: robot 0 slides on a line, robot 1 swings on a bar around it; the
    goals sit on the manifold, pulling with attraction points ``scale`` bar lengths away along
    the normals (a far pull, the curvature term's job)."""
    bar = 1.0
    ang = 0.7
    x0 = np.array([0.4, 0.0])
    x1 = x0 + bar * np.array([np.cos(ang), np.sin(ang)])
    # attraction points off the manifold: robot 1's ``scale`` out along its bar, robot 0's off the
    # line and back along it by what the bar transmits, so that (x0, x1) is the minimum on the
    # manifold and the far points pull hard on it
    p0 = x0 + np.array([-scale * np.cos(ang), scale])
    p1 = x0 + (bar + scale) * np.array([np.cos(ang), np.sin(ang)])
    goal = GoalAttraction(stiffness, StaticTarget(np.zeros(2)), np.stack([p0, p1]))
    cons = (LineConstraint(0, np.zeros(2), np.array([1.0, 0.0])), DistanceConstraint(0, 1, bar))
    model = FormationModel(np.array([1.0, 2.0]), (goal,), cons, params=PARAMS)
    target = np.stack([x0, x1])
    da = 0.01
    start = np.stack([x0 + [0.01, 0.0], x0 + [0.01, 0.0] + bar * np.array([np.cos(ang + da), np.sin(ang + da)])])
    rate = _rate(model, LawState.at_rest(start[None]), target)
    assert abs(rate - 1 / TAU) <= 0.05 / TAU, rate


@pytest.mark.parametrize("scale", [1.0, 10.0, 100.0])
@pytest.mark.parametrize("stiffness", [0.01, 1.0, 100.0])
def test_rigid_triangle_well_reached_at_rate_one_over_tau(scale, stiffness):
    """A rigid triangle (all three distances fixed), slots pulled outward ``scale`` times their
    distance from the centroid: the rotation mode is curved, and it converges at 1/τ."""
    tri = np.array([[0.0, 0.0], [1.2, 0.1], [0.5, 0.9]])
    c = tri.mean(axis=0)
    slots = c + (1.0 + scale) * (tri - c)  # outward along the radial directions: minimum at tri
    goal = GoalAttraction(stiffness, StaticTarget(np.zeros(2)), slots)
    cons = (RigidConstraint.from_positions(tri),)
    model = FormationModel(np.array([1.0, 2.0, 0.5]), (goal,), cons, params=PARAMS)
    rot = 0.01
    r = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    start = (tri - c) @ r.T + c + np.array([0.01, -0.005])
    rate = _rate(model, LawState.at_rest(start[None]), tri)
    assert abs(rate - 1 / TAU) <= 0.05 / TAU, rate


def test_field_multipliers_hold_the_field_even_under_the_pure_law():
    """ν = (ΔM⁻¹Δᵀ)⁺ΔM⁻¹g is the constraint's reaction to the field's pull (item 2), reported
    separately from the correction of Λh (zero under λ = I, since h lies in the tangent space)."""
    model = _circle_model(30.0)
    state = LawState.at_rest(np.array([[[0.0, 1.0]]]))
    _, info = law_step(model, state)
    np.testing.assert_allclose(info.field_multipliers, [[-29.0]], rtol=1e-12)  # g·n = 1 − 30
    np.testing.assert_allclose(info.field_constraint_force, [[[0.0, -29.0]]], atol=1e-12)
    np.testing.assert_allclose(info.multipliers, 0.0, atol=1e-12)
    # a steering λ asks for motion off the circle: the correction's multiplier appears
    lam = lambda_blocks(np.array([[1.0]]), np.array([[0.8]]))
    state = _on_circle(0.3)
    _, info = law_step(model, state, lam=lam)
    assert abs(info.multipliers[0, 0]) > 1e-3
    mass = np.array([[1.0, 1.0]])
    _, jac = stack_holonomic(model.holonomic, state.pos)
    # the correction's force M(Ẋ_T − Λh) = −Δᵀν (before saturation; v_max is inf here)
    np.testing.assert_allclose(
        mass * (info.vel - info.vel_des)[0], -(jac[0].T @ info.multipliers[0])[None], atol=1e-12
    )


def test_field_multipliers_are_mass_weighted():
    """Two robots of masses 1 and 4 on a bar, pulled apart: ν against the M⁻¹-weighted formula."""
    rng = np.random.default_rng(0)
    mass = np.array([1.0, 4.0])
    pos = np.array([[[0.0, 0.0], [1.0, 0.0]]])
    cons = (DistanceConstraint(0, 1, 1.0),)
    g = rng.normal(size=(1, 4))
    sp = span_modes(g, np.zeros((1, 4, 4)), mass, constraint_jacobian=stack_holonomic(cons, pos)[1])
    d = stack_holonomic(cons, pos)[1][0]
    minv = np.diag(1.0 / np.repeat(mass, 2))
    want = np.linalg.solve(d @ minv @ d.T, d @ minv @ g[0])
    np.testing.assert_allclose(sp.field_multipliers[0], want, rtol=1e-12)


def _two_circles_and_a_bar():
    cons = (
        CircleConstraint(0, np.zeros(2), 1.0),
        CircleConstraint(1, np.zeros(2), 0.5),
        DistanceConstraint(0, 1, 0.5),
    )
    push = UniformField(np.array([0.3, 1.0]), np.ones(2))
    return FormationModel(np.ones(2), (push,), cons, params=LawParams(dt=DT, tau=TAU))


def test_a_row_at_a_singular_configuration_gets_what_it_gets_alone():
    """Item 3: two circles and a bar; at [[1, 0], [0.5, 0]] every row is along x, so the rank
    drops and the tangent space is 2-dimensional there, 1-dimensional at a regular row. Batched
    with a regular row, the singular row keeps its own dimension and h, bit for bit."""
    model = _two_circles_and_a_bar()
    singular = np.array([[1.0, 0.0], [0.5, 0.0]])
    a = 0.6  # a regular configuration (three independent rows): the robots off one ray
    x0 = np.array([np.cos(a), np.sin(a)])
    x1 = 0.5 * np.array([np.cos(a - 1.0), np.sin(a - 1.0)])
    regular = np.stack([x0, x1])
    alone = diagnose(model, LawState.at_rest(singular[None]))
    assert alone.tangent_dim.tolist() == [2]
    # both robots may move only along y there (every row is along x)
    np.testing.assert_allclose(alone.h[0, :, 0], 0.0, atol=1e-12)
    assert np.all(alone.h[0, :, 1] > 0)
    for order in ((singular, regular), (regular, singular)):
        both = diagnose(model, LawState.at_rest(np.stack(order)))
        k = 0 if order[0] is singular else 1
        assert both.tangent_dim[k] == 2 and both.tangent_dim[1 - k] == 1
        assert np.array_equal(both.h[k], alone.h[0])
        assert np.array_equal(both.mu[k, :2], alone.mu[0])
        assert np.isnan(both.mu[1 - k, 1])  # the regular row has one mode; its pad is NaN
        st, info = law_step(model, LawState.at_rest(np.stack(order)))
        st1, info1 = law_step(model, LawState.at_rest(singular[None]))
        assert np.array_equal(st.pos[k], st1.pos[0])
        for f in dataclasses.fields(info):
            x, y = getattr(info, f.name)[k : k + 1], getattr(info1, f.name)
            if f.name == "mu":
                x = x[:, : y.shape[1]]
            assert np.array_equal(x, y, equal_nan=True), f.name
