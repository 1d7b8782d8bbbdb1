"""Rendering: frames, overlays, the human window and video (DESIGN §9: above the envs).

    env = formation_env.parallel_env("corridor", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()                                   # (H, W, 3) uint8, y up
    attach_renderer(env, overlays=["heatmap", "span"])     # choose overlays / size
    frames = record_episode("corridor", "pure", max_steps=50)    # (T, H, W, 3)
    record_episode(env, "random", "episode.mp4", seed=1)   # mp4 or gif by suffix

pygame and imageio load lazily; without them a :class:`MissingDependencyError` names the
``formation_env[render]`` extra. ``rgb_array`` never needs a display; ``human`` without one
warns once and draws offscreen.
"""

from __future__ import annotations

from formation_env.render._backend import HeadlessDisplayWarning
from formation_env.render.camera import Camera, camera_for, check_size, scene_bounds
from formation_env.render.errors import DisplayUnavailableError, MissingDependencyError, RenderError
from formation_env.render.field import FieldMap, probe_potential
from formation_env.render.frame import (
    DEFAULT_OVERLAYS,
    OVERLAYS,
    Renderer,
    attach_renderer,
    check_overlays,
    robot_colors,
)
from formation_env.render.video import (
    Recording,
    check_fps,
    check_output_path,
    make_policy,
    record_episode,
    write_video,
)

__all__ = [
    "DEFAULT_OVERLAYS",
    "OVERLAYS",
    "Camera",
    "DisplayUnavailableError",
    "FieldMap",
    "HeadlessDisplayWarning",
    "MissingDependencyError",
    "Recording",
    "RenderError",
    "Renderer",
    "attach_renderer",
    "camera_for",
    "check_fps",
    "check_output_path",
    "check_overlays",
    "check_size",
    "make_policy",
    "probe_potential",
    "record_episode",
    "robot_colors",
    "scene_bounds",
    "write_video",
]
