"""Obstacle motion: velocities of kinematic shapes for the law (``ObstacleGeometry.velocity``)."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env import _jit
from formation_env.world import (
    BoxObstacle,
    CircleObstacle,
    ConstantVelocity,
    PolygonObstacle,
    SegmentObstacle,
    WaypointPath,
    World,
)

from .conftest import U_SHAPE

H = 1e-6  # central-difference step [s]


def _moving_world(b: int, n: int) -> World:
    """Static and moving shapes of every motion kind: constant velocity, looped path, a path
    that waits for its start time and one that stops at its last waypoint."""
    return World(
        [
            CircleObstacle([0.0, 0.0], 0.5),
            BoxObstacle([1.0, 0.5], [0.6, 0.3], angle=0.3, motion=ConstantVelocity([0.4, -0.25])),
            PolygonObstacle(
                [[0.2 * x - 2.0, 0.2 * y] for x, y in U_SHAPE],
                motion=WaypointPath([[-1.0, 1.5], [-2.5, -1.0]], speed=0.8, loop=True),
            ),
            SegmentObstacle(
                [1.5, -1.5],
                [2.5, -1.0],
                thickness=0.1,
                motion=WaypointPath([[3.0, 0.0], [2.0, 1.0]], speed=1.3, start_time=0.7),
            ),
            CircleObstacle([-1.0, -1.5], 0.3, motion=WaypointPath([[0.0, -2.0]], speed=0.5)),
        ],
        np.full(n, 0.1),
        b,
    )


def _smooth_times(world: World, rng: np.random.Generator, k: int) -> np.ndarray:
    """``k`` rows of times at which every element's displacement is smooth over ±2H (not at a
    waypoint corner, start or end): there the central difference is the derivative."""
    out = []
    while len(out) < k:
        t = rng.uniform(0.0, 12.0, world.num_envs)
        d = [world.element_displacement(t + s * H) for s in (-2, -1, 0, 1, 2)]
        left, right = (d[2] - d[0]) / (2 * H), (d[4] - d[2]) / (2 * H)
        ok = np.all(np.abs(left - right) < 1e-6, axis=(1, 2))
        out.extend(t[ok].tolist())
    return np.asarray(out[: world.num_envs])


def test_element_velocity_is_the_derivative_of_the_displacement() -> None:
    world = _moving_world(64, 1)
    rng = np.random.default_rng(31)
    t = _smooth_times(world, rng, 64)
    fd = (world.element_displacement(t + H) - world.element_displacement(t - H)) / (2 * H)
    vel = world.element_velocity(t)
    np.testing.assert_allclose(vel, fd, atol=1e-7, rtol=0)
    assert np.all(vel[:, 0] == 0.0)  # the static circle
    np.testing.assert_array_equal(vel[:, 1], np.broadcast_to([0.4, -0.25], (64, 2)))
    # the path legs run at their speed while moving; before start_time and at the end: at rest
    speed = np.linalg.norm(vel, axis=-1)
    assert np.allclose(speed[:, 2], 0.8)
    assert set(np.round(speed[:, 3], 12)) <= {0.0, 1.3} and (speed[:, 3] > 0).any()
    assert (speed[:, 3] == 0).any() and (speed[:, 4] == 0).any() and (speed[:, 4] > 0).any()


def test_velocity_at_rest_times_and_corners() -> None:
    """Before a path's start time and after its last waypoint the obstacle rests; at a corner
    the velocity is the next leg's (right-sided derivative)."""
    seg = SegmentObstacle(
        [0, 0], [1, 0], thickness=0.0, motion=WaypointPath([[0.5, 1.0]], speed=2.0, start_time=1.0)
    )
    corner = CircleObstacle([0, 0], 0.2, motion=WaypointPath([[1, 0], [1, 1]], speed=1.0))
    world = World([seg, corner], [0.1], 4)
    v = world.element_velocity(np.array([0.5, 1.2, 1.0, 5.0]))
    np.testing.assert_allclose(v[:, 0], [[0, 0], [0, 2], [0, 2], [0, 0]], atol=1e-12)
    v = world.element_velocity(np.array([0.5, 1.0, 1.5, 3.0]))
    np.testing.assert_allclose(v[:, 1], [[1, 0], [0, 1], [0, 1], [0, 0]], atol=1e-12)


def _entry_elements(world: World, pos: np.ndarray, t: np.ndarray, influence: float) -> np.ndarray:
    """(B, N, K) element of each listed entry, rebuilt from the per-element distances: geometry
    lists the elements within ``influence`` in element order."""
    d = world.element_distances(pos, t)[0] - world.robot_radius[None, :, None]
    listed = d < influence
    k = int(listed.sum(axis=-1).max())
    out = np.full((*pos.shape[:2], k), -1)
    for b, i in np.ndindex(*pos.shape[:2]):
        e = np.flatnonzero(listed[b, i])
        out[b, i, : len(e)] = e
    return out


@pytest.mark.parametrize("backend", ["fast", "pymunk"])
def test_geometry_velocity_against_finite_differences(backend: str) -> None:
    world = _moving_world(16, 40)
    rng = np.random.default_rng(32)
    t = _smooth_times(world, rng, 16)
    disp = world.element_displacement(t).mean(axis=1)
    pos = rng.uniform(-3.5, 3.5, (16, 40, 2)) + disp[:, None, :]
    geo = world.geometry(pos, t, 0.8, backend=backend)
    elem = _entry_elements(world, pos, t, 0.8)
    assert elem.shape == geo.mask.shape
    np.testing.assert_array_equal(elem >= 0, geo.mask)
    fd = (world.element_displacement(t + H) - world.element_displacement(t - H)) / (2 * H)
    rows = np.arange(16)[:, None, None]
    want = np.where(geo.mask[..., None], fd[rows, np.maximum(elem, 0)], 0.0)
    assert geo.velocity is not None and geo.velocity.shape == (*geo.mask.shape, 2)
    np.testing.assert_allclose(geo.velocity, want, atol=1e-7, rtol=0)
    moving = np.linalg.norm(geo.velocity, axis=-1) > 0
    assert moving.sum() > 50 and (geo.mask & ~moving).sum() > 50  # both kinds listed


def test_geometry_velocity_equal_on_every_path(monkeypatch) -> None:
    """numpy reference, compiled kernel and pymunk give the same entries and velocities."""
    world = _moving_world(8, 60)
    rng = np.random.default_rng(33)
    t = rng.uniform(0, 10, 8)
    pos = rng.uniform(-3.5, 3.5, (8, 60, 2)) + world.element_displacement(t).mean(axis=1)[:, None]
    fast = world.geometry(pos, t, 0.6)
    slow = world.geometry(pos, t, 0.6, backend="pymunk")
    monkeypatch.setattr(_jit, "_enabled", False)
    ref = world.geometry(pos, t, 0.6)
    for other in (fast, slow):
        np.testing.assert_array_equal(other.mask, ref.mask)
        np.testing.assert_array_equal(other.velocity, ref.velocity)
        np.testing.assert_allclose(other.distance[ref.mask], ref.distance[ref.mask], atol=1e-12)


@pytest.mark.parametrize("backend", ["fast", "pymunk"])
def test_static_worlds_report_no_velocity(backend: str) -> None:
    still = CircleObstacle([0, 0], 0.5, motion=ConstantVelocity([0.0, 0.0]))  # not moving
    world = World([still, BoxObstacle([1, 1], [0.5, 0.5])], [0.1, 0.1], 2)
    geo = world.geometry(np.full((2, 2, 2), 0.65), 3.0, 1.0, backend=backend)
    assert geo.mask.any() and geo.velocity is None
    np.testing.assert_array_equal(world.element_velocity(3.0), 0.0)
