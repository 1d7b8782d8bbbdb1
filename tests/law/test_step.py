"""One step of the law (DESIGN §4 steps 1–8): long-rollout constraint checks, determinism, invariance."""

import numpy as np
import pytest

from formation_env.law import (
    CAR,
    DIFF_DRIVE,
    UNICYCLE,
    CircleConstraint,
    CirclePath,
    CollinearConstraint,
    DistanceConstraint,
    DistanceFormation,
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    ObstacleRepulsion,
    RigidConstraint,
    RobotRepulsion,
    StaticTarget,
    TowingConstraint,
    VehicleSpec,
    lambda_blocks,
    law_step,
    stack_holonomic,
)

from .analytic import circle_obstacles


def paper_circle_model(radius=2.0, integrator="euler", moving_goal=True):
    """The paper's §4 example: 3 point masses of different masses on a circle of radius R, obstacles."""
    mass = np.array([1.0, 2.0, 3.0])
    cons = tuple(CircleConstraint(i, np.zeros(2), radius) for i in range(3))
    # a goal circling the team keeps it moving along the constraint circle for the whole rollout
    target = CirclePath(np.zeros(2), 3.0, 0.3) if moving_goal else StaticTarget(np.array([0.0, 4.0]))
    goal = GoalAttraction(1.0, target, np.zeros((3, 2)))
    obst = ObstacleRepulsion(0.5, 1.0, np.full(3, 0.15))
    rep = RobotRepulsion(np.full(3, 0.15), 0.2, 0.8)
    params = LawParams(dt=0.05, tau=0.5, integrator=integrator)
    model = FormationModel(
        mass, (goal, obst, rep), cons, vehicles=VehicleSpec.uniform(3, v_max=2.0), params=params
    )
    geo = circle_obstacles(np.array([[2.6, 1.2], [-2.7, -0.5]]), np.array([0.4, 0.5]))
    ang = np.array([0.3, 2.4, 4.4])
    pos = radius * np.stack([np.cos(ang), np.sin(ang)], -1)[None]
    return model, geo, pos


@pytest.mark.slow
def test_paper_circle_1e5_random_lambda_steps_keep_constraints():
    model, geo, pos = paper_circle_model()
    rng = np.random.default_rng(0)
    state = LawState.at_rest(pos)
    worst_c = worst_v = 0.0
    moved = 0.0
    for _ in range(100_000):
        lam = lambda_blocks(rng.uniform(0.0, 2.0, (1, 3)), rng.uniform(-1.4, 1.4, (1, 3)))
        new, info = law_step(model, state, lam=lam, geometry_fn=geo)
        worst_c = max(worst_c, float(info.holonomic_residual.max()))
        worst_v = max(worst_v, float(info.velocity_residual.max()))
        moved += float(np.abs(new.pos - state.pos).sum())
        state = new
    c, _ = stack_holonomic(model.holonomic, state.pos)
    assert worst_c <= 1e-9 and np.max(np.abs(c)) <= 1e-9
    assert worst_v <= 1e-9
    assert moved > 100.0  # the team really moved along the circle


def test_paper_circle_rk4_keeps_constraints_and_reaches_rest():
    model, geo, pos = paper_circle_model(integrator="rk4", moving_goal=False)
    state = LawState.at_rest(pos)
    for _ in range(400):
        state, info = law_step(model, state, geometry_fn=geo)
        assert info.holonomic_residual.max() <= 1e-9
    # under the pure law the team settles: the robots nearest the goal gather at the top
    assert np.max(np.abs(info.vel)) < 1e-3


def _unicycle_line(spec_kind=UNICYCLE, b=1):
    n = 3
    spacing = 0.8
    # a straight rigid line: two bars and a collinearity row (three bars between collinear
    # points would leave the middle robot free to move sideways to first order)
    cons = (
        DistanceConstraint(0, 1, spacing),
        DistanceConstraint(1, 2, spacing),
        CollinearConstraint(0, 1, 2),
    )
    offsets = np.array([[-spacing, 0.0], [0.0, 0.0], [spacing, 0.0]])
    goal = GoalAttraction(1.0, StaticTarget(np.array([0.0, 6.0])), offsets)
    veh = VehicleSpec.uniform(
        n,
        spec_kind,
        v_max=1.0,
        omega_max=1.5,
        wheel_speed_max=1.0,
        track_width=0.3,
        steer_max=0.5,
        wheelbase=0.4,
    )
    model = FormationModel(
        np.ones(n), (goal,), cons, vehicles=veh, params=LawParams(dt=0.05, tau=1.0)
    )
    pos = np.tile(offsets + np.array([1.0, 0.0]), (b, 1, 1))
    heading = np.tile(np.array([0.3, 1.2, 2.0]), (b, 1))
    return model, LawState.at_rest(pos, heading)


@pytest.mark.parametrize("kind", [UNICYCLE, DIFF_DRIVE])
def test_nonholonomic_vehicles_in_rigid_line(kind):
    model, state = _unicycle_line(kind)
    start_err = np.linalg.norm(state.pos[0, 1] - np.array([0.0, 6.0]))
    for _ in range(1500):
        state, info = law_step(model, state)
        assert info.velocity_residual.max() <= 1e-9
        assert info.holonomic_residual.max() <= 1e-9
        # the applied velocity is along the heading the robot turned to in this step (no slip)
        h1 = state.heading
        side = -np.sin(h1) * info.vel[..., 0] + np.cos(h1) * info.vel[..., 1]
        assert np.max(np.abs(side)) <= 1e-9
        assert np.all(np.abs(info.omega) <= 1.5 + 1e-12)
        speed = np.linalg.norm(info.vel, axis=-1)
        if kind == DIFF_DRIVE:
            wheels = speed + 0.5 * np.abs(info.omega) * 0.3
            assert np.all(wheels <= 1.0 + 1e-9)
    end_err = np.linalg.norm(state.pos[0, 1] - np.array([0.0, 6.0]))
    assert end_err < 0.1 * start_err


def test_car_like_team_in_a_soft_formation():
    # Car-like robots cannot turn on the spot; rigidly joined cars with crossed headings cannot
    # move at all (no-slip + bar rows leave only Ẋ = 0), so cars keep formation by a field.
    n = 3
    offsets = np.array([[-1.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    goal = GoalAttraction(1.0, StaticTarget(np.array([2.0, 8.0])), offsets)
    form = DistanceFormation(n, np.array([[0, 1], [1, 2]]), np.array([1.0, 1.0]), weights=0.5)
    veh = VehicleSpec.uniform(n, CAR, v_max=1.0, steer_max=0.5, wheelbase=0.4)
    model = FormationModel(np.ones(n), (goal, form), vehicles=veh, params=LawParams(dt=0.05))
    state = LawState.at_rest(offsets.copy()[None], np.array([[0.5, 1.0, 1.5]]))
    for _ in range(800):
        state, info = law_step(model, state)
        h1 = state.heading
        side = -np.sin(h1) * info.vel[..., 0] + np.cos(h1) * info.vel[..., 1]
        assert np.max(np.abs(side)) <= 1e-9
        # a car turns only while it moves: |ω| ≤ |v| tan δ_max / L at the speed it applies
        speed = np.linalg.norm(info.vel, axis=-1)
        assert np.all(np.abs(info.omega) <= speed * np.tan(0.5) / 0.4 * (1 + 1e-9) + 1e-12)
    err = np.linalg.norm(state.pos[0] - (np.array([2.0, 8.0]) + offsets), axis=-1)
    assert np.all(err < 0.5)


def test_towing_chain_trailers_follow_their_leader():
    n, bar = 4, 0.7
    hol = tuple(DistanceConstraint(i - 1, i, bar) for i in range(1, n))
    tow = tuple(TowingConstraint(i, i - 1) for i in range(1, n))
    goal = GoalAttraction(
        1.0, StaticTarget(np.array([5.0, 3.0])), np.zeros((n, 2)), weights=np.array([1.0, 0, 0, 0])
    )
    model = FormationModel(
        np.ones(n), (goal,), hol, tow, VehicleSpec.uniform(n, v_max=1.0), LawParams(dt=0.05)
    )
    pos = np.array([[[0.0, 0.0], [-0.7, 0.0], [-1.4, 0.0], [-2.1, 0.0]]])
    state = LawState.at_rest(pos)
    for _ in range(600):
        prev = state.pos
        state, info = law_step(model, state)
        assert info.velocity_residual.max() <= 1e-9
        assert info.holonomic_residual.max() <= 1e-9
        # each trailer's velocity lies along its bar at the start of the step (towed, never slid sideways)
        for i in range(1, n):
            e = prev[0, i - 1] - prev[0, i]
            assert abs(e[0] * info.vel[0, i, 1] - e[1] * info.vel[0, i, 0]) <= 1e-8
    assert np.linalg.norm(state.pos[0, 0] - np.array([5.0, 3.0])) < 0.05
    # trailers line up behind the leader, trailing back toward where it came from
    d = state.pos[0, 1:] - state.pos[0, :-1]
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), bar, atol=1e-9)
    assert np.all(d @ np.array([5.0, 3.0]) < 0)


def _random_team(rng, b):
    model, geo, _ = paper_circle_model()
    ang = rng.uniform(0, 2 * np.pi, (b, 3))
    return model, geo, LawState.at_rest(2.0 * np.stack([np.cos(ang), np.sin(ang)], -1))


def test_batch_of_k_equals_k_runs_of_one_bit_for_bit():
    rng = np.random.default_rng(7)
    b = 5
    model, geo, state = _random_team(rng, b)
    lams = [lambda_blocks(rng.uniform(0, 2, (b, 3)), rng.uniform(-1, 1, (b, 3))) for _ in range(30)]
    batched = state
    singles = [LawState.at_rest(state.pos[k : k + 1]) for k in range(b)]
    for lam in lams:
        batched, info_b = law_step(model, batched, lam=lam, geometry_fn=geo)
        outs = [
            law_step(model, s, lam=lam[k : k + 1], geometry_fn=geo) for k, s in enumerate(singles)
        ]
        singles = [o[0] for o in outs]
        np.testing.assert_array_equal(np.concatenate([s.pos for s in singles]), batched.pos)
        np.testing.assert_array_equal(np.concatenate([o[1].h for o in outs]), info_b.h)
        np.testing.assert_array_equal(
            np.concatenate([o[1].multipliers for o in outs]), info_b.multipliers
        )


def _rigid_triangle_model(center_goal, rot, perm, shift):
    """A transformed copy of a rigid-triangle team with a distance formation and obstacles."""
    base = np.array([[0.0, 0.0], [1.0, 0.0], [0.4, 0.8]])
    mass = np.array([1.0, 2.0, 0.5])
    inv = np.argsort(perm)  # new index of old robot k is inv[k]
    pairs = np.array([[inv[0], inv[1]], [inv[1], inv[2]]])
    lengths = np.linalg.norm(base[[1, 2]] - base[[0, 1]], axis=1)
    rigid = RigidConstraint(pairs, lengths)
    bar = DistanceConstraint(int(inv[0]), int(inv[2]), float(np.linalg.norm(base[2] - base[0])))
    r = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    goal = GoalAttraction(
        1.0,
        StaticTarget(r @ center_goal + shift),
        np.zeros((3, 2)),
        weights=np.array([1.0, 0.5, 2.0])[perm],
    )
    form = DistanceFormation(
        3, np.array([[inv[0], inv[1]], [inv[1], inv[2]]]), np.array([1.0, 1.3])
    )
    obst = circle_obstacles(
        (r @ np.array([[1.5, 1.5], [-1.0, 2.0]]).T).T + shift, np.array([0.3, 0.4])
    )
    model = FormationModel(
        mass[perm],
        (goal, form, ObstacleRepulsion(0.3, 1.0, np.full(3, 0.1))),
        (rigid, bar),
        params=LawParams(dt=0.05, tau=0.8),
    )
    pos = (r @ base.T).T + shift
    return model, obst, LawState.at_rest(pos[perm][None])


def test_invariance_under_translation_rotation_relabelling():
    goal = np.array([2.0, 3.0])
    ident = np.arange(3)
    ref_model, ref_geo, ref = _rigid_triangle_model(goal, 0.0, ident, np.zeros(2))
    rot, shift, perm = 0.9, np.array([-3.0, 7.5]), np.array([2, 0, 1])
    m2, g2, s2 = _rigid_triangle_model(goal, rot, perm, shift)
    r = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    for _ in range(60):
        ref, _ = law_step(ref_model, ref, geometry_fn=ref_geo)
        s2, _ = law_step(m2, s2, geometry_fn=g2)
    mapped = (r @ ref.pos[0].T).T + shift
    np.testing.assert_allclose(s2.pos[0], mapped[perm], atol=1e-9)
    assert (
        np.linalg.norm(ref.pos[0] - _rigid_triangle_model(goal, 0.0, ident, np.zeros(2))[2].pos[0])
        > 0.5
    )


def test_rk4_is_fourth_order_on_a_linear_well():
    exact = 2.0 * np.exp(-1.0)
    errs = {}
    for integ in ("euler", "rk4"):
        goal = GoalAttraction(1.0, StaticTarget(np.zeros(2)), np.zeros((1, 2)))
        model = FormationModel(
            np.ones(1), (goal,), params=LawParams(dt=0.1, tau=1.0, integrator=integ)
        )
        s = LawState.at_rest(np.array([[[2.0, 0.0]]]))
        for _ in range(10):
            s, _ = law_step(model, s)
        errs[integ] = abs(s.pos[0, 0, 0] - exact)
    assert errs["rk4"] < 1e-6 < 1e-2 < errs["euler"]


def test_substeps_match_smaller_dt():
    goal = GoalAttraction(1.0, StaticTarget(np.zeros(2)), np.zeros((1, 2)))
    a = FormationModel(np.ones(1), (goal,), params=LawParams(dt=0.1, substeps=4))
    b = FormationModel(np.ones(1), (goal,), params=LawParams(dt=0.025))
    sa = sb = LawState.at_rest(np.array([[[2.0, 1.0]]]))
    for _ in range(5):
        sa, _ = law_step(a, sa)
        for _ in range(4):
            sb, _ = law_step(b, sb)
    np.testing.assert_allclose(sa.pos, sb.pos, rtol=1e-12)
    np.testing.assert_allclose(sa.t, 0.5)


def test_group_saturation_scales_a_constrained_group_together():
    # two robots on a bar pulled hard; a third free robot: the bar pair shares one factor
    cons = (DistanceConstraint(0, 1, 1.0),)
    goal = GoalAttraction(
        1.0, StaticTarget(np.array([10.0, 0.0])), np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    )
    model = FormationModel(np.ones(3), (goal,), cons, vehicles=VehicleSpec.uniform(3, v_max=0.5))
    state = LawState.at_rest(np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]]))
    _, info = law_step(
        model, state, lam=lambda_blocks(np.array([[1.0, 0.5, 1.0]]), np.zeros((1, 3)))
    )
    speed = np.linalg.norm(info.vel[0], axis=-1)
    assert np.all(speed <= 0.5 + 1e-12)
    assert info.saturation[0, 0] == info.saturation[0, 1] < 1.0
    np.testing.assert_allclose(speed[2], 0.5)
    e = np.array([1.0, 0.0])
    assert abs(e @ (info.vel[0, 1] - info.vel[0, 0])) < 1e-12  # bar kept
