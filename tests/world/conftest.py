"""Shared obstacle sets for the world tests."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.world import (
    ArenaWalls,
    BoxObstacle,
    CircleObstacle,
    ConstantVelocity,
    PolygonObstacle,
    SegmentObstacle,
    WaypointPath,
)

U_SHAPE = [[0, 0], [3, 0], [3, 3], [2, 3], [2, 1], [1, 1], [1, 3], [0, 3]]


def every_kind() -> dict[str, object]:
    """One obstacle of every shape kind, with and without rounding, near the origin."""
    return {
        "circle": CircleObstacle([0.3, -0.2], 0.7),
        "box": BoxObstacle([0.1, 0.2], [1.2, 0.6]),
        "rotated_box": BoxObstacle([-0.2, 0.1], [1.0, 0.4], angle=0.7),
        "rounded_box": BoxObstacle([0.0, 0.0], [0.8, 0.5], angle=-0.3, radius=0.25),
        "triangle": PolygonObstacle([[0, 0], [1.5, 0.2], [0.4, 1.1]]),
        "rounded_pentagon": PolygonObstacle(
            [[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 6)[:-1] + 0.2], radius=0.3
        ),
        "concave": PolygonObstacle(U_SHAPE),
        "rounded_concave": PolygonObstacle([[x - 1.5, y - 1.5] for x, y in U_SHAPE], radius=0.15),
        "segment": SegmentObstacle([-1.0, -0.5], [1.2, 0.7], thickness=0.3),
        "thin_segment": SegmentObstacle([-1.0, 0.5], [1.0, -0.4], thickness=0.0),
        "arena": ArenaWalls([-2, -1.5, 2.5, 1.0], thickness=0.2),
        "moving_box": BoxObstacle(
            [0.0, 0.0], [0.6, 0.9], angle=0.4, radius=0.1, motion=ConstantVelocity([0.3, -0.2])
        ),
        "path_polygon": PolygonObstacle(
            [[x - 1.5, y - 1.5] for x, y in U_SHAPE],
            motion=WaypointPath([[1.0, 0.5], [-0.5, 1.0]], speed=0.8, loop=True),
        ),
    }


@pytest.fixture(params=list(every_kind()))
def kind_name(request: pytest.FixtureRequest) -> str:
    return request.param


def obstacle_course() -> list[object]:
    """Thin static walls and small polygons inside an arena (the tunnelling course)."""
    return [
        ArenaWalls([-4, -4, 4, 4], thickness=0.0),
        SegmentObstacle([-3, -1], [-1, 2], thickness=0.0),
        SegmentObstacle([0.5, -3], [0.5, 0.5], thickness=0.01),
        SegmentObstacle([1.5, 1.5], [3.5, 2.0], thickness=0.02),
        BoxObstacle([2.5, -2.0], [0.08, 0.08], angle=0.3),
        PolygonObstacle([[-2.5, -2.8], [-2.35, -2.8], [-2.45, -2.65]]),
        PolygonObstacle([[x * 0.1 - 1.0, y * 0.1 + 2.8] for x, y in U_SHAPE], radius=0.01),
        CircleObstacle([-0.5, -1.5], 0.05),
    ]
