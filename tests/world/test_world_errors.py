"""Bad input: every error names the obstacle (index and kind) or the argument, and the problem."""

from __future__ import annotations

import re

import numpy as np
import pytest

from formation_env.errors import GeometryError, NonFiniteError, ShapeError
from formation_env.world import (
    ArenaWalls,
    BoxObstacle,
    CircleObstacle,
    ConstantVelocity,
    PolygonObstacle,
    SegmentObstacle,
    WaypointPath,
    World,
    obstacle_from_dict,
)

from .conftest import U_SHAPE

BAD_OBSTACLES = [
    ({"kind": "polygon", "vertices": [[0, 0], [1, 0]]}, "polygon", "at least 3 vertices"),
    ({"kind": "polygon", "vertices": [[0, 0], [1, 1], [2, 2]]}, "polygon", "zero area"),
    (
        {"kind": "polygon", "vertices": [[0, 0], [1, 1], [1, 0], [0, 1]]},
        "polygon",
        "self-intersecting",
    ),
    (
        {"kind": "polygon", "vertices": [[0, 0], [2, 0], [2, 2], [1, -1], [0, 2]]},
        "polygon",
        "self-intersecting",
    ),
    (
        {"kind": "polygon", "vertices": [[0, 0], [2, 0], [1, 0], [1, 1]]},
        "polygon",
        "self-intersecting",
    ),
    ({"kind": "polygon", "vertices": [[0, 0], [0, 0], [1, 1]]}, "polygon", "coincide"),
    ({"kind": "polygon", "vertices": [[0, 0], [1, 0], [np.nan, 1]]}, "polygon", "not finite"),
    (
        {"kind": "polygon", "vertices": U_SHAPE, "radius": -0.1},
        "polygon",
        "radius must be non-negative",
    ),
    ({"kind": "circle", "center": [0, 0], "radius": -1.0}, "circle", "radius must be positive"),
    ({"kind": "circle", "center": [0, 0], "radius": 0.0}, "circle", "radius must be positive"),
    ({"kind": "circle", "center": [0, np.nan], "radius": 1.0}, "circle", "NaN"),
    ({"kind": "circle", "center": [0, 0, 0], "radius": 1.0}, "circle", "shape (2)"),
    ({"kind": "box", "center": [0, 0], "size": [1, -1]}, "box", "size must be positive"),
    (
        {"kind": "box", "center": [0, 0], "size": [1, 1], "radius": -0.2},
        "box",
        "radius must be non-negative",
    ),
    (
        {"kind": "segment", "a": [0, 0], "b": [1, 0], "thickness": -0.1},
        "segment",
        "thickness must be non-negative",
    ),
    ({"kind": "segment", "a": [1, 1], "b": [1, 1], "thickness": 0.1}, "segment", "coincide"),
    ({"kind": "arena", "bounds": [0, 0, -1, 1]}, "arena", "xmin < xmax"),
    (
        {"kind": "arena", "bounds": [0, 0, 1, 1], "thickness": -1},
        "arena",
        "thickness must be non-negative",
    ),
    (
        {
            "kind": "box",
            "center": [0, 0],
            "size": [1, 1],
            "motion": {"kind": "path", "waypoints": [[1, 0]], "speed": 0},
        },
        "box",
        "speed must be positive",
    ),
    (
        {
            "kind": "box",
            "center": [0, 0],
            "size": [1, 1],
            "motion": {"kind": "path", "waypoints": [[0, 0]], "speed": 1},
        },
        "box",
        "equals the obstacle's start position",
    ),
    (
        {"kind": "box", "center": [0, 0], "size": [1, 1], "motion": {"kind": "teleport"}},
        "box",
        "unknown motion kind",
    ),
    ({"kind": "circle", "center": [0, 0], "radius": 1, "colour": "red"}, "circle", "unknown field"),
]


@pytest.mark.parametrize("data, kind, problem", BAD_OBSTACLES)
def test_bad_obstacle_config_names_index_kind_and_problem(
    data: dict, kind: str, problem: str
) -> None:
    with pytest.raises(GeometryError, match=rf"^obstacle 7 \({kind}\): .*{re.escape(problem)}"):
        obstacle_from_dict(data, 7)
    good = {"kind": "circle", "center": [5, 5], "radius": 0.5}
    with pytest.raises(GeometryError, match=rf"^obstacle 1 \({kind}\): .*{re.escape(problem)}"):
        World([good, data], [0.1], 1)  # World builds config dicts with their list index


def test_spec_constructors_validate_too() -> None:
    with pytest.raises(GeometryError, match="polygon obstacle: needs at least 3 vertices"):
        PolygonObstacle([[0, 0], [1, 0]])
    with pytest.raises(GeometryError, match="segment obstacle: thickness must be non-negative"):
        SegmentObstacle([0, 0], [1, 0], thickness=-1)
    with pytest.raises(GeometryError, match="circle obstacle: radius must be positive"):
        CircleObstacle([0, 0], -0.5)
    with pytest.raises(GeometryError, match="unknown kind 'star'"):
        obstacle_from_dict({"kind": "star"}, 3)
    with pytest.raises(GeometryError, match="obstacle 2: expected an obstacle spec"):
        World([CircleObstacle([0, 0], 1), BoxObstacle([3, 0], [1, 1]), 42], [0.1], 1)


def test_check_spawn_names_robot_env_and_obstacle() -> None:
    world = World(
        [ArenaWalls([-5, -5, 5, 5]), CircleObstacle([0, 0], 1.0), BoxObstacle([3, 3], [1, 1])],
        [0.2, 0.1],
        2,
    )
    ok = np.array([[[2.0, 0.0], [-2.0, 0.0]], [[0.0, 2.0], [0.0, -2.0]]])
    world.check_spawn(ok)  # no error
    inside = ok.copy()
    inside[1, 1] = [0.5, 0.5]
    with pytest.raises(GeometryError, match=r"robot 1 of env 1 .* overlaps obstacle 1 \(circle\)"):
        world.check_spawn(inside)
    touching = ok.copy()
    touching[0, 0] = [3.0, 2.35]  # the box's face is at y = 2.5, radius 0.2: overlaps by 0.05
    with pytest.raises(
        GeometryError, match=r"robot 0 of env 0 .* overlaps obstacle 2 \(box\): clearance -0.05"
    ):
        world.check_spawn(touching)
    outside = ok.copy()
    outside[0, 1] = [7.0, 0.0]
    with pytest.raises(GeometryError, match=r"robot 1 of env 0 .* outside obstacle 0 \(arena\)"):
        world.check_spawn(outside)
    moving = World([BoxObstacle([-3, 0], [1, 1], motion=ConstantVelocity([1.0, 0.0]))], [0.2], 1)
    moving.check_spawn(np.zeros((1, 1, 2)), 0.0)
    with pytest.raises(GeometryError, match=r"robot 0 of env 0 .* obstacle 0 \(box\)"):
        moving.check_spawn(np.zeros((1, 1, 2)), 3.0)  # by t = 3 the box is on the robot


def test_world_arguments() -> None:
    with pytest.raises(GeometryError, match=r"robot_radius: robot 1 has radius -0\.1"):
        World([], [0.1, -0.1], 1)
    with pytest.raises(ShapeError, match="robot_radius"):
        World([], [[0.1]], 1)
    with pytest.raises(NonFiniteError, match="robot_radius"):
        World([], [np.nan], 1)
    with pytest.raises(ShapeError, match="num_envs"):
        World([], [0.1], 0)
    with pytest.raises(GeometryError, match="skin"):
        World([], [0.1], 1, skin=-1e-5)
    with pytest.raises(ShapeError, match="backend"):
        World([], [0.1], 1, backend="box2d")


def test_query_shapes_are_checked() -> None:
    world = World([CircleObstacle([0, 0], 1.0, motion=ConstantVelocity([1, 0]))], [0.1, 0.1], 3)
    good = np.full((3, 2, 2), 3.0)
    with pytest.raises(ShapeError, match=r"pos: expected shape \(3, 2, 2\)"):
        world.geometry(np.zeros((2, 2, 2)), 0.0, 0.5)
    with pytest.raises(ShapeError, match=r"t: expected a scalar or shape \(3,\)"):
        world.geometry(good, np.zeros(4), 0.5)
    with pytest.raises(NonFiniteError, match="pos"):
        world.clearance(np.full((3, 2, 2), np.nan), 0.0)
    with pytest.raises(ShapeError, match="influence"):
        world.geometry(good, 0.0, -1.0)
    with pytest.raises(ShapeError, match=r"heading: expected shape \(3, 2\)"):
        world.lidar(good, np.zeros(3), 0.0, 8, 1.0)
    with pytest.raises(ShapeError, match="num_rays"):
        world.lidar(good, np.zeros((3, 2)), 0.0, 0, 1.0)
    with pytest.raises(ShapeError, match="fov"):
        world.lidar(good, np.zeros((3, 2)), 0.0, 8, 1.0, fov=7.0)
    with pytest.raises(ShapeError, match="max_range"):
        world.lidar(good, np.zeros((3, 2)), 0.0, 8, 0.0)
    with pytest.raises(ShapeError, match=r"new_pos: expected shape \(3, 2, 2\)"):
        world.resolve(good, good[:, :1], 0.0, 1.0, [0, 1])
    with pytest.raises(ShapeError, match="groups"):
        world.resolve(good, good, 0.0, 1.0, [0, 1, 2])
    with pytest.raises(ShapeError, match="groups"):
        world.resolve(good, good, 0.0, 1.0, [0.5, 1.0])
    with pytest.raises(ShapeError, match="t_new"):
        world.resolve(good, good, 0.0, np.zeros(2), [0, 1])
    with pytest.raises(ShapeError, match=r"pos: expected shape \(3, 2, 2\)"):
        world.robot_contacts(np.zeros((3, 3, 2)))


def test_motion_specs_and_dicts() -> None:
    spec = obstacle_from_dict(
        {
            "kind": "polygon",
            "vertices": U_SHAPE,
            "radius": 0.1,
            "motion": {"kind": "path", "waypoints": [[5, 5]], "speed": 2.0, "loop": True},
        },
        0,
    )
    assert isinstance(spec, PolygonObstacle) and isinstance(spec.motion, WaypointPath)
    assert spec.kind == "polygon" and spec.motion.kind == "path" and spec.motion.loop
    assert len(spec.parts()) == 3  # the U is split into three convex parts
    np.testing.assert_allclose(
        sum(abs(_area(p.vertices)) for p in spec.parts()), abs(_area(np.array(U_SHAPE, float)))
    )
    lin = obstacle_from_dict(
        {
            "kind": "segment",
            "a": [0, 0],
            "b": [1, 0],
            "motion": {"kind": "velocity", "velocity": [1, 2]},
        },
        4,
    )
    assert isinstance(lin.motion, ConstantVelocity) and lin.thickness == 0.0
    with pytest.raises(
        GeometryError, match=r"obstacle 4 \(segment\): .*velocity must have shape \(2\)"
    ):
        obstacle_from_dict(
            {
                "kind": "segment",
                "a": [0, 0],
                "b": [1, 0],
                "motion": {"kind": "velocity", "velocity": [1]},
            },
            4,
        )


def _area(v: np.ndarray) -> float:
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _inside(v: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Crossing-number point-in-polygon test, independent of the world code."""
    x, y = p[:, 0, None], p[:, 1, None]
    x0, y0 = v[:, 0], v[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    cross = ((y0 > y) != (y1 > y)) & (x < x0 + (y - y0) * (x1 - x0) / (y1 - y0 + 1e-300))
    return np.sum(cross, axis=1) % 2 == 1


def _edge_distance(v: np.ndarray, p: np.ndarray) -> np.ndarray:
    a, b = v, np.roll(v, -1, axis=0)
    e = b - a
    w = p[:, None, :] - a
    t = np.clip(np.sum(w * e, -1) / np.sum(e * e, -1), 0, 1)
    return np.min(np.linalg.norm(w - t[..., None] * e, axis=-1), axis=1)


def test_concave_decomposition_covers_the_polygon_exactly() -> None:
    """Random points: the union distance is negative exactly inside the polygon and, outside,
    equals the distance to the polygon's own edges."""
    spiky = [[0, 0], [4, 0], [4, 3], [3, 1], [2, 3], [1, 1], [0, 3]]
    rng = np.random.default_rng(5)
    for verts in (U_SHAPE, spiky, spiky[::-1]):
        world = World([PolygonObstacle(verts)], np.full(4000, 0.1), 1)
        assert len(world.elements[0].parts) > 1
        pts = rng.uniform(-0.5, 4.5, (4000, 2))
        union = world.element_distances(pts[None], 0.0)[0][0, :, 0]
        v = np.asarray(verts, dtype=float)
        inside = _inside(v, pts)
        assert 0.1 < inside.mean() < 0.9
        np.testing.assert_array_equal(union < 0, inside)
        np.testing.assert_allclose(union[~inside], _edge_distance(v, pts[~inside]), atol=1e-12)
