"""Frames put things where the camera and pymunk say they are."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.render import Camera, Renderer, scene_bounds
from formation_env.render.errors import RenderError
from formation_env.render.frame import MOVING, OBSTACLE

from .conftest import pixel, rollout, with_positions


def test_camera_maps_world_y_up_to_pixel_rows_down():
    cam = Camera((0.0, 0.0, 10.0, 5.0), (200, 100))
    assert cam.scale == 20.0
    np.testing.assert_allclose(cam.to_pixels([0.0, 5.0]), [0.0, 0.0])  # top-left corner
    np.testing.assert_allclose(cam.to_pixels([10.0, 0.0]), [200.0, 100.0])  # bottom-right
    np.testing.assert_allclose(cam.to_pixels([1.0, 1.0]), [20.0, 80.0])  # higher y, smaller row
    pts = np.random.default_rng(0).uniform(-5, 15, (50, 2))
    np.testing.assert_allclose(cam.to_world(cam.to_pixels(pts)), pts, atol=1e-12)


def test_camera_keeps_aspect_and_shows_all_bounds():
    cam = Camera((0.0, 0.0, 10.0, 10.0), (200, 100))  # square world in a wide frame
    assert cam.scale == 10.0
    x0, y0, x1, y1 = cam.view
    assert x0 <= 0 and y0 <= 0 and x1 >= 10 and y1 >= 10
    np.testing.assert_allclose(cam.to_pixels([5.0, 5.0]), [100.0, 50.0])  # centred
    with pytest.raises(RenderError, match="bounds"):
        Camera((1.0, 0.0, 0.0, 1.0), (10, 10))


def test_scene_bounds_cover_obstacles_spawn_and_goal():
    env, _ = rollout("moving_goal", 0)
    x0, y0, x1, y1 = scene_bounds(env.core)
    core = env.core
    pts = [core.scenario.nominal_spawn, core.scenario.trajectory.position(np.linspace(0, 30, 50))]
    for el in core.world.elements:
        pts.append(el.anchor[None] + el.motion.displacement(np.linspace(0, 30, 50), el.anchor))
    allp = np.concatenate(pts)
    assert np.all(allp[:, 0] > x0) and np.all(allp[:, 0] < x1)
    assert np.all(allp[:, 1] > y0) and np.all(allp[:, 1] < y1)


def test_robots_are_drawn_where_the_camera_says():
    env, states = rollout("paper_circle", 0)
    r = Renderer(env.core, size=(512, 512), overlays="none", trail_length=0)
    ang = np.deg2rad(
        [200.0, 245.0, 300.0]
    )  # lower half of the circle of eq. (20), clear of obstacles
    pos = 2.0 * np.stack([np.cos(ang), np.sin(ang)], -1)
    state = with_positions(states[0][0], pos, heading=np.zeros(3))
    frame = r.render(state, {})
    cam = r.camera
    rad = cam.length(env.core.scenario.radius)
    for i in range(3):
        c = cam.to_pixels(pos[i])
        # interior pixels off the heading mark (which points along +x from the centre)
        for d in ((0.0, 0.6), (0.0, -0.6), (-0.6, 0.0), (-0.4, 0.4)):
            assert pixel(frame, c + rad[i] * np.array(d)) == r.colors[i], (i, d)
        # y is up: the mirror image of the robot about the frame's middle row is not drawn
        mirror = np.array([c[0], cam.size[1] - c[1]])
        assert pixel(frame, mirror - np.array([0.5 * rad[i], 0.0])) != r.colors[i]
    # the robots are the lowest things in the frame: rows grow down as world y falls
    assert cam.to_pixels(pos[1])[1] > cam.to_pixels(pos[0])[1]


def _pymunk_distance(env, t, pts, moving_only=False):
    """Distance [m] from world points (K, 2) to the nearest obstacle, from pymunk's own shapes at time t."""
    import pymunk

    world = env.core.world
    world.space(0, t)  # places the moving obstacles' bodies at time t
    shapes = [
        s
        for s in world.part_shapes(0)
        if not moving_only or s.body.body_type == pymunk.Body.KINEMATIC
    ]
    return np.array(
        [min(s.point_query((float(x), float(y))).distance for s in shapes) for x, y in pts]
    )


@pytest.mark.parametrize(
    ("name", "t"), [("paper_circle", 0.0), ("swarm", 0.0), ("moving_goal", 7.3)]
)
def test_obstacles_are_drawn_where_pymunk_says(name, t):
    env, states = rollout(name, 0)
    # the swarm's course is laid out for 1,000 robots (40 m): frame its pillars, and put its 20
    # robots 10 m on from their spawn, in front of them
    bounds = (-1.0, -6.0, 14.0, 6.0) if name == "swarm" else None
    r = Renderer(env.core, size=(400, 400), overlays="none", trail_length=0, bounds=bounds)
    core = env.core
    # robots at their nominal spawn, clear of every obstacle
    spawn = core.scenario.nominal_spawn + (np.array([10.0, 0.0]) if name == "swarm" else 0.0)
    assert core.world.clearance(spawn[None], np.full(1, t)).min() > 0
    state = with_positions(states[0][0], spawn, t=t)
    frame = r.render(state, {})
    cam = r.camera
    rows, cols = np.mgrid[1:400:3, 1:400:3]
    px = np.stack([cols + 0.5, rows + 0.5], -1).reshape(-1, 2)
    world_pts = cam.to_world(px)
    dist = _pymunk_distance(env, t, world_pts)
    colors = frame[rows.reshape(-1), cols.reshape(-1)]
    margin = (
        2.5 / cam.scale
    )  # anti-aliased outlines: judge pixels at least 2.5 px from the boundary
    is_static = np.all(colors == OBSTACLE, axis=-1)
    is_moving = np.all(colors == MOVING, axis=-1)
    inside = dist < -margin
    outside = dist > margin
    assert inside.sum() > 50
    assert np.all((is_static | is_moving)[inside])
    assert not np.any((is_static | is_moving)[outside])
    if name == "moving_goal":
        # moving obstacles are drawn at their pose at the state's time, in their own colour
        now = _pymunk_distance(env, t, world_pts, moving_only=True) < -margin
        rest = _pymunk_distance(env, 0.0, world_pts, moving_only=True) < -margin
        assert now.sum() > 20 and np.all(is_moving[now])
        assert np.any(rest & ~now)  # they have moved: part of their rest pose is empty now
        assert not np.any(is_moving[rest & outside])


@pytest.mark.parametrize("name", ["corridor", "towing_chain", "rigid_transport", "unicycle_line"])
def test_frames_are_not_blank(name):
    env, states = rollout(name, 15)
    r = Renderer(env.core, overlays="all")
    frames = [r.render(s, last) for s, last in states]
    f = frames[-1]
    assert f.std() > 10
    assert len(np.unique(f.reshape(-1, 3), axis=0)) > 50
    assert not np.array_equal(frames[0], frames[-1])  # robots moved


def test_renderer_rejects_bad_arguments():
    env, _ = rollout("corridor", 0)
    with pytest.raises(RenderError, match="size"):
        Renderer(env.core, size=(0, 100))
    with pytest.raises(RenderError, match="size"):
        Renderer(env.core, size=(100, -1))
    with pytest.raises(RenderError, match="fps"):
        Renderer(env.core, fps=0)
    with pytest.raises(RenderError, match="unknown overlay"):
        Renderer(env.core, overlays=["heatmap", "sparkles"])
    with pytest.raises(RenderError, match="mode"):
        Renderer(env.core, mode="ansi")


def test_frame_array_matches_pygame_pixels():
    # the fast buffer read-out gives exactly pygame's own RGB bytes
    env, states = rollout("swarm", 5)
    r = Renderer(env.core, overlays="all")
    surface = r.draw(*states[-1])
    want = np.frombuffer(r.pg.image.tobytes(surface, "RGB"), np.uint8).reshape(
        *surface.get_size()[::-1], 3
    )
    np.testing.assert_array_equal(r.frame(*states[-1]), want)


def test_trails_follow_rendered_steps():
    env, states = rollout("corridor", 8)
    r = Renderer(env.core, trail_length=5)
    for s, last in states:
        r.render(s, last)
    assert [len(t) for t in r._trails] == [5] * 4  # capped at trail_length
    np.testing.assert_array_equal(r._trails[0][-1], states[-1][0].law.pos[0, 0])
    r.render(*states[-1])  # the same step again (human mode renders in step(), then render())
    assert len(r._trails[0]) == 5
    np.testing.assert_array_equal(r._trails[0][-2], states[-2][0].law.pos[0, 0])
    r.render(*states[0])  # steps went back: a new episode, trails restart
    assert [len(t) for t in r._trails] == [1] * 4
