"""The pymunk world: obstacle shapes, distance fields, continuous collision, lidar.

This is the only layer that imports pymunk (DESIGN §9). It turns obstacle specs into
one pymunk ``Space`` per batch row and answers, batched over (B, N), the geometric
questions of DESIGN §3 (obstacle distance field for the FIRAS term) and §4 step 9
(swept collisions), plus lidar and robot–robot contacts. The law receives plain numpy
arrays (:class:`formation_env.law.ObstacleGeometry`).

Queries take ``backend="fast"`` (analytic numpy on the same shapes' vertices and radii,
see :mod:`formation_env.world.fast`) or ``backend="pymunk"`` (pymunk's own queries, with
the numpy bounds as a broad phase so pymunk is only called near obstacles). Sweeps always
use pymunk's ``segment_query_first`` / ``Shape.segment_query`` as the narrow phase behind
an exact numpy broad phase. Obstacle poses are pure functions of each row's time ``t``;
the pymunk bodies are re-placed from ``t`` before every query, never advanced by stepping.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymunk

from formation_env import _jit
from formation_env.errors import GeometryError, ShapeError
from formation_env.law._checks import as_float_array
from formation_env.law.fields import ObstacleGeometry
from formation_env.world import _kernels
from formation_env.world.fast import (
    CAPSULE,
    CIRCLE,
    POLY,
    PartTable,
    _contiguous,
    _disp_arg,
    _part_distances,
    _ray_circles,
    pair_query,
    pair_toi,
    part_distances,
    ray_cast,
)
from formation_env.world.shapes import ArenaWalls, Element, ObstacleSpec, obstacle_from_dict

__all__ = ["CAT_MOVING", "CAT_ROBOT", "CAT_STATIC", "Resolution", "World"]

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
_STATIC_SWEEP = pymunk.ShapeFilter(mask=CAT_STATIC | CAT_CAP)
_OBSTACLES = pymunk.ShapeFilter(mask=CAT_STATIC | CAT_MOVING)
# rays hit the same end-cap gap (a cap lies inside its capsule, so adding it never adds a false hit)
_RAYS = CAT_STATIC | CAT_MOVING | CAT_CAP | _CAT_MOVING_CAP
_OBSTACLE_RAYS = pymunk.ShapeFilter(mask=_RAYS)

_BACKENDS = ("fast", "pymunk")
_ZONE = 1.001  # start clearance below _ZONE·skin counts as "in contact" (see resolve)


@dataclass(frozen=True)
class Resolution:
    """Result of :meth:`World.resolve` (all arrays per batch row b and robot i).

    * ``pos`` (B, N, 2): positions at the end of the step, outside every obstacle.
    * ``collided`` (B, N) bool: the robot's own swept circle reached an obstacle, or a
      moving obstacle reached it (and pushed it).
    * ``fraction`` (B, N): fraction of its requested displacement the robot's group made
      (1 = unobstructed; a stopped group shares one fraction).
    * ``obstacle`` (B, N) int: index (in ``World.obstacles``) of the obstacle the robot
      touched, ``-1`` if none.
    * ``pushed`` (B, N) bool: a moving obstacle moved the robot's group (rule 3 of resolve).
    * ``crushed`` (B, N) bool: a moving obstacle overlaps the robot and no push could free
      its group (trapped against another obstacle, or held by absolute constraints). This
      is the only case in which a robot ends a step overlapping an obstacle.
    """

    pos: np.ndarray
    collided: np.ndarray
    fraction: np.ndarray
    obstacle: np.ndarray
    pushed: np.ndarray
    crushed: np.ndarray

    @property
    def any_collision(self) -> np.ndarray:
        """(B,) some robot of the row collided."""
        return np.any(self.collided, axis=1)


def _group_labels(groups: object, n: int) -> np.ndarray:
    if type(groups) is np.ndarray and groups.shape == (n,):
        key = (groups.dtype.str, groups.tobytes())
        got = _LABELS.get(key)
        if got is None:
            got = _group_labels_checked(groups, n)
            if len(_LABELS) > 64:
                _LABELS.clear()
            _LABELS[key] = got
        return got.copy()
    return _group_labels_checked(groups, n)


_LABELS: dict = {}  # labels of recently seen (valid) group arrays


def _group_labels_checked(groups: object, n: int) -> np.ndarray:
    g = np.asarray(groups)
    if g.shape != (n,) or not np.issubdtype(g.dtype, np.integer):
        raise ShapeError(
            f"groups: expected an integer label per robot, shape ({n},), got {g.shape} {g.dtype}"
        )
    return np.unique(g, return_inverse=True)[1].reshape(n)


class World:
    """Obstacles and robots in one pymunk ``Space`` per batch row, with batched queries.

    Args:
        obstacles: obstacle specs (:mod:`formation_env.world.shapes`) or config dicts
            (``{"kind": ..., ...}``, built with :func:`obstacle_from_dict`).
        robot_radius: (N,) robot radii [length], > 0.
        num_envs: B, the number of batch rows (one pymunk Space each).
        skin: gap [length] that :meth:`resolve` keeps between a stopped robot and the
            obstacle it ran into, so round-off never reads as penetration (1e-5 by default;
            keep it far below the robot radius and the law's ``min_clearance``).
        backend: default backend of every query (and of :meth:`resolve`'s narrow phase),
            ``"fast"`` (analytic numpy) or ``"pymunk"``; each call can override it.
        max_bisections: how often :meth:`resolve` halves a stopped group's fraction when
            its re-projection would touch an obstacle, before keeping the group in place.
        max_push_iterations: exit steps per direction when a moving obstacle pushes a group.

    Distance-field *elements*: every obstacle is one element (one FIRAS term), except
    :class:`ArenaWalls`, whose four walls are four elements. ``elements[e].index`` maps
    an element back to its obstacle.
    """

    def __init__(
        self,
        obstacles: Sequence[ObstacleSpec | Mapping[str, Any]],
        robot_radius: np.ndarray | Sequence[float],
        num_envs: int,
        *,
        skin: float = 1e-5,
        backend: str = "fast",
        max_bisections: int = 12,
        max_push_iterations: int = 8,
    ) -> None:
        specs: list[ObstacleSpec] = []
        for i, o in enumerate(obstacles):
            if isinstance(o, Mapping):
                o = obstacle_from_dict(o, i)
            if not isinstance(o, ObstacleSpec):
                raise GeometryError(
                    f"obstacle {i}: expected an obstacle spec or a config mapping, got {o!r}"
                )
            specs.append(o)
        self.obstacles: tuple[ObstacleSpec, ...] = tuple(specs)
        radius = as_float_array("robot_radius", robot_radius, (None,))
        if radius.shape[0] == 0:
            raise ShapeError("robot_radius: a world needs at least one robot")
        if np.any(radius <= 0):
            k = int(np.argmax(radius <= 0))
            raise GeometryError(f"robot_radius: robot {k} has radius {radius[k]}, must be positive")
        radius.setflags(write=False)
        self.robot_radius: np.ndarray = radius
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ShapeError(f"num_envs: expected a positive integer, got {num_envs!r}")
        self.num_envs = int(num_envs)
        if not (isinstance(skin, int | float) and np.isfinite(skin) and skin > 0):
            raise GeometryError(f"skin: must be a positive length, got {skin!r}")
        self.skin = float(skin)
        self.backend = self._backend(backend)
        self.max_bisections = int(max_bisections)
        self.max_push_iterations = int(max_push_iterations)

        self.elements: tuple[Element, ...] = tuple(
            e for i, s in enumerate(specs) for e in s.elements(i)
        )
        movers = [e for e, el in enumerate(self.elements) if el.motion.moving]
        self._movers = np.asarray(movers, dtype=np.intp)
        self._trajectories = [
            self.elements[e].motion.trajectory(self.elements[e].anchor) for e in movers
        ]
        self._arenas = [(i, s) for i, s in enumerate(specs) if isinstance(s, ArenaWalls)]
        self._build_spaces()

    # ------------------------------------------------------------------ construction

    @staticmethod
    def _backend(backend: str | None) -> str:
        if backend not in _BACKENDS:
            raise ShapeError(f"backend: expected one of {_BACKENDS}, got {backend!r}")
        return backend

    def _make_shape(self, el: Element, k: int, body: pymunk.Body) -> pymunk.Shape:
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

    def _build_spaces(self) -> None:
        n = self.num_robots
        self._spaces: list[pymunk.Space] = []
        self._part_shapes: list[list[pymunk.Shape]] = []
        self._mover_bodies: list[list[pymunk.Body]] = []
        self._robot_bodies: list[list[pymunk.Body]] = []
        self._robot_shapes: list[list[pymunk.Shape]] = []
        self._shape_part: dict[pymunk.Shape, int] = {}
        self._sweep_shapes: list[
            list[list[pymunk.Shape]]
        ] = []  # per row, per part: shapes a sweep must test
        self._robot_filters = [
            pymunk.ShapeFilter(group=i + 1, mask=_RAYS | CAT_ROBOT) for i in range(n)
        ]
        part_element: list[int] = []
        mover_of_element = {int(e): k for k, e in enumerate(self._movers)}
        for b in range(self.num_envs):
            space = pymunk.Space()
            shapes: list[pymunk.Shape] = []
            sweep_shapes: list[list[pymunk.Shape]] = []
            bodies: list[pymunk.Body] = []
            for e, el in enumerate(self.elements):
                if e in mover_of_element:
                    body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                    space.add(body)
                    bodies.append(body)
                else:
                    body = space.static_body
                for k in range(len(el.parts)):
                    shape = self._make_shape(el, k, body)
                    space.add(shape)
                    self._shape_part[shape] = len(shapes)
                    helpers = [shape]
                    if isinstance(shape, pymunk.Segment):
                        for end in (shape.a, shape.b):
                            cap = pymunk.Circle(body, shape.radius, end)
                            moving = shape.filter.categories == CAT_MOVING
                            cap.filter = pymunk.ShapeFilter(
                                categories=_CAT_MOVING_CAP if moving else CAT_CAP
                            )
                            space.add(cap)
                            self._shape_part[cap] = len(shapes)
                            helpers.append(cap)
                    sweep_shapes.append(helpers)
                    shapes.append(shape)
                    if b == 0:
                        part_element.append(e)
            self._spaces.append(space)
            self._part_shapes.append(shapes)
            self._sweep_shapes.append(sweep_shapes)
            self._mover_bodies.append(bodies)
            # robot circles are added on first use (robot queries only): big swarms would
            # otherwise pay for thousands of shapes they never query
            self._robot_bodies.append([])
            self._robot_shapes.append([])
        self._part_element = np.asarray(part_element, dtype=np.intp)
        self._part_mover = np.array(
            [mover_of_element.get(int(e), -1) for e in part_element], dtype=np.intp
        )
        self._part_moves = self._part_mover >= 0
        self._part_obstacle = np.array(
            [self.elements[e].index for e in part_element], dtype=np.intp
        )
        self.table = self._table_from_pymunk(self._part_shapes[0])
        # element → its parts, padded with -1 (an element may have several convex parts)
        counts = np.bincount(self._part_element, minlength=self.num_elements)
        self._single_part = bool(np.all(counts == 1))
        self._element_parts = np.full(
            (self.num_elements, max(1, int(counts.max(initial=1)))), -1, dtype=np.intp
        )
        for e in range(self.num_elements):
            ids = np.flatnonzero(self._part_element == e)
            self._element_parts[e, : len(ids)] = ids

    def _table_from_pymunk(self, shapes: list[pymunk.Shape]) -> PartTable:
        """The fast path's tables, read back from the pymunk shapes themselves (rest pose)."""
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
        boxes = tuple(
            (arena.bounds, np.flatnonzero(self._part_obstacle == i)) for i, arena in self._arenas
        )
        return PartTable.build(kinds, verts, radii, list(self._part_element), boxes)

    # ------------------------------------------------------------------ basic properties

    @property
    def num_robots(self) -> int:
        return int(self.robot_radius.shape[0])

    @property
    def num_elements(self) -> int:
        return len(self.elements)

    @property
    def num_parts(self) -> int:
        return self.table.num_parts

    @property
    def part_element(self) -> np.ndarray:
        """(P,) the element (distance-field term) each convex part belongs to."""
        return self._part_element

    def part_shapes(self, b: int) -> list[pymunk.Shape]:
        """Row ``b``'s pymunk shapes of the convex parts, in the order of :attr:`table`."""
        return list(self._part_shapes[b])

    def space(self, b: int, t: float = 0.0) -> pymunk.Space:
        """Row ``b``'s pymunk Space with its moving obstacles placed at time ``t`` (for drawing, debugging)."""
        self._place(b, self.part_displacement(np.full(self.num_envs, float(t))))
        return self._spaces[b]

    # ------------------------------------------------------------------ argument checks

    def _pos(self, name: str, pos: object) -> np.ndarray:
        if (
            type(pos) is np.ndarray
            and pos.dtype == np.float64
            and pos.shape == (self.num_envs, self.num_robots, 2)
            and math.isfinite(pos.sum())
        ):
            return pos  # what as_float_array returns for a valid float64 array (and no error)
        return as_float_array(name, pos, (self.num_envs, self.num_robots, 2))

    def _time(self, name: str, t: object) -> np.ndarray:
        if type(t) in (float, int) and -1e300 < t < 1e300:
            return np.full(self.num_envs, float(t))  # the scalar case below, without its checks
        if (
            type(t) is np.ndarray
            and t.dtype == np.float64
            and t.shape == (self.num_envs,)
            and math.isfinite(t.sum())
        ):
            return t  # what the checks below return for a valid (B,) float64 array
        arr = as_float_array(name, t)
        if arr.ndim == 0:
            return np.full(self.num_envs, float(arr))
        if arr.shape != (self.num_envs,):
            raise ShapeError(
                f"{name}: expected a scalar or shape ({self.num_envs},), got {arr.shape}"
            )
        return arr

    # ------------------------------------------------------------------ poses

    def element_displacement(self, t: np.ndarray | float) -> np.ndarray:
        """(B, E, 2) translation of every distance-field element at times ``t`` (B,) [s] (0 if static)."""
        t = self._time("t", t)
        out = np.zeros((self.num_envs, self.num_elements, 2))
        for k, e in enumerate(self._movers):
            out[:, e] = self._trajectories[k](t)
        return out

    def part_displacement(self, t: np.ndarray | float) -> np.ndarray | None:
        """(B, P, 2) translation of every convex part at ``t``, or ``None`` when nothing moves."""
        if len(self._movers) == 0:
            return None
        t = self._time("t", t)
        out = np.zeros((self.num_envs, self.num_parts, 2))
        for k, e in enumerate(self._movers):
            out[:, self._element_parts[e][self._element_parts[e] >= 0]] = self._trajectories[k](t)[
                :, None, :
            ]
        return out

    def _place(self, b: int, disp: np.ndarray | None) -> None:
        """Move row ``b``'s kinematic obstacle bodies to ``disp`` (B, P, 2) and refresh pymunk's caches."""
        if disp is None:
            return
        space = self._spaces[b]
        for k, body in enumerate(self._mover_bodies[b]):
            part = int(self._element_parts[self._movers[k], 0])
            body.position = (float(disp[b, part, 0]), float(disp[b, part, 1]))
            # pymunk caches world vertices and bounding boxes per shape: without this,
            # queries would still see the previous pose
            space.reindex_shapes_for_body(body)

    def _place_part(self, b: int, part: int, shift: np.ndarray) -> None:
        """Move the kinematic body carrying moving ``part`` of row ``b`` to translation ``shift`` (2,)."""
        k = int(np.searchsorted(self._movers, self._part_element[part]))
        body = self._mover_bodies[b][k]
        body.position = (float(shift[0]), float(shift[1]))
        self._spaces[b].reindex_shapes_for_body(body)

    def _place_robots(self, b: int, pos: np.ndarray) -> None:
        """Put row ``b``'s robot circles at ``pos[b]`` (B, N, 2), creating them the first time."""
        space = self._spaces[b]
        if not self._robot_bodies[b]:
            for i in range(self.num_robots):
                body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                body.position = (float(pos[b, i, 0]), float(pos[b, i, 1]))
                shape = pymunk.Circle(body, float(self.robot_radius[i]))
                shape.filter = pymunk.ShapeFilter(group=i + 1, categories=CAT_ROBOT, mask=CAT_ROBOT)
                space.add(body, shape)
                self._robot_bodies[b].append(body)
                self._robot_shapes[b].append(shape)
        for i, body in enumerate(self._robot_bodies[b]):
            body.position = (float(pos[b, i, 0]), float(pos[b, i, 1]))
            space.reindex_shapes_for_body(body)

    # ------------------------------------------------------------------ distance field

    def _element_min(self, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Union of each element's parts (B, N, P) -> distance (B, N, E) and the nearest part (B, N, E)."""
        if self._single_part:  # parts are stored in element order
            return dist, np.broadcast_to(np.arange(self.num_parts), dist.shape)
        first = self._element_parts[:, 0]
        d_e = dist[..., first]
        p_e = np.broadcast_to(first, d_e.shape).copy()
        for e in np.flatnonzero(self._element_parts[:, 1:].max(axis=1) >= 0):
            for p in self._element_parts[e, 1:]:
                if p < 0:
                    break
                closer = dist[..., p] < d_e[..., e]
                d_e[..., e] = np.where(closer, dist[..., p], d_e[..., e])
                p_e[..., e] = np.where(closer, p, p_e[..., e])
        return d_e, p_e

    def _details(
        self,
        pos: np.ndarray,
        disp: np.ndarray | None,
        bi: np.ndarray,
        ni: np.ndarray,
        pi: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Unit normal (M, 2) and ρ (M,) of robots (bi, ni) with respect to parts pi (fast path)."""
        x = pos[bi, ni] if disp is None else pos[bi, ni] - disp[bi, pi]
        _, g, r = pair_query(self.table, pi, x, normals=True)
        return g, r

    def _pymunk_distances(self, pos: np.ndarray, t: np.ndarray, max_dist: np.ndarray) -> tuple:
        """Per element (B, N, E) distance/normal/ρ from ``Space.point_query``; inf where none within max_dist (B, N)."""
        b_, n_ = pos.shape[:2]
        e_ = self.num_elements
        dist = np.full((b_, n_, e_), np.inf)
        normal = np.zeros((b_, n_, e_, 2))
        rho = np.full((b_, n_, e_), np.inf)
        disp = self.part_displacement(t)
        # broad phase: bounding circles, so pymunk is only asked about robots near something
        rel = pos[:, :, None, :] if disp is None else pos[:, :, None, :] - disp[:, None]
        lower = np.linalg.norm(rel - self.table.center, axis=-1) - self.table.bound
        near = np.any(lower < max_dist[..., None], axis=-1)
        tab = self.table
        for b in np.flatnonzero(np.any(near, axis=1)):
            self._place(b, disp)
            space = self._spaces[b]
            for i in np.flatnonzero(near[b]):
                x = pos[b, i]
                md = float(max_dist[b, i])
                for info in space.point_query(
                    (float(x[0]), float(x[1])), md if np.isfinite(md) else float("inf"), _OBSTACLES
                ):
                    p = self._shape_part[info.shape]
                    e = int(self._part_element[p])
                    if info.distance >= dist[b, i, e]:
                        continue
                    g = np.array(tuple(info.gradient))
                    r = float(tab.radius[p])
                    shift = 0.0 if disp is None else disp[b, p]
                    # nearest point of the unrounded shape, to tell corners from faces
                    core = np.array(tuple(info.point)) - r * g
                    q = tab.slot[p]
                    if tab.kind[p] == CIRCLE:
                        rr = float(np.linalg.norm(x - (tab.circ_c[q] + shift)))
                    elif info.distance + r < 0:
                        rr = np.inf  # inside a polygon core: the nearest face is flat
                    else:
                        if tab.kind[p] == CAPSULE:
                            corners = np.stack([tab.cap_a[q], tab.cap_b[q]]) + shift
                        else:
                            corners = tab.poly_v[q] + shift
                        gap = np.linalg.norm(corners - core, axis=1)
                        scale = 1.0 + float(np.max(np.abs(corners)))
                        rr = (
                            float(np.linalg.norm(x - corners[np.argmin(gap)]))
                            if gap.min() <= 1e-9 * scale
                            else np.inf
                        )
                    dist[b, i, e] = info.distance
                    normal[b, i, e] = g
                    rho[b, i, e] = rr
        return dist, normal, rho

    def element_distances(
        self,
        pos: np.ndarray,
        t: np.ndarray | float,
        *,
        cutoff: np.ndarray | float | None = None,
        backend: str | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance, normal and ρ from each robot centre to each element (B, N, E[, 2]).

        Distances are from the robot *centre* to the element's surface (negative inside);
        for an element with several convex parts, the values of the part nearest the robot
        (union distance). With ``cutoff`` (B, N) or scalar, only distances below it are
        guaranteed exact (``fast``: others are lower bounds ≥ cutoff; ``pymunk``: inf).
        """
        pos = self._pos("pos", pos)
        t = self._time("t", t)
        backend = self._backend(backend or self.backend)
        if backend == "pymunk":
            cut = (
                np.full(pos.shape[:2], np.inf)
                if cutoff is None
                else np.broadcast_to(np.asarray(cutoff, dtype=np.float64), pos.shape[:2])
            )
            return self._pymunk_distances(pos, t, cut)
        disp = self.part_displacement(t)
        d_e, p_e = self._element_min(part_distances(self.table, pos, disp, cutoff))
        normal = np.zeros((*d_e.shape, 2))
        rho = np.full(d_e.shape, np.inf)
        sel = (
            np.isfinite(d_e)
            if cutoff is None
            else d_e
            < np.broadcast_to(np.asarray(cutoff, dtype=np.float64), pos.shape[:2])[..., None]
        )
        bi, ni, ei = np.nonzero(sel)
        normal[bi, ni, ei], rho[bi, ni, ei] = self._details(pos, disp, bi, ni, p_e[bi, ni, ei])
        return d_e, normal, rho

    def geometry(
        self,
        pos: np.ndarray,
        t: np.ndarray | float,
        influence: float,
        *,
        backend: str | None = None,
    ) -> ObstacleGeometry:
        """Every obstacle element whose clearance is below ``influence``, per robot (DESIGN §3).

        Args:
            pos: (B, N, 2) robot centres [length]; t: (B,) or scalar time [s].
            influence: the FIRAS influence distance d0 [length]: an element is listed when
                its clearance (surface distance − robot radius) is below it.
            backend: ``"fast"`` or ``"pymunk"`` (default: the world's).

        Returns:
            :class:`ObstacleGeometry` with K = the largest number of listed elements of any
            robot: ``distance`` (B, N, K) centre-to-surface distance (negative inside),
            ``normal`` (B, N, K, 2) its unit gradient, ``rho`` (B, N, K) the distance to the
            centre of curvature of the nearest boundary point (inf on flat faces), ``mask``.
            One entry per element (a concave polygon reports its nearest convex part), so a
            corridor between two walls gives two entries and its FIRAS terms add.
        """
        if not (
            isinstance(influence, int | float | np.floating)
            and np.isfinite(influence)
            and influence > 0
        ):
            raise ShapeError(f"influence: must be a positive length, got {influence!r}")
        pos = self._pos("pos", pos)
        t = self._time("t", t)
        backend = self._backend(backend or self.backend)
        if backend == "fast" and _jit.enabled():
            d, moving = _disp_arg(self.part_displacement(t))
            b_ = pos.shape[0]
            return ObstacleGeometry(
                *_jit.pick(_kernels.geometry_kernel, b_)(
                    *_kernels.pack(self.table), self._element_parts, _contiguous(pos), d, moving,
                    self.robot_radius, float(influence),
                )
            )  # fmt: skip
        rr = self.robot_radius[None, :]
        cut = np.broadcast_to(float(influence) + rr, pos.shape[:2])
        if backend == "pymunk":
            dist, normal, rho = self._pymunk_distances(pos, t, cut)
        else:
            disp = self.part_displacement(t)
            d_p, lookup, poly_n, poly_rho = _part_distances(
                self.table, pos, disp, cut, details=True
            )
            dist, p_e = self._element_min(d_p)
        mask = dist - rr[..., None] < influence
        # keep the listed elements, in element order, in the first K slots of each robot
        k = int(mask.sum(axis=-1).max(initial=0))
        bi, ni, ei = np.nonzero(mask)
        # np.nonzero lists entries robot by robot: an entry's slot is its rank within its robot
        key = bi * mask.shape[1] + ni
        run = (
            np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
            if len(key)
            else np.zeros(0, dtype=np.intp)
        )
        slot = np.arange(len(key)) - np.repeat(run, np.diff(np.r_[run, len(key)]))
        shape = (*mask.shape[:2], k)
        d, r, m = np.full(shape, np.inf), np.full(shape, np.inf), np.zeros(shape, dtype=bool)
        nrm = np.zeros((*shape, 2))
        d[bi, ni, slot] = dist[bi, ni, ei]
        if backend == "pymunk":
            nrm[bi, ni, slot], r[bi, ni, slot] = normal[bi, ni, ei], rho[bi, ni, ei]
        else:
            pi = p_e[bi, ni, ei]
            # polygons: their normals and ρ came with the distances; the rest by pair queries
            is_poly = self.table.kind[pi] == POLY
            rows = lookup[bi[is_poly], ni[is_poly], self.table.slot[pi[is_poly]]]
            g, rr_ = np.zeros((len(pi), 2)), np.zeros(len(pi))
            g[is_poly], rr_[is_poly] = poly_n[rows], poly_rho[rows]
            o = ~is_poly
            g[o], rr_[o] = self._details(pos, disp, bi[o], ni[o], pi[o])
            nrm[bi, ni, slot], r[bi, ni, slot] = g, rr_
        m[bi, ni, slot] = True
        return ObstacleGeometry(d, nrm, r, m)

    def geometry_fn(
        self, influence: float, *, backend: str | None = None
    ) -> Callable[[np.ndarray, np.ndarray], ObstacleGeometry]:
        """``(pos, t) -> ObstacleGeometry`` for :func:`formation_env.law.law_step` (``geometry_fn``)."""
        return functools.partial(self.geometry, influence=influence, backend=backend)

    def clearance(
        self, pos: np.ndarray, t: np.ndarray | float, *, backend: str | None = None
    ) -> np.ndarray:
        """(B, N) smallest clearance (surface distance − robot radius) of each robot; inf without obstacles."""
        if self._backend(backend or self.backend) == "pymunk":
            dist = self.element_distances(pos, t, backend="pymunk")[0]
        elif _jit.enabled():
            pos = self._pos("pos", pos)
            d, moving = _disp_arg(self.part_displacement(self._time("t", t)))
            out = np.empty(pos.shape[:2])
            _jit.pick(_kernels.clearance_kernel, pos.shape[0])(
                *_kernels.pack(self.table), _contiguous(pos), d, moving, self.robot_radius, out
            )
            return out
        else:
            dist = part_distances(
                self.table, self._pos("pos", pos), self.part_displacement(self._time("t", t))
            )
        return np.min(dist, axis=-1, initial=np.inf) - self.robot_radius[None, :]

    def check_spawn(self, pos: np.ndarray, t: np.ndarray | float = 0.0) -> None:
        """Raise :class:`GeometryError` if a robot starts inside or overlapping an obstacle, or outside an arena.

        The message names the env row, the robot, the obstacle (index and kind) and the clearance.
        """
        pos = self._pos("pos", pos)
        dist = self._element_min(
            part_distances(self.table, pos, self.part_displacement(self._time("t", t)))
        )[0]
        clear = dist - self.robot_radius[None, :, None]
        bad = clear < 0
        if np.any(bad):
            b, i, e = (int(v) for v in np.argwhere(bad)[0])
            raise GeometryError(
                f"robot {i} of env {b} at {pos[b, i].tolist()} overlaps {self.elements[e].label}: clearance "
                f"{clear[b, i, e]:.4g} (robot radius {self.robot_radius[i]:g}); spawn it outside every obstacle"
            )
        for idx, arena in self._arenas:
            x0, y0, x1, y1 = arena.bounds
            out = (pos[..., 0] < x0) | (pos[..., 0] > x1) | (pos[..., 1] < y0) | (pos[..., 1] > y1)
            if np.any(out):
                b, i = (int(v) for v in np.argwhere(out)[0])
                raise GeometryError(
                    f"robot {i} of env {b} at {pos[b, i].tolist()} is outside obstacle {idx} (arena) with bounds "
                    f"{arena.bounds.tolist()}"
                )

    # ------------------------------------------------------------------ lidar, contacts

    def lidar(
        self,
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
        """Normalised lidar ranges (B, N, num_rays) in [0, 1] (1 = nothing within ``max_range``).

        Rays start at each robot centre; ray k points at ``heading + 2π k / num_rays`` for a
        full circle (``fov`` = 2π), else at ``heading − fov/2 + fov k / (num_rays − 1)``
        (one ray: along the heading). A reading is the distance to the first obstacle surface
        (and other robots' circles with ``include_robots``; a robot never sees itself)
        divided by ``max_range``; a robot whose centre is inside an obstacle reads 0.
        """
        pos = self._pos("pos", pos)
        heading = as_float_array("heading", heading, (self.num_envs, self.num_robots))
        t = self._time("t", t)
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
        backend = self._backend(backend or self.backend)
        k = int(num_rays)
        if fov >= 2 * np.pi - 1e-12:
            first, step = 0.0, 2 * np.pi / k
        elif k == 1:
            first, step = 0.0, 0.0
        else:
            first, step = -0.5 * fov, fov / (k - 1)
        angle0 = heading + first
        ang = angle0[..., None] + step * np.arange(k)
        direction = np.stack([np.cos(ang), np.sin(ang)], axis=-1)  # (B, N, K, 2)
        if backend == "pymunk":
            return self._lidar_pymunk(pos, direction, t, float(max_range), include_robots)
        # one ray: any positive step gives the same single ray and keeps the angular window finite
        reading = ray_cast(
            self.table,
            pos,
            angle0,
            step if step > 0 else 1.0,
            k,
            float(max_range),
            self.part_displacement(t),
        )
        n = self.num_robots
        if include_robots and n > 1:
            others = ~np.eye(n, dtype=bool)[None, :, None, :]  # (1, N, 1, N): never itself
            oz = pos[..., 0] + 1j * pos[..., 1]
            s = _ray_circles(
                oz[:, :, None, None],
                max_range * (direction[..., 0] + 1j * direction[..., 1])[..., None],
                oz[:, None, None, :],
                self.robot_radius,
                others,
            )  # (B, N, K, N)
            gap = np.abs(oz[:, :, None] - oz[:, None, :])
            inside = others[:, :, 0, :] & (gap <= self.robot_radius[None, None, :])  # (B, N, N)
            s = np.where(inside[:, :, None, :], 0.0, s)
            reading = np.minimum(reading, s.min(axis=-1))
        return np.clip(reading, 0.0, 1.0)

    def _lidar_pymunk(
        self,
        pos: np.ndarray,
        direction: np.ndarray,
        t: np.ndarray,
        max_range: float,
        include_robots: bool,
    ) -> np.ndarray:
        b_, n_, k_ = direction.shape[:3]
        out = np.ones((b_, n_, k_))
        disp = self.part_displacement(t)
        ends = (pos[:, :, None, :] + max_range * direction).tolist()
        starts = pos.tolist()
        for b in range(b_):
            self._place(b, disp)
            if include_robots:
                self._place_robots(b, pos)
            space = self._spaces[b]
            for i in range(n_):
                flt = self._robot_filters[i] if include_robots else _OBSTACLE_RAYS
                o = tuple(starts[b][i])
                for k in range(k_):
                    info = space.segment_query_first(o, tuple(ends[b][i][k]), 0.0, flt)
                    if info is not None:
                        out[b, i, k] = info.alpha
        return out

    def robot_contacts(self, pos: np.ndarray, *, backend: str | None = None) -> np.ndarray:
        """(B, N) int: how many other robots each robot's circle overlaps.

        ``pymunk`` backend: ``Space.shape_query``; ``fast``: the same circle-overlap test in numpy
        (checked equal to pymunk's in ``tests/world/test_world_lidar.py``).
        """
        pos = self._pos("pos", pos)
        backend = self._backend(backend or self.backend)
        n = self.num_robots
        if backend == "fast" and _jit.enabled():
            out = np.empty((pos.shape[0], n), dtype=np.int64)
            _jit.pick(_kernels.contacts_kernel, pos.shape[0])(
                _contiguous(pos), self.robot_radius, out
            )
            return out
        if backend == "fast":
            gap = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
            touch = gap < self.robot_radius[:, None] + self.robot_radius[None, :]
            touch &= ~np.eye(n, dtype=bool)
            return touch.sum(axis=-1).astype(np.int64)
        out = np.zeros((self.num_envs, n), dtype=np.int64)
        for b in range(self.num_envs):
            self._place_robots(b, pos)
            space = self._spaces[b]
            for i, shape in enumerate(self._robot_shapes[b]):
                out[b, i] = sum(1 for q in space.shape_query(shape) if q.contact_point_set.points)
        return out

    # ------------------------------------------------------------------ continuous collision

    def _toi(
        self,
        backend: str,
        rows: np.ndarray,
        parts: np.ndarray,
        start: np.ndarray,
        end: np.ndarray,
        radius: np.ndarray,
        disp: np.ndarray | None,
    ) -> np.ndarray:
        """Fractions (M,) at which circles of ``radius`` (M,) moving from ``start`` to ``end`` (M, 2)
        first touch part ``parts`` (M,) of row ``rows`` (M,), the parts held at ``disp`` —
        (B, P, 2) per row and part, or (M, 2) per pair; inf if never."""
        if len(rows) == 0:
            return np.zeros(0)
        per_pair = disp is not None and disp.ndim == 2  # (M, 2): each pair's own part pose
        if backend == "fast":
            if disp is None:
                origin = start
            else:
                origin = start - (disp if per_pair else disp[rows, parts])
            return pair_toi(self.table, parts, origin, end - start, radius)
        out = np.full(len(rows), np.inf)
        a_list, e_list, r_list = start.tolist(), end.tolist(), radius.tolist()
        placed = -1
        for m in np.argsort(rows, kind="stable"):
            b = int(rows[m])
            if per_pair:
                self._place_part(b, int(parts[m]), disp[m])
            elif b != placed:
                self._place(b, disp)
                placed = b
            a, e = tuple(a_list[m]), tuple(e_list[m])
            for shape in self._sweep_shapes[b][int(parts[m])]:  # a segment and its end caps
                info = shape.segment_query(a, e, r_list[m])
                if info is not None and info.alpha < out[m]:
                    out[m] = info.alpha
        return out

    def _path_lengths(self, delta: np.ndarray, dd: np.ndarray | None) -> np.ndarray:
        """(B, N, P) length of each robot's path relative to each part (moving parts move too)."""
        own = np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)[..., None]
        length = np.repeat(own, self.num_parts, axis=-1)
        if dd is not None:
            mov = np.flatnonzero(self._part_mover >= 0)
            rx = delta[..., 0, None] - dd[:, None, mov, 0]
            ry = delta[..., 1, None] - dd[:, None, mov, 1]
            length[..., mov] = np.sqrt(rx * rx + ry * ry)
        return length

    def _max_path(self, delta: np.ndarray, dd: np.ndarray | None) -> np.ndarray:
        """(B, N) an upper bound of the relative path lengths (triangle inequality)."""
        own = np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)
        if dd is None:
            return own
        return own + np.sqrt(np.max(dd[..., 0] ** 2 + dd[..., 1] ** 2, axis=-1))[:, None]

    def _sweep(
        self,
        start: np.ndarray,
        end: np.ndarray,
        disp0: np.ndarray | None,
        disp1: np.ndarray | None,
        radius: np.ndarray,
        active: np.ndarray,
        backend: str,
        c_start: np.ndarray | None = None,
        length: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """First contact of circles of ``radius`` (B, N) swept from ``start`` to ``end`` (B, N, 2).

        Moving parts are swept in their own frame (relative motion, linear within the step).
        An exact numpy broad phase — distances are 1-Lipschitz, so a path of length L whose
        ends have clearances c_a, c_b never comes closer than (c_a + c_b − L)/2 — leaves the
        narrow phase (numpy or pymunk) only the robot–part pairs that could touch. Returns
        ``alpha`` (B, N) (1 = no hit) and the hit ``part`` (B, N).
        """
        tab = self.table
        b_, n_ = start.shape[:2]
        if backend == "fast" and c_start is None and length is None and _jit.enabled():
            d0, moving = _disp_arg(disp0)
            d1, _ = _disp_arg(disp1)
            alpha, part = _jit.pick(_kernels.sweep_kernel, b_)(
                *_kernels.pack(tab), self._part_moves, _contiguous(start), _contiguous(end),
                d0, d1, moving, self.robot_radius, self.skin, _contiguous(radius),
                np.ascontiguousarray(active, dtype=bool),
            )  # fmt: skip
            return alpha, part
        rr = self.robot_radius[None, :]
        dd = None if disp0 is None else disp1 - disp0
        if length is None:
            length = self._path_lengths(end - start, dd)
        if c_start is None:
            cut = rr + self._max_path(end - start, dd) + 3 * self.skin
            c_start = part_distances(tab, start, disp0, cut) - rr[..., None]
        margin = radius - rr
        alpha = np.ones((b_, n_))
        part = np.full((b_, n_), -1, dtype=np.intp)
        # cheap test first (the start alone), then both ends for the pairs that remain
        bi, ni, pi = np.nonzero(
            active[..., None] & (length > 0) & (c_start - length <= margin[..., None] + 1e-12)
        )
        if len(bi) == 0:
            return alpha, part
        end_rest = end[bi, ni] if disp1 is None else end[bi, ni] - disp1[bi, pi]
        c_end = pair_query(tab, pi, end_rest)[0] - self.robot_radius[ni]
        keep = 0.5 * (c_start[bi, ni, pi] + c_end - length[bi, ni, pi]) <= margin[bi, ni] + 1e-12
        bi, ni, pi = bi[keep], ni[keep], pi[keep]
        if backend == "pymunk" and len(bi):
            # static parts: one Space.segment_query_first per robot; moving ones pair by pair below
            moving = self._part_mover[pi] >= 0
            stat = np.zeros((b_, n_), dtype=bool)
            stat[bi[~moving], ni[~moving]] = True
            for b, i in zip(*np.nonzero(stat)):
                info = self._spaces[b].segment_query_first(
                    (float(start[b, i, 0]), float(start[b, i, 1])),
                    (float(end[b, i, 0]), float(end[b, i, 1])),
                    float(radius[b, i]),
                    _STATIC_SWEEP,
                )
                if info is not None:
                    alpha[b, i] = info.alpha
                    part[b, i] = self._shape_part[info.shape]
            bi, ni, pi = bi[moving], ni[moving], pi[moving]
        if len(bi):
            rel_end = (
                end[bi, ni] if dd is None else end[bi, ni] - dd[bi, pi]
            )  # the part held at its t_old pose
            a = self._toi(backend, bi, pi, start[bi, ni], rel_end, radius[bi, ni], disp0)
            key = bi * n_ + ni
            flat = alpha.reshape(-1)
            np.minimum.at(flat, key, a)
            win = np.isfinite(a) & (a <= flat[key])
            part.reshape(-1)[key[win]] = pi[win]
        return alpha, part

    def resolve(
        self,
        old_pos: np.ndarray,
        new_pos: np.ndarray,
        t_old: np.ndarray | float,
        t_new: np.ndarray | float,
        groups: np.ndarray | Sequence[int],
        project_fn: Callable[[np.ndarray], Any] | None = None,
        *,
        backend: str | None = None,
    ) -> Resolution:
        """Continuous collision of one step (DESIGN §4 step 9): no robot ends inside an obstacle.

        Args:
            old_pos: (B, N, 2) positions at ``t_old`` (outside every obstacle).
            new_pos: (B, N, 2) positions the law wants at ``t_new``.
            t_old, t_new: (B,) or scalar times [s] of the two poses of moving obstacles.
            groups: (N,) integer labels; robots with one label (joined by constraints, see
                :func:`formation_env.law.constraint_groups`) stop together.
            project_fn: ``pos (B', N, 2) -> object with .pos (B', N, 2)``, the projection onto
                the holonomic constraints (``FormationModel.project``); ``None`` if there are none.
            backend: narrow phase of the sweeps: ``"fast"`` (analytic numpy time of impact) or
                ``"pymunk"`` (``Space.segment_query_first`` / ``Shape.segment_query``).

        Rules:
            1. Each robot's circle, grown by ``skin``, is swept from its old to its new centre
               against every obstacle (moving ones in relative motion); a robot that would hit
               stops at the contact fraction. A robot already within ``skin`` of a part and
               moving into it stops at once (fraction 0); one moving away sweeps with a gap
               of half its current clearance, so clearances never creep to zero.
            2. A group stops at the smallest fraction of its members; a stopped group is
               projected with ``project_fn`` and its straight paths re-swept; if that would
               touch an obstacle the fraction is halved (``max_bisections`` times, then 0).
            3. Moving obstacles: a robot that a moving obstacle overlaps at ``t_new`` (it
               stopped, or stood, in the obstacle's way) has its whole group translated out to
               ``skin`` from every obstacle, then re-projected: along the obstacle's motion if
               that frees it without crossing another obstacle, else along the contact normal,
               else along the motion turned by ±45°, ±90°, ±135°, 180° (the last means the
               obstacle ran over it). It is reported as a collision (and ``pushed``). If no
               direction frees it, the group stays and is flagged ``crushed``.

        Returns:
            A :class:`Resolution`.
        """
        old = self._pos("old_pos", old_pos)
        new = self._pos("new_pos", new_pos)
        t0, t1 = self._time("t_old", t_old), self._time("t_new", t_new)
        gl = _group_labels(groups, self.num_robots)
        backend = self._backend(backend or self.backend)
        b_, n_ = old.shape[:2]
        ng = int(gl.max()) + 1
        skin = self.skin
        collided = np.zeros((b_, n_), dtype=bool)
        obstacle = np.full((b_, n_), -1, dtype=np.intp)
        pushed = np.zeros((b_, n_), dtype=bool)
        crushed = np.zeros((b_, n_), dtype=bool)
        if self.num_parts == 0:
            return Resolution(new.copy(), collided, np.ones((b_, n_)), obstacle, pushed, crushed)
        tab = self.table
        disp0, disp1 = self.part_displacement(t0), self.part_displacement(t1)
        if backend == "fast" and _jit.enabled():
            d0, moving = _disp_arg(disp0)
            d1, _ = _disp_arg(disp1)
            c0, radius, alpha, part, _, _ = _jit.pick(_kernels.resolve_start_kernel, b_)(
                *_kernels.pack(tab), self._part_moves, _contiguous(old), _contiguous(new),
                d0, d1, moving, self.robot_radius, skin, _ZONE,
            )  # fmt: skip
            if alpha.min() >= 1.0 and c0.min() >= 0.0:
                # nobody stopped and nobody started overlapping: rules 2 and 3 change nothing
                return Resolution(new.copy(), collided, alpha, obstacle, pushed, crushed)
        else:
            c0, radius, alpha, part = self._resolve_start(old, new, disp0, disp1, backend)
        hit = alpha < 1.0
        collided |= hit
        obstacle[hit] = self._part_obstacle[part[hit]]

        # rule 2: groups stop together and are re-projected
        fg = np.ones((b_, ng))
        np.minimum.at(fg, (slice(None), gl), alpha)
        pos = new.copy()
        if np.any(fg < 1.0):
            pos, fg = self._stop_groups(old, new, fg, gl, disp0, disp1, radius, project_fn, backend)
        fraction = fg[:, gl]

        # rule 3: moving obstacles push what they reach. A robot that made its whole relative
        # sweep ends outside every part. A moving part reached the robot within the step if
        # the robot's own sweep hit it first, or if the robot stopped (at fraction f) and the
        # part, moving on from its pose at f, sweeps over the robot's final position.
        by_mover = np.where(hit & (self._part_mover[np.maximum(part, 0)] >= 0), part, -1)
        mov = np.flatnonzero(self._part_mover >= 0)
        sb, sn = np.nonzero((fraction < 1.0) & (c0 >= 0.0) & (by_mover < 0))
        if len(mov) and len(sb):
            mb, mn, mp = np.repeat(sb, len(mov)), np.repeat(sn, len(mov)), np.tile(mov, len(sb))
            f = fraction[mb, mn, None]
            at_f = disp0[mb, mp] + f * (disp1[mb, mp] - disp0[mb, mp])
            x = pos[mb, mn]
            a = self._toi(
                backend, mb, mp, x, x - (disp1[mb, mp] - at_f), self.robot_radius[mn], at_f
            )
            first = np.full((b_, n_), np.inf)
            np.minimum.at(first, (mb, mn), a)
            win = np.isfinite(a) & (a <= first[mb, mn])
            by_mover[mb[win], mn[win]] = mp[win]
        # robots that started overlapping something (crushed before) are freed if possible
        over = np.zeros((b_, n_), dtype=bool)
        ib, in_ = np.nonzero(c0 < 0.0)
        if len(ib):
            cb, cn = np.repeat(ib, tab.num_parts), np.repeat(in_, tab.num_parts)
            cp = np.tile(np.arange(tab.num_parts), len(ib))
            x_rest = pos[cb, cn] if disp1 is None else pos[cb, cn] - disp1[cb, cp]
            c_fin = pair_query(tab, cp, x_rest)[0] - self.robot_radius[cn]
            over[cb[c_fin < 0.0], cn[c_fin < 0.0]] = True
        if np.any(over) or np.any(by_mover >= 0):
            q, freed, stuck, hits = self._push(
                pos, over, by_mover, gl, disp0, disp1, project_fn, backend
            )
            pos = q
            pushed |= freed
            crushed |= stuck
            touched = hits >= 0
            collided |= touched
            obstacle[touched] = self._part_obstacle[hits[touched]]
        return Resolution(pos, collided, fraction, obstacle, pushed, crushed)

    def _resolve_start(self, old, new, disp0, disp1, backend):
        """Rule 1 of :meth:`resolve` (numpy; the reference of ``_kernels.resolve_start_kernel``):
        the smallest start clearance below the contact zone ``c0`` (B, N) (inf elsewhere), the
        swept radius (B, N), and the sweep's ``alpha``, ``part`` (B, N)."""
        tab = self.table
        skin = self.skin
        b_, n_ = old.shape[:2]
        rr = self.robot_radius[None, :]
        delta = new - old
        dd = None if disp0 is None else disp1 - disp0
        length = self._path_lengths(delta, dd)
        cut = rr + self._max_path(delta, dd) + 3 * skin
        c0p = part_distances(tab, old, disp0, cut) - rr[..., None]
        # rule 1, contact zone: the distance to a convex part is convex along a line, so a
        # robot touching a part and not moving into it can only gain clearance from it.
        # Only the (few) pairs in the zone are looked at: everywhere else the margin is the skin.
        zb, zn, zp = np.nonzero(c0p < _ZONE * skin)
        c0 = np.full((b_, n_), np.inf)  # the smallest clearance, where it is below the zone
        np.minimum.at(c0, (zb, zn), c0p[zb, zn, zp])
        inward = np.zeros((b_, n_), dtype=bool)
        part_in = np.full((b_, n_), -1, dtype=np.intp)
        if len(zb):
            x_rest = old[zb, zn] if disp0 is None else old[zb, zn] - disp0[zb, zp]
            _, n0, _ = pair_query(tab, zp, x_rest, normals=True)
            rel_z = delta[zb, zn] if dd is None else delta[zb, zn] - dd[zb, zp]
            into = np.sum(n0 * rel_z, axis=-1) < -1e-9 * length[zb, zn, zp]
            inward[zb[into], zn[into]] = True
            part_in[zb[into], zn[into]] = zp[into]
        margin = np.full((b_, n_), skin)
        close = c0 < _ZONE * skin
        margin[close] = c0[close] - np.maximum(0.5 * np.abs(c0[close]), 1e-12)
        radius = np.maximum(rr + margin, 0.0)
        alpha, part = self._sweep(old, new, disp0, disp1, radius, ~inward, backend, c0p, length)
        alpha[inward] = 0.0
        part[inward] = part_in[inward]
        return c0, radius, alpha, part

    def _stop_groups(self, old, new, fg, gl, disp0, disp1, radius, project_fn, backend):
        """Rule 2 of :meth:`resolve`: stopped groups at their fraction, projected and re-checked."""
        rr = self.robot_radius[None, :]
        margin = radius - rr
        check_radius = np.maximum(rr + margin - 0.5 * np.abs(margin), 0.0)
        delta = new - old
        pos = new
        for attempt in range(self.max_bisections + 1):
            f = fg[:, gl]
            stopped = f < 1.0
            pos = np.where(stopped[..., None], old + f[..., None] * delta, new)
            pos = np.where((f == 0.0)[..., None], old, pos)
            rows = np.flatnonzero(np.any(stopped & (f > 0.0), axis=1))
            if project_fn is None or len(rows) == 0:
                return pos, fg
            interp = pos[rows]
            proj = np.asarray(project_fn(interp).pos, dtype=np.float64)
            take = stopped[rows] & (f[rows] > 0.0)
            sub = np.where(take[..., None], proj, interp)
            pos[rows] = sub
            moved = np.zeros(stopped.shape, dtype=bool)
            moved[rows] = take & np.any(sub != interp, axis=-1)
            if not np.any(moved):
                return pos, fg
            # a projected path is no longer part of the swept one: sweep it again
            a, _ = self._sweep(old, pos, disp0, disp1, check_radius, moved, backend)
            bad = moved & (a < 1.0)
            if not np.any(bad):
                return pos, fg
            bad_g = np.zeros(fg.shape, dtype=bool)
            bad_b, bad_i = np.nonzero(bad)
            bad_g[bad_b, gl[bad_i]] = True
            fg = np.where(bad_g, 0.5 * fg if attempt < self.max_bisections - 1 else 0.0, fg)
        f = fg[:, gl]
        return np.where((f == 0.0)[..., None], old, pos), fg

    def _push(self, pos, over, by_mover, gl, disp0, disp1, project_fn, backend):
        """Rule 3 of :meth:`resolve`, for every group at once whose member is overlapped at
        ``t_new`` (``over`` (B, N)) or was reached during the step by moving part ``by_mover``
        (B, N), −1 if none.

        Returns new positions (B, N, 2), pushed and crushed flags (B, N) and the part that
        touched each robot (B, N) (−1 if none).
        """
        tab = self.table
        skin = self.skin
        b_, n_ = over.shape
        out = pos.copy()
        pushed = np.zeros((b_, n_), dtype=bool)
        crushed = np.zeros((b_, n_), dtype=bool)
        hits = np.full((b_, n_), -1, dtype=np.intp)
        ob, oi = np.nonzero(over | (by_mover >= 0))
        ng = int(gl.max()) + 1
        key = np.unique(ob * ng + gl[oi])
        groups = np.stack([key // ng, key % ng], axis=1)  # (J, 2): row, group label
        order = np.argsort(gl, kind="stable")  # robots grouped by label, in index order
        start = np.searchsorted(gl[order], np.arange(ng + 1))
        size = np.diff(start)[groups[:, 1]]
        mj = np.repeat(np.arange(len(groups)), size)
        mi = order[
            np.repeat(start[groups[:, 1]], size)
            + np.arange(len(mj))
            - np.repeat(np.cumsum(size) - size, size)
        ]
        mb = groups[mj, 0]
        nj = len(groups)
        rm = self.robot_radius[mi]
        p0 = pos[mb, mi]
        d1 = None if disp1 is None else disp1[mb]  # (M, P, 2)
        c_start = (
            part_distances(tab, p0[:, None, :], d1, (rm + 2 * skin)[:, None])[:, 0, :] - rm[:, None]
        )
        overlap = c_start < 0.0
        swept = by_mover[mb, mi]  # (M,)
        hit_m = np.where(
            swept >= 0, swept, np.where(np.any(overlap, axis=1), np.argmin(c_start, axis=1), -1)
        )
        hits[mb, mi] = hit_m
        pushing = overlap.copy()
        pushing[np.flatnonzero(swept >= 0), swept[swept >= 0]] = True
        # a member may pass through the obstacles that push it, never through another
        same = self._part_element[:, None] == self._part_element[None, :]
        pusher = (pushing.astype(np.int64) @ same.astype(np.int64)) > 0  # (M, P)
        # the leading contact of each group (reached by a mover first, else the deepest) and its normal
        cmin = c_start.min(axis=1)
        order = np.lexsort((cmin, swept < 0, mj))
        first = order[np.r_[True, mj[order][1:] != mj[order][:-1]]]  # one member per group
        p_star = np.where(swept[first] >= 0, swept[first], np.argmin(c_start[first], axis=1))
        x_star = p0[first] if d1 is None else p0[first] - d1[first, p_star]
        normal = pair_query(tab, p_star, x_star, normals=True)[1]
        base = normal.copy()
        along_motion = np.zeros(nj, dtype=bool)
        if disp0 is not None:
            move = disp1[mb[first], p_star] - disp0[mb[first], p_star]
            norm = np.linalg.norm(move, axis=1)
            along_motion = norm > 0
            base = np.where(
                along_motion[:, None], move / np.where(along_motion, norm, 1.0)[:, None], normal
            )
        # along the obstacle's motion first, then the shortest way out, then ever further from the motion
        dirs = [base, normal]
        for k in (1, -1, 2, -2, 3, -3, 4):
            c, s = np.cos(k * np.pi / 4), np.sin(k * np.pi / 4)
            dirs.append(
                np.stack([c * base[:, 0] - s * base[:, 1], s * base[:, 0] + c * base[:, 1]], axis=1)
            )
        done = np.zeros(nj, dtype=bool)
        result = p0.copy()
        moved = np.zeros(nj, dtype=bool)
        for k_dir, d_j in enumerate(dirs):
            live = ~done
            if not np.any(live):
                break
            d_m = d_j[mj]
            shift = np.zeros(nj)
            if k_dir == 0:
                # carried by the obstacle: in front of where its motion takes it, even if it
                # already passed over the robot by t_new
                pm, pp = np.nonzero(
                    pushing & (self._part_mover >= 0) & (live & along_motion)[mj][:, None]
                )
                if len(pm):
                    np.maximum.at(
                        shift,
                        mj[pm],
                        self._exit_along(
                            backend, mb[pm], pp, p0[pm], d_m[pm], rm[pm] + skin, d1[pm, pp], disp1
                        ),
                    )
            for it in range(self.max_push_iterations + 1):
                q = p0 + shift[mj][:, None] * d_m
                c = part_distances(tab, q[:, None, :], d1, (rm + 2 * skin)[:, None])[:, 0, :]
                c -= rm[:, None]
                need = (c < 0.5 * skin) & live[mj][:, None]
                if not np.any(need) or it == self.max_push_iterations:
                    break
                pm, pp = np.nonzero(need)
                grow = np.zeros(nj)
                exits = self._exit_along(
                    backend,
                    mb[pm],
                    pp,
                    q[pm],
                    d_m[pm],
                    rm[pm] + skin,
                    None if d1 is None else d1[pm, pp],
                    disp1,
                )
                np.maximum.at(grow, mj[pm], exits)
                shift += grow
            cand = live.copy()
            cand[np.unique(mj[np.any(need, axis=1)])] = False
            if not np.any(cand):
                continue
            q = p0 + shift[mj][:, None] * d_m
            if project_fn is not None:
                sel = np.flatnonzero(cand[mj])
                rows, inv = np.unique(mb[sel], return_inverse=True)
                full = pos[rows].copy()
                full[inv, mi[sel]] = q[sel]
                proj = np.asarray(project_fn(full).pos, dtype=np.float64)
                q[sel] = proj[inv, mi[sel]]
                c = (
                    part_distances(tab, q[:, None, :], d1, (rm + 2 * skin)[:, None])[:, 0, :]
                    - rm[:, None]
                )
            # clearances beyond the cutoff are lower bounds: exact in sign, conservative below
            bad = np.any(c < 0.0, axis=1) & cand[mj]
            bad |= self._push_blocked(q, p0, rm, mb, pusher, c_start, c, disp1, cand[mj], backend)
            cand[np.unique(mj[bad])] = False
            ok_m = cand[mj]
            result[ok_m] = q[ok_m]
            moved |= cand & (shift > 0)
            done |= cand
        out[mb, mi] = result
        pushed[mb, mi] = moved[mj]
        crushed[mb, mi] = ~done[mj]
        return out, pushed, crushed, hits

    def _exit_along(self, backend, rows, parts, q, d, radius, shift_rest, disp1) -> np.ndarray:
        """How far points ``q`` (M, 2) must move along unit ``d`` (M, 2) to leave parts ``parts``
        grown by ``radius`` (M,) at their ``t_new`` pose (0 if the forward ray misses them)."""
        centre = self.table.center[parts] + (0.0 if shift_rest is None else shift_rest)
        far_len = np.linalg.norm(q - centre, axis=1) + self.table.bound[parts] + radius + 1.0
        far = q + far_len[:, None] * d
        # cast back from beyond the part: the first hit is where the forward ray leaves the grown part
        a = self._toi(backend, rows, parts, far, q, radius, disp1)
        return np.where(np.isfinite(a), far_len * (1.0 - a), 0.0)

    def _push_blocked(self, q, p0, rm, mb, pusher, c_a, c_q, disp1, active, backend) -> np.ndarray:
        """(M,) a pushed member's straight path p0 → q would cross a part of an obstacle not pushing it."""
        length = np.linalg.norm(q - p0, axis=1)
        near = active[:, None] & ~pusher & (length > 0)[:, None]
        near &= 0.5 * (c_a + c_q - length[:, None]) <= 1e-12
        pm, pp = np.nonzero(near)
        blocked = np.zeros(len(q), dtype=bool)
        if len(pm):
            a = self._toi(backend, mb[pm], pp, p0[pm], q[pm], rm[pm], disp1)
            blocked[pm[np.isfinite(a)]] = True
        return blocked
