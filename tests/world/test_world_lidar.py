"""Lidar against hand-computed ranges, fast path against pymunk; robot–robot contacts."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.world import (
    ArenaWalls,
    BoxObstacle,
    CircleObstacle,
    ConstantVelocity,
    World,
)

from .conftest import every_kind


@pytest.mark.parametrize("backend", ["fast", "pymunk"])
def test_lidar_box_and_circle_by_hand(backend: str) -> None:
    """Robot at the origin, heading +x, 8 rays 45° apart, range 4.

    Box [1.5, 2.5] × [−0.5, 0.5]: ray 0 (+x) hits x = 1.5. Circle at (0, 2), r = 0.5: ray 2
    (+y) hits y = 1.5. Ray 1 (45°) passes the circle's centre at 2 sin 45° = 1.41 > 0.5 and
    crosses x = 1.5 at y = 1.5, above the box; ray 7 (−45°) crosses it at y = −1.5: misses.
    """
    world = World([BoxObstacle([2.0, 0.0], [1.0, 1.0]), CircleObstacle([0.0, 2.0], 0.5)], [0.1], 1)
    read = world.lidar(np.zeros((1, 1, 2)), np.zeros((1, 1)), 0.0, 8, 4.0, backend=backend)[0, 0]
    expect = np.ones(8)
    expect[0] = 1.5 / 4.0
    expect[2] = 1.5 / 4.0
    np.testing.assert_allclose(read, expect, atol=1e-12)
    # turned by 30°: ray 0 (30°) crosses x = 1.5 at y = 0.87, above the box, a miss; ray 7
    # (−15°) meets the face x = 1.5 at 1.5/cos 15°; ray 2 (120°) passes the circle's centre at
    # 2 sin 30° = 1 > 0.5 and ray 1 (75°) at 2 cos 75° = 0.518 > 0.5: both miss
    read = world.lidar(
        np.zeros((1, 1, 2)), np.full((1, 1), np.pi / 6), 0.0, 8, 4.0, backend=backend
    )[0, 0]
    expect = np.ones(8)
    expect[7] = 1.5 / np.cos(np.pi / 12) / 4.0
    np.testing.assert_allclose(read, expect, atol=1e-12)
    # a ray through the circle off centre: from (1, 2 − 0.3) heading −x, chord half-length 0.4
    read = world.lidar(
        np.array([[[1.0, 1.7]]]), np.full((1, 1), np.pi), 0.0, 1, 4.0, backend=backend
    )
    np.testing.assert_allclose(read[0, 0, 0], (1.0 - 0.4) / 4.0, atol=1e-12)


@pytest.mark.parametrize("backend", ["fast", "pymunk"])
def test_lidar_fov_range_robots_and_inside(backend: str) -> None:
    world = World([ArenaWalls([-2, -1, 3, 1], thickness=0.2)], [0.2, 0.2], 1)
    pos = np.array([[[0.0, 0.0], [1.0, 0.0]]])
    heading = np.zeros((1, 2))
    # fov of 90° with 3 rays: −45°, 0°, +45°
    read = world.lidar(pos, heading, 0.0, 3, 10.0, fov=np.pi / 2, backend=backend)
    np.testing.assert_allclose(read[0, 0], [np.sqrt(2) / 10, 0.3, np.sqrt(2) / 10], atol=1e-12)
    with_robots = world.lidar(
        pos, heading, 0.0, 3, 10.0, fov=np.pi / 2, include_robots=True, backend=backend
    )
    np.testing.assert_allclose(
        with_robots[0, 0, 1], 0.08, atol=1e-12
    )  # robot 1's circle at x = 0.8
    np.testing.assert_allclose(with_robots[0, 1, 1], 0.2, atol=1e-12)  # never sees itself
    short = world.lidar(pos, heading, 0.0, 3, 1.0, fov=np.pi / 2, backend=backend)
    np.testing.assert_allclose(short[0, 0], 1.0)  # nothing within range
    inside = World([CircleObstacle([0, 0], 1.0)], [0.1], 1)
    np.testing.assert_array_equal(
        inside.lidar(np.zeros((1, 1, 2)), np.zeros((1, 1)), 0.0, 4, 2.0, backend=backend), 0.0
    )


def test_lidar_fast_path_matches_pymunk(kind_name: str) -> None:
    spec = every_kind()[kind_name]
    others = [
        CircleObstacle([2.5, 2.5], 0.3),
        BoxObstacle([-2.5, 2.0], [0.5, 0.2], 0.3, motion=ConstantVelocity([0.2, 0.0])),
    ]
    world = World([spec, *others], [0.1, 0.15, 0.2], 8)
    rng = np.random.default_rng(21)
    pos = rng.uniform(-3, 3, (8, 3, 2))
    heading = rng.uniform(-4, 4, (8, 3))
    t = rng.uniform(0, 4, 8)
    for kw in ({}, {"include_robots": True}, {"fov": 2.0}, {"fov": np.pi}):
        fast = world.lidar(pos, heading, t, 24, 3.0, **kw, backend="fast")
        slow = world.lidar(pos, heading, t, 24, 3.0, **kw, backend="pymunk")
        np.testing.assert_allclose(fast, slow, atol=1e-9)
        assert 0.05 < np.mean(fast < 1) < 1.0
        assert fast.min() >= 0.0 and fast.max() <= 1.0


@pytest.mark.parametrize("backend", ["fast", "pymunk"])
def test_robot_contacts(backend: str) -> None:
    world = World([], [0.2, 0.2, 0.1, 0.3], 2)
    pos = np.array(
        [
            [[0.0, 0.0], [0.39, 0.0], [0.7, 0.0], [5.0, 5.0]],  # only 0–1 overlap (1–2: 0.31 > 0.3)
            [[0.0, 0.0], [0.0, 0.3], [0.0, 0.61], [0.0, 0.45]],
        ]
    )
    count = world.robot_contacts(pos, backend=backend)
    np.testing.assert_array_equal(count[0], [1, 1, 0, 0])
    # row 1: 0–1 (0.3 < 0.4), 1–2 (0.31 > 0.3: no), 1–3 (0.15 < 0.5), 2–3 (0.16 < 0.4), 0–3 (0.45 < 0.5)
    np.testing.assert_array_equal(count[1], [2, 2, 1, 3])


def test_robot_contacts_fast_matches_pymunk() -> None:
    world = World([], np.random.default_rng(0).uniform(0.05, 0.3, 6), 40)
    pos = np.random.default_rng(1).uniform(-1, 1, (40, 6, 2))
    fast = world.robot_contacts(pos, backend="fast")
    np.testing.assert_array_equal(fast, world.robot_contacts(pos, backend="pymunk"))
    assert fast.sum() > 20
