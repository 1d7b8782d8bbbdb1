"""The φ_ext heat map: correct values, computed once for a static field, recomputed when things move."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.render import Renderer, probe_potential

from .conftest import rollout


def _firas(d, eta, d0, dmin):
    de = np.maximum(d, dmin)
    return np.where(d < d0, 0.5 * eta * (1 / de - 1 / d0) ** 2, 0.0)


@pytest.mark.parametrize(
    ("name", "t"), [("paper_circle", 0.0), ("rigid_transport", 0.0), ("moving_goal", 5.0)]
)
def test_probe_potential_matches_goal_plus_firas_from_pymunk(name, t):
    env, _ = rollout(name, 0)
    core = env.core
    cfg = core.config
    goal = np.array([0.7, -0.4])
    world = core.world
    world.space(0, t)
    shapes = world.part_shapes(0)
    radius = float(np.mean(core.scenario.radius))
    rng = np.random.default_rng(1)
    x0, y0, x1, y1 = cfg.render.bounds
    pts = rng.uniform([x0, y0], [x1, y1], (400, 2))
    # every shipped obstacle is one convex pymunk shape per distance-field element
    dist = np.array([[s.point_query(tuple(p)).distance for s in shapes] for p in pts])
    free = dist.min(axis=1) - radius > 0.05
    pts, dist = pts[free], dist[free]
    e = np.linalg.norm(pts - goal, axis=1)
    k, h = cfg.goal.stiffness, cfg.goal.huber_radius
    want = k * np.where(e > h, h * (e - 0.5 * h), 0.5 * e * e)
    rep = cfg.fields.obstacle
    want = want + _firas(dist - radius, rep.eta, rep.d0, rep.min_clearance).sum(axis=1)
    got = probe_potential(core, pts, goal, t)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_static_field_is_computed_once():
    env, states = rollout("corridor", 12)
    r = Renderer(env.core, size=(512, 512), overlays=["heatmap", "contours"])
    first = r.render(*states[0])
    for s, last in states[1:]:
        r.render(s, last)
    assert r.field.static
    assert r.field.computations == 1
    assert r.static_builds == 1  # the cached background (heat map + static obstacles) is reused
    r.reset()  # a new episode with the same goal: still nothing to recompute
    again = r.render(*states[0])
    assert r.field.computations == 1
    np.testing.assert_array_equal(first, again)


def test_field_is_recomputed_when_obstacles_move():
    env, states = rollout("moving_goal", 6)
    r = Renderer(env.core, size=(256, 256), overlays=["heatmap"])
    frames = [r.render(s, last) for s, last in states]
    assert not r.field.static
    assert r.field.computations == len(states)  # every step moves the obstacles and the goal
    grid0 = r.field.values(*_inputs(env, states[0][0]))
    grid1 = r.field.values(*_inputs(env, states[-1][0]))
    assert not np.array_equal(grid0, grid1)
    assert not np.array_equal(frames[0], frames[-1])
    count = r.field.computations
    r.render(*states[-1])  # the state whose grid was computed last: cached
    assert r.field.computations == count


def _inputs(env, state):
    goal = env.core.scenario.goal_position(state.goal, state.law.t)[0]
    return goal, float(state.law.t[0])


def test_heatmap_changes_the_frame_and_is_brightest_at_obstacles():
    env, states = rollout("paper_circle", 0)
    plain = Renderer(env.core, overlays="none", trail_length=0).render(*states[0])
    heat = Renderer(env.core, overlays=["heatmap"], trail_length=0)
    f = heat.render(*states[0])
    assert np.mean(np.any(plain != f, axis=-1)) > 0.5  # the map covers the free space
    u = heat.field.normalised(*_inputs(env, states[0][0]))
    goal_cell = heat.camera.to_pixels(np.array([0.0, 0.0])) // heat.field.cell
    assert u[int(goal_cell[1]), int(goal_cell[0])] < 0.2  # the goal basin is low
    assert u.max() == 1.0  # FIRAS peaks saturate
