"""The pymunk side of the world: one ``Space`` per batch row, its shapes and bodies.

Every convex part of every element becomes a pymunk shape (``Circle``, ``Segment``,
``Poly``) on the static body, or on one kinematic body per moving element. Bodies are
*placed* from a translation before a query (:meth:`RowSpaces.place`), never advanced by
stepping the space. Robot circles are added to a row on the first robot query.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pymunk

from formation_env.errors import GeometryError
from formation_env.world.fast import CAPSULE, CIRCLE, POLY, PartTable
from formation_env.world.shapes import ArenaWalls, Element

__all__ = [
    "CAT_CAP",
    "CAT_MOVING",
    "CAT_ROBOT",
    "CAT_STATIC",
    "OBSTACLES",
    "OBSTACLE_RAYS",
    "STATIC_SWEEP",
    "RowSpaces",
]

# shape-filter categories: obstacle queries never see robots, robot contact queries never see obstacles
CAT_STATIC = 0b001
CAT_MOVING = 0b010
CAT_ROBOT = 0b100
# Chipmunk's swept query of a Segment (cpSegmentShapeSegmentQuery) tests only the face when the
# path's line straddles it and then skips the rounded end caps, so a robot passing a segment's
# end can go undetected (Chipmunk2D issue #138: "segment queries with a radius fail in many edge
# cases"). Every segment therefore gets two helper circles at its ends, seen by sweeps only.
CAT_CAP = 0b1000
_CAT_MOVING_CAP = 0b10000  # kept out of static sweeps, which do not place moving bodies
STATIC_SWEEP = pymunk.ShapeFilter(mask=CAT_STATIC | CAT_CAP)
OBSTACLES = pymunk.ShapeFilter(mask=CAT_STATIC | CAT_MOVING)
# rays hit the same end-cap gap (a cap lies inside its capsule, so adding it never adds a false hit)
RAYS = CAT_STATIC | CAT_MOVING | CAT_CAP | _CAT_MOVING_CAP
OBSTACLE_RAYS = pymunk.ShapeFilter(mask=RAYS)


def _make_shape(el: Element, k: int, body: pymunk.Body | None) -> pymunk.Shape:
    part = el.parts[k]
    try:
        if part.kind == "circle":
            shape = pymunk.Circle(body, part.radius, tuple(part.vertices[0]))
        elif part.kind == "segment":
            shape = pymunk.Segment(
                body, tuple(part.vertices[0]), tuple(part.vertices[1]), part.radius
            )
        else:
            shape = pymunk.Poly(body, [tuple(v) for v in part.vertices], radius=part.radius)
    except Exception as exc:  # pymunk raises assorted types for bad geometry
        raise GeometryError(f"{el.label}: pymunk rejected convex part {k}: {exc}") from None
    if part.kind == "poly" and len(shape.get_vertices()) != len(part.vertices):
        raise GeometryError(
            f"{el.label}: convex part {k} has {len(part.vertices)} vertices but its pymunk hull has "
            f"{len(shape.get_vertices())} (the polygon is degenerate)"
        )
    shape.filter = pymunk.ShapeFilter(categories=CAT_MOVING if el.motion.moving else CAT_STATIC)
    return shape


class RowSpaces:
    """One pymunk ``Space`` per batch row holding the elements' convex parts.

    Args:
        elements: the world's distance-field elements.
        robot_radius: (N,) robot radii (for the robot circles added on demand).
        num_envs: B, the number of rows.

    Attributes (rows ``b``, parts ``p`` in :attr:`part_element` order):
        ``spaces[b]``; ``part_shapes[b][p]`` the part's shape; ``sweep_shapes[b][p]`` the
        shapes a sweep must test for it (a segment and its two end caps); ``shape_part``
        maps every shape (caps included) to its part; ``mover_bodies[b][k]`` the kinematic
        body of the k-th moving element; ``robot_shapes[b][i]`` once placed;
        ``robot_filters[i]`` rays from robot i that see obstacles and other robots.
    """

    def __init__(
        self, elements: Sequence[Element], robot_radius: np.ndarray, num_envs: int
    ) -> None:
        n = robot_radius.shape[0]
        self.robot_radius = robot_radius
        self.spaces: list[pymunk.Space] = []
        self.part_shapes: list[list[pymunk.Shape]] = []
        self.mover_bodies: list[list[pymunk.Body]] = []
        self.robot_bodies: list[list[pymunk.Body]] = []
        self.robot_shapes: list[list[pymunk.Shape]] = []
        self.shape_part: dict[pymunk.Shape, int] = {}
        # per row, per part: shapes a sweep must test
        self.sweep_shapes: list[list[list[pymunk.Shape]]] = []
        self.robot_filters = [
            pymunk.ShapeFilter(group=i + 1, mask=RAYS | CAT_ROBOT) for i in range(n)
        ]
        part_element: list[int] = []
        movers = [e for e, el in enumerate(elements) if el.motion.moving]
        mover_of_element = {int(e): k for k, e in enumerate(movers)}
        for b in range(num_envs):
            space = pymunk.Space()
            shapes: list[pymunk.Shape] = []
            sweep_shapes: list[list[pymunk.Shape]] = []
            bodies: list[pymunk.Body] = []
            for e, el in enumerate(elements):
                if e in mover_of_element:
                    body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                    space.add(body)
                    bodies.append(body)
                else:
                    body = space.static_body
                for k in range(len(el.parts)):
                    shape = _make_shape(el, k, body)
                    space.add(shape)
                    self.shape_part[shape] = len(shapes)
                    helpers = [shape]
                    if isinstance(shape, pymunk.Segment):
                        for end in (shape.a, shape.b):
                            cap = pymunk.Circle(body, shape.radius, end)
                            moving = shape.filter.categories == CAT_MOVING
                            cap.filter = pymunk.ShapeFilter(
                                categories=_CAT_MOVING_CAP if moving else CAT_CAP
                            )
                            space.add(cap)
                            self.shape_part[cap] = len(shapes)
                            helpers.append(cap)
                    sweep_shapes.append(helpers)
                    shapes.append(shape)
                    if b == 0:
                        part_element.append(e)
            self.spaces.append(space)
            self.part_shapes.append(shapes)
            self.sweep_shapes.append(sweep_shapes)
            self.mover_bodies.append(bodies)
            # robot circles are added on first use (robot queries only): big swarms would
            # otherwise pay for thousands of shapes they never query
            self.robot_bodies.append([])
            self.robot_shapes.append([])
        #: (P,) the element each convex part belongs to
        self.part_element = np.asarray(part_element, dtype=np.intp)
        #: (P,) index of the part's element among the moving ones, −1 if static
        self.part_mover = np.array(
            [mover_of_element.get(int(e), -1) for e in part_element], dtype=np.intp
        )
        self._mover_part = [
            int(np.flatnonzero(self.part_element == e)[0]) if np.any(self.part_element == e) else 0
            for e in movers
        ]

    def table(
        self, part_obstacle: np.ndarray, arenas: Sequence[tuple[int, ArenaWalls]]
    ) -> PartTable:
        """The fast path's tables, read back from row 0's pymunk shapes themselves (rest pose)."""
        return _table_of(self.part_shapes[0], self.part_element, part_obstacle, arenas)

    def place(self, b: int, disp: np.ndarray | None) -> None:
        """Move row ``b``'s kinematic obstacle bodies to ``disp`` (B, P, 2) and refresh pymunk's caches."""
        if disp is None:
            return
        space = self.spaces[b]
        for k, body in enumerate(self.mover_bodies[b]):
            part = self._mover_part[k]
            body.position = (float(disp[b, part, 0]), float(disp[b, part, 1]))
            # pymunk caches world vertices and bounding boxes per shape: without this,
            # queries would still see the previous pose
            space.reindex_shapes_for_body(body)

    def place_part(self, b: int, part: int, shift: np.ndarray) -> None:
        """Move the kinematic body carrying moving ``part`` of row ``b`` to translation ``shift`` (2,)."""
        body = self.mover_bodies[b][int(self.part_mover[part])]
        body.position = (float(shift[0]), float(shift[1]))
        self.spaces[b].reindex_shapes_for_body(body)

    def place_robots(self, b: int, pos: np.ndarray) -> None:
        """Put row ``b``'s robot circles at ``pos[b]`` (B, N, 2), creating them the first time."""
        space = self.spaces[b]
        if not self.robot_bodies[b]:
            for i in range(self.robot_radius.shape[0]):
                body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                body.position = (float(pos[b, i, 0]), float(pos[b, i, 1]))
                shape = pymunk.Circle(body, float(self.robot_radius[i]))
                shape.filter = pymunk.ShapeFilter(group=i + 1, categories=CAT_ROBOT, mask=CAT_ROBOT)
                space.add(body, shape)
                self.robot_bodies[b].append(body)
                self.robot_shapes[b].append(shape)
        for i, body in enumerate(self.robot_bodies[b]):
            body.position = (float(pos[b, i, 0]), float(pos[b, i, 1]))
            space.reindex_shapes_for_body(body)


def _table_of(shapes, part_element, part_obstacle, arenas) -> PartTable:
    """:class:`PartTable` read back from the convex parts' pymunk shapes (rest pose)."""
    kinds, verts, radii = [], [], []
    for shape in shapes:
        if isinstance(shape, pymunk.Circle):
            kinds.append(CIRCLE)
            verts.append(np.array([tuple(shape.offset)], dtype=np.float64))
        elif isinstance(shape, pymunk.Segment):
            kinds.append(CAPSULE)
            verts.append(np.array([tuple(shape.a), tuple(shape.b)], dtype=np.float64))
        else:
            kinds.append(POLY)
            verts.append(np.array([tuple(v) for v in shape.get_vertices()], dtype=np.float64))
        radii.append(float(shape.radius))
    # arena walls (left, right, bottom, top parts of one obstacle) get the box shortcut
    boxes = tuple((arena.bounds, np.flatnonzero(part_obstacle == i)) for i, arena in arenas)
    return PartTable.build(kinds, verts, radii, list(part_element), boxes)


def part_layout(elements: Sequence[Element]) -> tuple[np.ndarray, np.ndarray]:
    """(P,) the element of each convex part and (P,) its element's index among the moving ones
    (−1 if static), in the part order of :class:`RowSpaces`."""
    movers = [e for e, el in enumerate(elements) if el.motion.moving]
    mover_of_element = {int(e): k for k, e in enumerate(movers)}
    part_element = [e for e, el in enumerate(elements) for _ in el.parts]
    return (
        np.asarray(part_element, dtype=np.intp),
        np.array([mover_of_element.get(int(e), -1) for e in part_element], dtype=np.intp),
    )


def part_table(
    elements: Sequence[Element],
    part_obstacle: np.ndarray,
    arenas: Sequence[tuple[int, ArenaWalls]],
    part_element: np.ndarray | None = None,
) -> PartTable:
    """The table :meth:`RowSpaces.table` reads back, without building a ``Space``, for worlds
    whose pymunk spaces may never be queried (the fast backend), which then build them only on
    first use. A polygon goes through a body-less pymunk shape (pymunk's checks and its convex
    hull, in its vertex order) and is read back as :meth:`RowSpaces.table` reads it; a circle or
    a segment is taken as pymunk keeps it, its centre or ends and its radius unchanged (the
    same doubles a shape would give back: ``tests/world/test_world_distance.py`` compares this
    table with the shapes'). ``part_element`` is :func:`part_layout`'s, when the caller has it.
    """
    kinds, verts, radii = [], [], []
    for el in elements:
        for k, part in enumerate(el.parts):
            if part.kind == "circle":
                kinds.append(CIRCLE)
                verts.append(np.array(part.vertices[:1], dtype=np.float64))
            elif part.kind == "segment":
                kinds.append(CAPSULE)
                verts.append(np.array(part.vertices[:2], dtype=np.float64))
            else:
                shape = _make_shape(el, k, None)
                kinds.append(POLY)
                verts.append(np.array([tuple(v) for v in shape.get_vertices()], dtype=np.float64))
                radii.append(float(shape.radius))
                continue
            radii.append(float(part.radius))
    if part_element is None:
        part_element = part_layout(elements)[0]
    boxes = tuple((arena.bounds, np.flatnonzero(part_obstacle == i)) for i, arena in arenas)
    return PartTable.build(kinds, verts, radii, list(part_element), boxes)
