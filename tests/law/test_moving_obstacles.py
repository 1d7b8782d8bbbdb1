"""Moving obstacles make φ_ext time-dependent (issue 11 item 8; DESIGN §4 step 3).

A kinematic shape translating with velocity ṡ makes the FIRAS term φ(x − s(t)); its gradient's
time derivative is ∂g/∂t = −∇²φ ṡ, which the law adds as feed-forward like a moving goal's.
"""

from __future__ import annotations

import numpy as np
import pytest

from formation_env import _jit
from formation_env.law import (
    FieldContext,
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    ObstacleGeometry,
    ObstacleRepulsion,
    StaticTarget,
    diagnose,
    evaluate_fields,
    law_step,
)


def _disc_geometry(pos, t, centre0, vel, radius):
    """Distance data of a disc of ``radius`` whose centre moves as centre0 + vel t."""
    c = centre0[None] + t[:, None] * vel[None]  # (B, 2)
    e = pos - c[:, None, :]
    r = np.linalg.norm(e, axis=-1)
    u = e / r[..., None]
    b, n = pos.shape[:2]
    return ObstacleGeometry(
        (r - radius)[..., None],
        u[:, :, None, :],
        r[..., None],
        np.ones((b, n, 1), dtype=bool),
        np.broadcast_to(vel, (b, n, 1, 2)).copy(),
    )


@pytest.mark.parametrize("jit", [True, False])
def test_grad_t_is_the_time_derivative_of_the_gradient(monkeypatch, jit):
    if jit and not _jit.enabled():
        pytest.skip("numba kernels switched off")
    monkeypatch.setattr(_jit, "_enabled", jit)
    rng = np.random.default_rng(0)
    b, n = 5, 3
    rep = ObstacleRepulsion(0.7, 1.5, np.full(n, 0.2))
    centre0, vel, radius = np.array([0.3, -0.2]), np.array([0.8, -0.5]), 0.6
    pos = rng.uniform(-1.2, 1.2, (b, n, 2))
    pos[np.linalg.norm(pos - centre0, axis=-1) < radius + 0.35] += 1.0  # outside the disc + radius
    t = rng.uniform(0.0, 0.5, b)
    fe = evaluate_fields([rep], pos, FieldContext(t, _disc_geometry(pos, t, centre0, vel, radius)))
    assert fe.grad_t is not None
    step = 1e-6
    gp = evaluate_fields([rep], pos, FieldContext(t + step, _disc_geometry(pos, t + step, centre0, vel, radius))).grad
    gm = evaluate_fields([rep], pos, FieldContext(t - step, _disc_geometry(pos, t - step, centre0, vel, radius))).grad
    fd = (gp - gm) / (2 * step)
    np.testing.assert_allclose(fe.grad_t, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
    assert np.abs(fe.grad_t).max() > 1e-3  # the robots are within the influence distance


def test_static_geometry_has_no_feed_forward():
    pos = np.array([[[1.0, 0.0]]])
    geo = _disc_geometry(pos, np.zeros(1), np.zeros(2), np.zeros(2), 0.5)
    geo = ObstacleGeometry(geo.distance, geo.normal, geo.rho, geo.mask)
    fe = evaluate_fields([ObstacleRepulsion(1.0, 1.0, np.array([0.1]))], pos, FieldContext(np.zeros(1), geo))
    assert fe.grad_t is None


def test_the_pure_law_steps_out_of_the_way_of_an_approaching_disc():
    """A robot resting at its goal, a disc driving straight at it: with the feed-forward the
    robot backs away before the disc arrives and keeps a larger clearance than without."""
    goal = GoalAttraction(1.0, StaticTarget(np.zeros(2)), np.zeros((1, 2)))
    rep = ObstacleRepulsion(0.5, 1.2, np.array([0.15]))
    model = FormationModel(np.ones(1), (goal, rep), params=LawParams(dt=0.05, tau=0.5))
    centre0, vel, radius = np.array([-3.0, 0.05]), np.array([1.0, 0.0]), 0.4

    def run(moving_known: bool) -> float:
        def geo(pos, t):
            g = _disc_geometry(pos, t, centre0, vel, radius)
            return g if moving_known else ObstacleGeometry(g.distance, g.normal, g.rho, g.mask)

        state = LawState.at_rest(np.zeros((1, 1, 2)))
        worst = np.inf
        for _ in range(50):  # the disc arrives at about t = 2.5 s
            state, _ = law_step(model, state, geometry_fn=geo)
            d = geo(state.pos, state.t).distance[0, 0, 0] - 0.15
            worst = min(worst, float(d))
        return worst

    without, with_ff = run(False), run(True)
    assert with_ff > without + 0.02, (without, with_ff)


def test_diagnosis_carries_the_feed_forward_into_h():
    goal = GoalAttraction(1.0, StaticTarget(np.zeros(2)), np.zeros((1, 2)))
    rep = ObstacleRepulsion(0.5, 1.2, np.array([0.15]))
    model = FormationModel(np.ones(1), (goal, rep), params=LawParams(dt=0.05, tau=0.5))
    state = LawState.at_rest(np.zeros((1, 1, 2)))
    geo = lambda pos, t: _disc_geometry(pos, t, np.array([-1.0, 0.0]), np.array([1.0, 0.0]), 0.4)  # noqa: E731
    d = diagnose(model, state, geometry_fn=geo)
    assert d.fields.grad_t is not None and d.h[0, 0, 0] > 0.0  # pushed along the disc's motion


def test_moving_goal_pure_law_gets_out_of_the_way_of_its_moving_obstacles():
    """Issue 11's scenario-level regression: with the obstacles' velocities in the law (FIRAS
    feed-forward ∂g/∂t, DESIGN §4 step 3) and pushes in the world, the pure law on moving_goal
    collided in every one of 100 seeded episodes (1.00); now at most 10% may (100 seeds in
    docs/results.md). 16 seeds here, the results' first."""
    from formation_env.agents.evaluate import evaluate

    res = evaluate("moving_goal", "pure", episodes=16, seed=0)
    rate = np.mean([r.collided for r in res])
    assert rate <= 0.10, f"pure law on moving_goal collided in {rate:.0%} of 16 episodes"
    assert np.mean([r.success for r in res]) >= 0.9
