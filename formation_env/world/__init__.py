"""The pymunk world: obstacle specs, distance fields, continuous collision, lidar.

The only layer that imports pymunk; it hands the law plain numpy arrays
(:class:`formation_env.law.ObstacleGeometry`). See ``docs/world.md``.
"""

from formation_env.world.shapes import (
    MOTION_KINDS,
    OBSTACLE_KINDS,
    ArenaWalls,
    BoxObstacle,
    CircleObstacle,
    ConstantVelocity,
    ConvexPart,
    Element,
    Motion,
    ObstacleSpec,
    PolygonObstacle,
    SegmentObstacle,
    Static,
    WaypointPath,
    motion_from_dict,
    obstacle_from_dict,
)
from formation_env.world.world import CAT_MOVING, CAT_ROBOT, CAT_STATIC, Resolution, World

__all__ = [
    "CAT_MOVING",
    "CAT_ROBOT",
    "CAT_STATIC",
    "MOTION_KINDS",
    "OBSTACLE_KINDS",
    "ArenaWalls",
    "BoxObstacle",
    "CircleObstacle",
    "ConstantVelocity",
    "ConvexPart",
    "Element",
    "Motion",
    "ObstacleSpec",
    "PolygonObstacle",
    "Resolution",
    "SegmentObstacle",
    "Static",
    "WaypointPath",
    "World",
    "motion_from_dict",
    "obstacle_from_dict",
]
