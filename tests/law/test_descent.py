"""The pure law never climbs φ (issue 11 item 4; DESIGN §4 step 5).

h is a descent direction, but its M-weighted projection onto Pfaffian rows need not be: 149 of
5,000 random SPD cases ascended, and a pure-law unicycle driving at a wall climbed φ. Step 5
measures the least change in the step's own metric S = M_T V |Λ| Vᵀ M_T, so that under λ = I
the result is the constrained saddle-free Newton step and gᵀẊ = −τ ẊᵀSẊ ≤ 0.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from formation_env.law import (
    CAR,
    DIFF_DRIVE,
    HOLONOMIC,
    UNICYCLE,
    CircleConstraint,
    DisplacementFormation,
    DistanceConstraint,
    DistanceFormation,
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    ObstacleGeometry,
    ObstacleRepulsion,
    RobotRepulsion,
    StaticTarget,
    TowingConstraint,
    VehicleSpec,
    diagnose,
    law_step,
    project_velocity,
    span_modes,
)

from .analytic import circle_obstacles


def _slip_rows(heading, robots, n_rob):
    b = heading.shape[0]
    rows = np.zeros((b, len(robots), n_rob, 2))
    for k, r in enumerate(robots):
        rows[:, k, r, 0] = -np.sin(heading[:, k])
        rows[:, k, r, 1] = np.cos(heading[:, k])
    return rows.reshape(b, len(robots), 2 * n_rob)


def test_random_spd_cases_never_ascend_in_the_step_metric():
    """5,000 random SPD pencils with random no-slip rows: the M-weighted projection of h ascends
    in some (the reproducer), the projection in the step's metric in none."""
    rng = np.random.default_rng(0)
    b, n_rob = 5000, 3
    n = 2 * n_rob
    a = rng.normal(size=(b, n, n))
    hess = a @ a.transpose(0, 2, 1) + 0.05 * np.eye(n)
    grad = rng.normal(size=(b, n))
    mass = rng.uniform(0.3, 3.0, (b, n_rob))
    mc = np.repeat(mass, 2, axis=1)
    heading = rng.uniform(-np.pi, np.pi, (b, 2))
    rows = _slip_rows(heading, [0, 2], n_rob)
    sp = span_modes(grad, hess, mass, mu_floor=1e-3, tau=1.0)
    assert np.all(np.einsum("bn,bn->b", grad, sp.h) < 0)
    z = np.zeros((b, n_rob, 2))
    plain = project_velocity(sp.h, mc, z, z[..., 0], linear_rows=rows).vel
    ours = project_velocity(
        sp.h, mc, z, z[..., 0], linear_rows=rows, modes=sp.modes, curvature=sp.curvature(1e-3)
    ).vel
    gn = np.linalg.norm(grad, axis=1)
    climb_plain = np.einsum("bn,bn->b", grad, plain) > 1e-12 * gn * np.linalg.norm(plain, axis=1)
    climb_ours = np.einsum("bn,bn->b", grad, ours) > 1e-12 * gn * np.linalg.norm(ours, axis=1)
    assert climb_plain.sum() > 50  # the M-weighted projection climbs in a few percent of cases
    assert not np.any(climb_ours)
    np.testing.assert_allclose(np.einsum("bkn,bn->bk", rows, ours), 0.0, atol=1e-12)


def _wall(wall_y):
    """A flat wall along y = wall_y above the robots (distance data of its face)."""

    def geo(pos, t):
        b, n = pos.shape[:2]
        normal = np.zeros((b, n, 1, 2))
        normal[..., 0, 1] = -1.0
        return ObstacleGeometry(
            (wall_y - pos[..., 1])[..., None], normal, np.full((b, n, 1), np.inf), np.ones((b, n, 1), bool)
        )

    return geo


@pytest.mark.parametrize(("heading_deg", "wall_y"), [(62.0, 0.5), (80.0, 0.3)])
def test_pure_law_unicycle_at_a_wall_never_climbs(heading_deg, wall_y):
    """A unicycle heading toward a wall, its goal along the wall: φ never rises (it rose by
    orders of magnitude with the M-weighted projection at 80°, the robot driving into the wall)."""
    goal = GoalAttraction(1.0, StaticTarget(np.array([3.0, 0.0])), np.zeros((1, 2)))
    rep = ObstacleRepulsion(1.0, 1.0, np.array([0.15]))
    veh = VehicleSpec.uniform(1, UNICYCLE, v_max=1.0, omega_max=1.0)
    model = FormationModel(np.ones(1), (goal, rep), vehicles=veh, params=LawParams(dt=0.05, tau=0.5))
    geo = _wall(wall_y)
    state = LawState.at_rest(np.zeros((1, 1, 2)), np.array([[np.deg2rad(heading_deg)]]))
    phi = []
    for _ in range(40):
        g = diagnose(model, state, geometry_fn=geo).fields.grad
        state, info = law_step(model, state, geometry_fn=geo)
        v = info.vel.reshape(1, -1)
        assert float(g[0] @ v[0]) <= 1e-12 * np.linalg.norm(g) * np.linalg.norm(v)
        phi.append(float(info.phi[0]))
    assert np.all(np.diff(phi) <= 1e-9 * np.abs(phi[:-1]))


def _random_team(rng):
    """A random team: vehicles of every kind, towing chains of holonomic robots with their bars,
    circle constraints, formation and repulsion fields, obstacles, speed limits."""
    n = int(rng.integers(2, 6))
    kinds = rng.choice([HOLONOMIC, UNICYCLE, DIFF_DRIVE, CAR], size=n)
    hol, vel = [], []
    holo = [i for i in range(n) if kinds[i] == HOLONOMIC]
    if len(holo) >= 2 and rng.random() < 0.7:  # a towing chain over the holonomic robots
        for a, b_ in itertools.pairwise(holo):
            hol.append(DistanceConstraint(a, b_, 0.8))
            vel.append(TowingConstraint(b_, a))
    elif holo and rng.random() < 0.5:
        hol.append(CircleConstraint(holo[0], np.zeros(2), 2.0))
    slots = rng.uniform(-1.0, 1.0, (n, 2))
    fields = [
        GoalAttraction(float(rng.uniform(0.2, 3.0)), StaticTarget(rng.uniform(-3, 3, 2)), slots, weights=rng.uniform(0, 1, n)),
        RobotRepulsion(np.full(n, 0.15), 0.1, 0.6),
        ObstacleRepulsion(0.3, 1.0, np.full(n, 0.15)),
    ]
    if n >= 2:
        edges = np.array([(i, i + 1) for i in range(n - 1)])
        if rng.random() < 0.5:
            fields.append(DistanceFormation(n, edges, np.full(len(edges), 0.9), weights=0.5))
        else:
            fields.append(DisplacementFormation(n, edges, slots[edges[:, 1]] - slots[edges[:, 0]], weights=0.7))
    veh = VehicleSpec(
        kinds.astype(np.int64),
        rng.uniform(0.3, 2.0, n),
        rng.uniform(0.5, 3.0, n),
        np.full(n, 1.0),
        np.full(n, 0.3),
        np.full(n, 0.5),
        np.full(n, 0.3),
    )
    params = LawParams(dt=0.05, tau=float(rng.uniform(0.3, 1.5)), mu_floor=float(10 ** rng.uniform(-3, -1)))
    model = FormationModel(rng.uniform(0.5, 2.0, n), tuple(fields), tuple(hol), tuple(vel), veh, params)
    return model


def test_pure_law_never_climbs_on_random_teams():
    """10⁴ random teams (100 structures × 100 states), 3 pure-law steps each: gᵀẊ ≤ 1e-12 |g||Ẋ|
    at every step, with vehicles of every kind and towing rows."""
    rng = np.random.default_rng(7)
    geo = circle_obstacles(np.array([[1.5, 0.5], [-1.0, -1.5]]), np.array([0.4, 0.6]))
    worst = -np.inf
    for _ in range(100):
        model = _random_team(rng)
        n = model.num_robots
        b = 100
        pos = rng.uniform(-3.0, 3.0, (b, n, 2))
        # holonomic constraints: start on them (project), away from the obstacles' insides
        pos = model.project(pos).pos
        state = LawState.at_rest(pos, rng.uniform(-np.pi, np.pi, (b, n)))
        for _ in range(3):
            g = diagnose(model, state, geometry_fn=geo).fields.grad / model.params.tau
            state, info = law_step(model, state, geometry_fn=geo)
            v = info.vel.reshape(b, -1)
            lhs = np.einsum("bn,bn->b", g, v)
            bound = 1e-12 * np.linalg.norm(g, axis=1) * np.linalg.norm(v, axis=1)
            worst = max(worst, float(np.max(lhs - bound)))
            assert np.all(lhs <= bound), (lhs - bound).max()
    assert worst <= 0.0
