"""The camera modes (follow, fixed, reach) and the marker legend."""

import numpy as np
import pytest

import formation_env
from formation_env.config import load_config
from formation_env.errors import ConfigError
from formation_env.render import Renderer, camera_for, scene_bounds
from formation_env.render.camera import follow_view, reach_bounds
from formation_env.render.errors import RenderError

from .conftest import pixel, rollout, with_positions


def _inside(cam, pos, radius):
    """Every robot disc wholly inside the frame of ``cam``."""
    w, h = cam.size
    px = cam.to_pixels(np.asarray(pos))
    r = cam.length(np.asarray(radius))
    return bool(np.all(px[:, 0] - r >= 0) and np.all(px[:, 0] + r <= w)
                and np.all(px[:, 1] - r >= 0) and np.all(px[:, 1] + r <= h))


def test_camera_mode_is_validated_in_the_config_and_the_renderer():
    assert load_config("u_trap").render.camera == "follow"
    with pytest.raises(ConfigError, match=r"render\.camera: Input should be 'follow', 'fixed' or 'reach'"):
        load_config("u_trap", {"render.camera": "orbit"})
    env, _ = rollout("u_trap", 0)
    with pytest.raises(RenderError, match=r"camera: expected one of \['follow', 'fixed', 'reach'\]"):
        Renderer(env.core, camera="orbit")


@pytest.mark.parametrize("far", [[30.0, 12.0], [-25.0, -40.0]])
def test_default_camera_keeps_a_robot_driven_far_away_in_the_frame(far):
    # u_trap has no walls: nothing stops a policy from driving a robot anywhere
    env = formation_env.parallel_env("u_trap", render_mode="rgb_array")
    env.reset(seed=0)
    state = env.core_state
    pos = np.array(state.law.pos[0])
    pos[0] = far
    moved = with_positions(state, pos, heading=np.zeros(len(pos)))
    r = Renderer(env.core, overlays="none", trail_length=0)  # the config's default camera
    assert r.camera_mode == "follow"
    frame = r.render(moved, {})
    radius = env.core.scenario.radius
    assert _inside(r.camera, pos, radius)
    for i in range(len(pos)):  # each robot's colour left of its centre (off the heading mark)
        c = r.camera.to_pixels(pos[i]) - [0.6 * r.camera.length(radius[i]), 0.0]
        assert pixel(frame, c) == r.colors[i]
    # the other robots stayed home, so the view zoomed out to hold the whole team
    assert r.camera.scale < r.base_camera.scale


def test_env_render_follows_the_team_and_returns_to_the_base_view():
    env = formation_env.parallel_env("u_trap", render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    r = env._renderer
    assert r.camera == r.base_camera
    state = env.core_state
    away = np.array(state.law.pos[0]) + np.array([0.0, 9.0])  # the whole team, 9 m up
    r.render(with_positions(state, away), {})
    assert r.camera != r.base_camera and _inside(r.camera, away, env.core.scenario.radius)
    assert r.camera.scale == pytest.approx(r.base_camera.scale)  # a pan, no zoom: it fits
    # the least pan: the team sits at the view's top edge margin, not in the middle
    top = r.camera.to_pixels(away)[:, 1].min() - r.camera.length(0.15)
    assert top == pytest.approx(24.0)
    r.render(state, {})  # back in the base view: the base camera again
    assert r.camera == r.base_camera


def test_follow_view_is_the_base_view_while_everyone_is_in_it():
    env, states = rollout("corridor", 40)
    base = camera_for(env.core)
    for state, _ in states:
        assert follow_view(base, state.law.pos[0], env.core.scenario.radius) is base


def test_fixed_camera_lets_robots_leave():
    env, states = rollout("u_trap", 0)
    state = states[0][0]
    pos = np.array(state.law.pos[0])
    pos[0] = [30.0, 12.0]
    r = Renderer(env.core, overlays="none", trail_length=0, camera="fixed")
    r.render(with_positions(state, pos), {})
    assert r.camera == r.base_camera and not _inside(r.camera, pos, env.core.scenario.radius)


def test_reach_camera_covers_everywhere_a_robot_can_get():
    env, states = rollout("u_trap", 0)
    cfg = env.core.config
    travel = cfg.law.v_max * cfg.episode.max_cycles * cfg.law.dt  # 20 m
    b = reach_bounds(env.core)
    spawn = env.core.scenario.nominal_spawn
    assert b[0] <= spawn[:, 0].min() - travel and b[2] >= spawn[:, 0].max() + travel
    assert b[1] <= spawn[:, 1].min() - travel and b[3] >= spawn[:, 1].max() + travel
    r = Renderer(env.core, overlays="none", trail_length=0, camera="reach")
    state = states[0][0]
    pos = np.array(state.law.pos[0])
    pos[0] = spawn[0] + [travel * 0.7, -travel * 0.7]  # as far as a robot gets diagonally
    r.render(with_positions(state, pos), {})
    assert r.camera == r.base_camera and _inside(r.camera, pos, env.core.scenario.radius)


def test_reach_camera_stops_at_an_arena():
    env, _ = rollout("rigid_transport", 0)
    walls = env.core.config.obstacles[0].bounds
    b = reach_bounds(env.core, margin=0.0)
    s = scene_bounds(env.core, margin=0.0)
    # the arena holds the robots: nothing beyond the walls and the scene itself
    assert b[0] >= min(walls[0], s[0]) - 1e-9 and b[2] <= max(walls[2], s[2]) + 1e-9
    assert b[1] >= min(walls[1], s[1]) - 1e-9 and b[3] <= max(walls[3], s[3]) + 1e-9


def test_follow_camera_with_a_heat_map_redraws_it_for_the_view():
    env, states = rollout("u_trap", 0)
    state = states[0][0]
    r = Renderer(env.core, overlays=["heatmap"], trail_length=0)
    r.render(state, {})
    base_field = r.field
    away = np.array(state.law.pos[0]) + [0.0, 9.0]
    frame = r.render(with_positions(state, away), {})
    assert r.field is not base_field and r.field.camera == r.camera
    assert r.field._scale == base_field._scale  # colours keep the episode's scale
    assert frame.std() > 5  # a map was drawn, not a blank
    r.render(state, {})
    assert r.field is base_field


# ----------------------------------------------------------------------------- legend


def _frames(name, overlays, size=None, steps=3):
    env, states = rollout(name, steps)
    r = Renderer(env.core, overlays=overlays, size=size)
    return [r.render(*s) for s in states], r


@pytest.mark.parametrize("name", ["u_trap", "corridor", "paper_circle"])
def test_legend_is_on_by_default_and_drawn_in_the_bottom_right_corner(name):
    with_legend, r = _frames(name, None)
    without, _ = _frames(name, ["markers", "text"])
    assert "legend" in r.overlays
    h, w, _ = with_legend[0].shape
    lw, lh = r._legend.get_width(), r._legend.get_height()
    for a, b in zip(with_legend, without):
        diff = np.any(a != b, axis=-1)
        assert diff.sum() > 500  # the panel and its symbols
        rows, cols = np.nonzero(diff)
        # only inside the legend's rectangle, bottom right
        assert rows.min() >= h - lh - 6 and cols.min() >= w - lw - 6
        assert rows.max() < h - 6 and cols.max() < w - 6


def test_legend_lists_what_the_frame_draws():
    from formation_env.render.frame import _legend_entries

    _, r = _frames("u_trap", "all", steps=0)
    kinds = [k for k, _ in _legend_entries(r)]
    assert kinds == ["goal", "slot", "template", "span", "velocity", "collision", "|c|", "|c'|"]
    _, r = _frames("paper_circle", ["markers"], steps=0)  # no formation field; a circle constraint
    assert [k for k, _ in _legend_entries(r)] == ["goal", "slot", "collision", "violated"]


def test_legend_is_skipped_where_the_frame_has_no_room():
    small, r = _frames("u_trap", None, size=(160, 120), steps=0)
    plain, _ = _frames("u_trap", ["markers", "text"], size=(160, 120), steps=0)
    assert r._legend is False and np.array_equal(small[0], plain[0])


def test_legend_and_camera_never_change_observations():
    a = formation_env.parallel_env("u_trap")
    b = formation_env.parallel_env("u_trap", render_mode="rgb_array")
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    from formation_env.render import attach_renderer

    attach_renderer(b, overlays="all")
    rng = np.random.default_rng(0)
    for _ in range(30):
        b.render()
        acts = {k: rng.uniform(-1, 1, 2).astype(np.float32) for k in a.agents}
        oa, ra, *_ = a.step(acts)
        ob, rb, *_ = b.step(acts)
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
            assert ra[k] == rb[k]
