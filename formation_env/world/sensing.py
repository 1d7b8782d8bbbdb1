"""Sensing: lidar ray casts and robot–robot contact counts.

``fast``: analytic rays on the part tables (:func:`formation_env.world.fast.ray_cast`,
compiled in :mod:`formation_env.world._kernels`) and circle tests between robots;
``pymunk``: ``Space.segment_query_first`` per ray and ``Space.shape_query`` per robot.
Functions take the :class:`~formation_env.world.World` whose state they read.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from formation_env import _jit
from formation_env.errors import ShapeError
from formation_env.law._checks import as_float_array
from formation_env.world import _kernels
from formation_env.world.fast import _contiguous, _ray_circles, ray_cast
from formation_env.world.spaces import OBSTACLE_RAYS

if TYPE_CHECKING:
    from formation_env.world.world import World

__all__ = ["lidar", "robot_contacts"]


def lidar(
    world: World,
    pos: np.ndarray,
    heading: np.ndarray,
    t: np.ndarray | float,
    num_rays: int,
    max_range: float,
    fov: float = 2 * np.pi,
    include_robots: bool = False,
    *,
    backend: str | None = None,
) -> np.ndarray:
    """:meth:`World.lidar` (documented there)."""
    pos = world._pos("pos", pos)
    heading = as_float_array("heading", heading, (world.num_envs, world.num_robots))
    t = world._time("t", t)
    k, first, step = ray_fan(num_rays, max_range, fov)
    backend = world._backend(backend or world.backend)
    angle0 = heading + first
    if backend == "pymunk":
        direction = _directions(angle0, step, k)
        return _lidar_pymunk(world, pos, direction, t, float(max_range), include_robots)
    # one ray: any positive step gives the same single ray and keeps the angular window finite
    reading = ray_cast(
        world.table,
        pos,
        angle0,
        step if step > 0 else 1.0,
        k,
        float(max_range),
        world.part_displacement(t),
    )
    return finish_rays(reading, pos, angle0, step, k, float(max_range), world.robot_radius, include_robots)


def ray_fan(num_rays: int, max_range: float, fov: float) -> tuple[int, float, float]:
    """``num_rays``, ``max_range`` and ``fov`` of :meth:`World.lidar` checked; returns (K, the
    first ray's angle from the heading, the angle between rays)."""
    if isinstance(num_rays, bool) or not isinstance(num_rays, int | np.integer) or num_rays < 1:
        raise ShapeError(f"num_rays: expected a positive integer, got {num_rays!r}")
    if not (
        isinstance(max_range, int | float | np.floating)
        and np.isfinite(max_range)
        and max_range > 0
    ):
        raise ShapeError(f"max_range: must be a positive length, got {max_range!r}")
    if not (isinstance(fov, int | float | np.floating) and 0 < fov <= 2 * np.pi + 1e-12):
        raise ShapeError(f"fov: must lie in (0, 2π], got {fov!r}")
    k = int(num_rays)
    if fov >= 2 * np.pi - 1e-12:
        return k, 0.0, 2 * np.pi / k
    if k == 1:
        return k, 0.0, 0.0
    return k, -0.5 * fov, fov / (k - 1)


def _directions(angle0: np.ndarray, step: float, k: int) -> np.ndarray:
    """Unit ray directions (B, N, K, 2): ray j at ``angle0 + j·step``."""
    ang = angle0[..., None] + step * np.arange(k)
    return np.stack([np.cos(ang), np.sin(ang)], axis=-1)


def finish_rays(
    reading: np.ndarray,
    pos: np.ndarray,
    angle0: np.ndarray,
    step: float,
    k: int,
    max_range: float,
    robot_radius: np.ndarray,
    include_robots: bool,
) -> np.ndarray:
    """The obstacle readings (B, N, K) of :func:`ray_cast` with the other robots' circles
    (``include_robots``), clipped to [0, 1]: the last part of :func:`lidar` (row by row the
    same values as for the whole batch)."""
    n = pos.shape[1]
    if include_robots and n > 1:
        direction = _directions(angle0, step, k)
        others = ~np.eye(n, dtype=bool)[None, :, None, :]  # (1, N, 1, N): never itself
        oz = pos[..., 0] + 1j * pos[..., 1]
        s = _ray_circles(
            oz[:, :, None, None],
            max_range * (direction[..., 0] + 1j * direction[..., 1])[..., None],
            oz[:, None, None, :],
            robot_radius,
            others,
        )  # (B, N, K, N)
        gap = np.abs(oz[:, :, None] - oz[:, None, :])
        inside = others[:, :, 0, :] & (gap <= robot_radius[None, None, :])  # (B, N, N)
        s = np.where(inside[:, :, None, :], 0.0, s)
        reading = np.minimum(reading, s.min(axis=-1))
    return np.clip(reading, 0.0, 1.0)


def _lidar_pymunk(
    world: World,
    pos: np.ndarray,
    direction: np.ndarray,
    t: np.ndarray,
    max_range: float,
    include_robots: bool,
) -> np.ndarray:
    b_, n_, k_ = direction.shape[:3]
    out = np.ones((b_, n_, k_))
    disp = world.part_displacement(t)
    ends = (pos[:, :, None, :] + max_range * direction).tolist()
    starts = pos.tolist()
    for b in range(b_):
        world._pymunk.place(b, disp)
        if include_robots:
            world._pymunk.place_robots(b, pos)
        space = world._pymunk.spaces[b]
        for i in range(n_):
            flt = world._pymunk.robot_filters[i] if include_robots else OBSTACLE_RAYS
            o = tuple(starts[b][i])
            for k in range(k_):
                info = space.segment_query_first(o, tuple(ends[b][i][k]), 0.0, flt)
                if info is not None:
                    out[b, i, k] = info.alpha
    return out


def robot_contacts(world: World, pos: np.ndarray, *, backend: str | None = None) -> np.ndarray:
    """:meth:`World.robot_contacts` (documented there)."""
    pos = world._pos("pos", pos)
    backend = world._backend(backend or world.backend)
    n = world.num_robots
    if backend == "fast" and _jit.enabled():
        out = np.empty((pos.shape[0], n), dtype=np.int64)
        _jit.pick(_kernels.contacts_kernel, pos.shape[0])(_contiguous(pos), world.robot_radius, out)
        return out
    if backend == "fast":
        gap = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
        touch = gap < world.robot_radius[:, None] + world.robot_radius[None, :]
        touch &= ~np.eye(n, dtype=bool)
        return touch.sum(axis=-1).astype(np.int64)
    out = np.zeros((world.num_envs, n), dtype=np.int64)
    for b in range(world.num_envs):
        world._pymunk.place_robots(b, pos)
        space = world._pymunk.spaces[b]
        for i, shape in enumerate(world._pymunk.robot_shapes[b]):
            out[b, i] = sum(1 for q in space.shape_query(shape) if q.contact_point_set.points)
    return out
