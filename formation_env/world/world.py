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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymunk

from formation_env.errors import GeometryError, ShapeError
from formation_env.law._checks import as_float_array
from formation_env.law.fields import ObstacleGeometry
from formation_env.world.fast import (
    CAPSULE,
    CIRCLE,
    POLY,
    PartTable,
    part_distances,
    ray_cast,
    ray_circles,
    ray_primitives,
)
from formation_env.world.shapes import ArenaWalls, Element, ObstacleSpec, obstacle_from_dict

__all__ = ["CAT_MOVING", "CAT_ROBOT", "CAT_STATIC", "Resolution", "World"]

# shape-filter categories: obstacle queries never see robots, robot contact queries never see obstacles
CAT_STATIC = 0b001
CAT_MOVING = 0b010
CAT_ROBOT = 0b100
_STATIC_ONLY = pymunk.ShapeFilter(mask=CAT_STATIC)
_OBSTACLES = pymunk.ShapeFilter(mask=CAT_STATIC | CAT_MOVING)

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
    * ``pushed`` (B, N) bool: the robot's group was pushed out by a moving obstacle.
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
    g = np.asarray(groups)
    if g.shape != (n,) or not np.issubdtype(g.dtype, np.integer):
        raise ShapeError(f"groups: expected an integer label per robot, shape ({n},), got {g.shape} {g.dtype}")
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
        backend: default backend of the distance, lidar and contact queries,
            ``"fast"`` (numpy) or ``"pymunk"``.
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
                raise GeometryError(f"obstacle {i}: expected an obstacle spec or a config mapping, got {o!r}")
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

        self.elements: tuple[Element, ...] = tuple(e for i, s in enumerate(specs) for e in s.elements(i))
        movers = [e for e, el in enumerate(self.elements) if el.motion.moving]
        self._movers = np.asarray(movers, dtype=np.intp)
        self._trajectories = [self.elements[e].motion.trajectory(self.elements[e].anchor) for e in movers]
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
                shape = pymunk.Segment(body, tuple(part.vertices[0]), tuple(part.vertices[1]), part.radius)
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
        self._robot_filters = [pymunk.ShapeFilter(group=i + 1, mask=CAT_STATIC | CAT_MOVING | CAT_ROBOT)
                               for i in range(n)]
        part_element: list[int] = []
        mover_of_element = {int(e): k for k, e in enumerate(self._movers)}
        for b in range(self.num_envs):
            space = pymunk.Space()
            shapes: list[pymunk.Shape] = []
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
                    shapes.append(shape)
                    if b == 0:
                        part_element.append(e)
            rbodies, rshapes = [], []
            for i in range(n):
                body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                shape = pymunk.Circle(body, float(self.robot_radius[i]))
                shape.filter = pymunk.ShapeFilter(group=i + 1, categories=CAT_ROBOT, mask=CAT_ROBOT)
                space.add(body, shape)
                rbodies.append(body)
                rshapes.append(shape)
            self._spaces.append(space)
            self._part_shapes.append(shapes)
            self._mover_bodies.append(bodies)
            self._robot_bodies.append(rbodies)
            self._robot_shapes.append(rshapes)
        self._part_element = np.asarray(part_element, dtype=np.intp)
        self._part_mover = np.array([mover_of_element.get(int(e), -1) for e in part_element], dtype=np.intp)
        self._part_obstacle = np.array([self.elements[e].index for e in part_element], dtype=np.intp)
        self.table = self._table_from_pymunk(self._part_shapes[0] if self.num_envs else [])
        self._prims = ray_primitives(self.table)
        # element → its parts, padded with -1 (an element may have several convex parts)
        counts = np.bincount(self._part_element, minlength=self.num_elements)
        self._single_part = bool(np.all(counts == 1))
        self._element_parts = np.full((self.num_elements, max(1, int(counts.max(initial=1)))), -1, dtype=np.intp)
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
        return PartTable.build(kinds, verts, radii, list(self._part_element))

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
        return as_float_array(name, pos, (self.num_envs, self.num_robots, 2))

    def _time(self, name: str, t: object) -> np.ndarray:
        arr = as_float_array(name, t)
        if arr.ndim == 0:
            return np.full(self.num_envs, float(arr))
        if arr.shape != (self.num_envs,):
            raise ShapeError(f"{name}: expected a scalar or shape ({self.num_envs},), got {arr.shape}")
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
        return self.element_displacement(t)[:, self._part_element]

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

    def _place_robots(self, b: int, pos: np.ndarray) -> None:
        space = self._spaces[b]
        for i, body in enumerate(self._robot_bodies[b]):
            body.position = (float(pos[b, i, 0]), float(pos[b, i, 1]))
            space.reindex_shapes_for_body(body)

    # ------------------------------------------------------------------ distance field

    def _element_reduce(self, dist: np.ndarray, normal: np.ndarray, rho: np.ndarray):
        """Union of each element's parts: the part nearest the robot (B, N, P) -> (B, N, E)."""
        if self._single_part:
            return dist, normal, rho
        idx = self._element_parts  # (E, K)
        d = np.where(idx >= 0, dist[..., np.maximum(idx, 0)], np.inf)  # (B, N, E, K)
        k = np.argmin(d, axis=-1)
        pick = np.take_along_axis(np.broadcast_to(idx, d.shape), k[..., None], axis=-1)[..., 0]
        d_e = np.take_along_axis(dist, pick, axis=-1)
        n_e = np.take_along_axis(normal, pick[..., None], axis=-2)
        r_e = np.take_along_axis(rho, pick, axis=-1)
        return d_e, n_e, r_e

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
                for info in space.point_query((float(x[0]), float(x[1])), md if np.isfinite(md) else float("inf"), _OBSTACLES):
                    p = self._shape_part[info.shape]
                    e = int(self._part_element[p])
                    if info.distance >= dist[b, i, e]:
                        continue
                    g = np.array(tuple(info.gradient))
                    r = float(tab.radius[p])
                    shift = 0.0 if disp is None else disp[b, p]
                    core = np.array(tuple(info.point)) - r * g  # nearest point of the unrounded shape
                    if tab.kind[p] == CIRCLE:
                        rr = float(np.linalg.norm(x - (tab.circ_c[np.searchsorted(tab.circ, p)] + shift)))
                    elif info.distance + r < 0:
                        rr = np.inf  # inside a polygon core: the nearest face is flat
                    else:
                        if tab.kind[p] == CAPSULE:
                            q = np.searchsorted(tab.cap, p)
                            corners = np.stack([tab.cap_a[q], tab.cap_b[q]]) + shift
                        else:
                            q = np.searchsorted(tab.poly, p)
                            corners = tab.poly_v[q] + shift
                        gap = np.linalg.norm(corners - core, axis=1)
                        scale = 1.0 + float(np.max(np.abs(corners)))
                        rr = float(np.linalg.norm(x - corners[np.argmin(gap)])) if gap.min() <= 1e-9 * scale else np.inf
                    dist[b, i, e] = info.distance
                    normal[b, i, e] = g
                    rho[b, i, e] = rr
        return dist, normal, rho

    def element_distances(
        self, pos: np.ndarray, t: np.ndarray | float, *, cutoff: np.ndarray | float | None = None, backend: str | None = None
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
            cut = np.full(pos.shape[:2], np.inf) if cutoff is None else np.broadcast_to(np.asarray(cutoff, dtype=np.float64), pos.shape[:2])
            return self._pymunk_distances(pos, t, cut)
        d, n, r = part_distances(self.table, pos, self.part_displacement(t), cutoff)
        return self._element_reduce(d, n, r)

    def geometry(self, pos: np.ndarray, t: np.ndarray | float, influence: float, *, backend: str | None = None) -> ObstacleGeometry:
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
        if not (isinstance(influence, int | float | np.floating) and np.isfinite(influence) and influence > 0):
            raise ShapeError(f"influence: must be a positive length, got {influence!r}")
        cut = float(influence) + self.robot_radius[None, :]
        pos = self._pos("pos", pos)
        dist, normal, rho = self.element_distances(pos, t, cutoff=np.broadcast_to(cut, pos.shape[:2]), backend=backend)
        mask = dist - self.robot_radius[None, :, None] < influence
        k = int(mask.sum(axis=-1).max(initial=0))
        if k == mask.shape[-1]:
            return ObstacleGeometry(np.where(mask, dist, np.inf), normal, rho, mask)
        order = np.argsort(~mask, axis=-1, kind="stable")[..., :k]
        m = np.take_along_axis(mask, order, axis=-1)
        d = np.where(m, np.take_along_axis(dist, order, axis=-1), np.inf)
        nrm = np.take_along_axis(normal, order[..., None], axis=-2)
        r = np.take_along_axis(rho, order, axis=-1)
        return ObstacleGeometry(d, np.where(m[..., None], nrm, 0.0), np.where(m, r, np.inf), m)

    def geometry_fn(self, influence: float, *, backend: str | None = None) -> Callable[[np.ndarray, np.ndarray], ObstacleGeometry]:
        """``(pos, t) -> ObstacleGeometry`` for :func:`formation_env.law.law_step` (``geometry_fn``)."""
        return functools.partial(self.geometry, influence=influence, backend=backend)

    def clearance(self, pos: np.ndarray, t: np.ndarray | float, *, backend: str | None = None) -> np.ndarray:
        """(B, N) smallest clearance (surface distance − robot radius) of each robot; inf without obstacles."""
        dist, _, _ = self.element_distances(pos, t, backend=backend)
        return np.min(dist, axis=-1, initial=np.inf) - self.robot_radius[None, :]

    def check_spawn(self, pos: np.ndarray, t: np.ndarray | float = 0.0) -> None:
        """Raise :class:`GeometryError` if a robot starts inside or overlapping an obstacle, or outside an arena.

        The message names the env row, the robot, the obstacle (index and kind) and the clearance.
        """
        pos = self._pos("pos", pos)
        dist, _, _ = self.element_distances(pos, t)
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
        if not (np.isfinite(max_range) and max_range > 0):
            raise ShapeError(f"max_range: must be a positive length, got {max_range!r}")
        if not (np.isfinite(fov) and 0 < fov <= 2 * np.pi + 1e-12):
            raise ShapeError(f"fov: must lie in (0, 2π], got {fov!r}")
        backend = self._backend(backend or self.backend)
        k = int(num_rays)
        if fov >= 2 * np.pi - 1e-12:
            offsets = 2 * np.pi * np.arange(k) / k
        elif k == 1:
            offsets = np.zeros(1)
        else:
            offsets = -0.5 * fov + fov * np.arange(k) / (k - 1)
        ang = heading[..., None] + offsets
        direction = np.stack([np.cos(ang), np.sin(ang)], axis=-1)  # (B, N, K, 2)
        if backend == "pymunk":
            return self._lidar_pymunk(pos, direction, t, float(max_range), include_robots)
        disp = self.part_displacement(t)
        hit = ray_cast(self.table, self._prims, pos, direction, float(max_range), disp)
        # a ray from inside a shape reads 0 (pymunk's convention); only parts that close matter
        d_in, _, _ = part_distances(self.table, pos, disp, cutoff=0.0)
        inside = np.any(d_in <= 0.0, axis=-1) if self.num_parts else np.zeros(pos.shape[:2], dtype=bool)
        hit = np.where(inside[..., None], 0.0, hit)
        if include_robots and self.num_robots > 1:
            o = pos[:, :, None, None, :]  # ray origin (B, N, 1, 1, 2)
            c = pos[:, None, None, :, :]  # other robot centres (B, 1, 1, N, 2)
            n = self.num_robots
            others = ~np.eye(n, dtype=bool)[:, None, :]  # (N, 1, N)
            s = ray_circles(o, direction[..., None, :], c, self.robot_radius[None, None, None, :], others[None])
            hit = np.minimum(hit, s.min(axis=-1))
        return np.clip(np.where(np.isfinite(hit), hit / max_range, 1.0), 0.0, 1.0)

    def _lidar_pymunk(self, pos: np.ndarray, direction: np.ndarray, t: np.ndarray, max_range: float, include_robots: bool) -> np.ndarray:
        b_, n_, k_ = direction.shape[:3]
        out = np.ones((b_, n_, k_))
        disp = self.part_displacement(t)
        for b in range(b_):
            self._place(b, disp)
            if include_robots:
                self._place_robots(b, pos)
            space = self._spaces[b]
            for i in range(n_):
                flt = self._robot_filters[i] if include_robots else _OBSTACLES
                o = (float(pos[b, i, 0]), float(pos[b, i, 1]))
                for k in range(k_):
                    end = (o[0] + max_range * float(direction[b, i, k, 0]), o[1] + max_range * float(direction[b, i, k, 1]))
                    info = space.segment_query_first(o, end, 0.0, flt)
                    if info is not None:
                        out[b, i, k] = info.alpha
        return out

    def robot_contacts(self, pos: np.ndarray, *, backend: str | None = None) -> np.ndarray:
        """(B, N) int: how many other robots each robot's circle overlaps (pymunk ``shape_query``)."""
        pos = self._pos("pos", pos)
        backend = self._backend(backend or self.backend)
        n = self.num_robots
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

    def _sweep(
        self,
        start: np.ndarray,
        end: np.ndarray,
        disp0: np.ndarray | None,
        disp1: np.ndarray | None,
        radius: np.ndarray,
        active: np.ndarray,
        c_start: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First contact of circles of ``radius`` (B, N) swept from ``start`` to ``end`` (B, N, 2).

        Moving parts are swept in their own frame (relative motion, linear within the step).
        An exact numpy broad phase — distances are 1-Lipschitz, so a path of length L whose
        ends have clearances c_a, c_b never comes closer than (c_a + c_b − L)/2 — leaves
        pymunk only the robots that could touch something. Returns ``alpha`` (B, N) (1 = no
        hit), the hit ``part`` (B, N) (−1) and the end clearances (B, N, P).
        """
        tab = self.table
        rr = self.robot_radius[None, :]
        delta = end - start
        dd = None if disp0 is None else disp1 - disp0
        rel = delta[:, :, None, :] if dd is None else delta[:, :, None, :] - dd[:, None]
        length = np.linalg.norm(rel, axis=-1)
        length = np.broadcast_to(length, (*start.shape[:2], tab.num_parts))
        cut = rr + length.max(axis=-1, initial=0.0) + 3 * self.skin
        if c_start is None:
            c_start = part_distances(tab, start, disp0, cut)[0] - rr[..., None]
        c_end = part_distances(tab, end, disp1, cut)[0] - rr[..., None]
        margin = radius - rr
        cand = active[..., None] & (length > 0) & (0.5 * (c_start + c_end - length) <= margin[..., None] + 1e-12)
        alpha = np.ones(start.shape[:2])
        part = np.full(start.shape[:2], -1, dtype=np.intp)
        if not np.any(cand):
            return alpha, part, c_end
        moving = self._part_mover >= 0
        stat = np.any(cand & ~moving, axis=-1)
        mov = cand & moving
        rows = np.flatnonzero(np.any(stat, axis=1) | np.any(mov, axis=(1, 2)))
        for b in rows:
            space = self._spaces[b]
            shapes = self._part_shapes[b]
            for i in np.flatnonzero(stat[b]):
                a = (float(start[b, i, 0]), float(start[b, i, 1]))
                e = (float(end[b, i, 0]), float(end[b, i, 1]))
                info = space.segment_query_first(a, e, float(radius[b, i]), _STATIC_ONLY)
                if info is not None and info.alpha < alpha[b, i]:
                    alpha[b, i] = info.alpha
                    part[b, i] = self._shape_part[info.shape]
            if np.any(mov[b]):
                self._place(b, disp0)
                for i, p in zip(*np.nonzero(mov[b])):
                    a = (float(start[b, i, 0]), float(start[b, i, 1]))
                    e = (float(end[b, i, 0] - dd[b, p, 0]), float(end[b, i, 1] - dd[b, p, 1]))
                    info = shapes[p].segment_query(a, e, float(radius[b, i]))
                    if info is not None and info.alpha < alpha[b, i]:
                        alpha[b, i] = info.alpha
                        part[b, i] = p
        return alpha, part, c_end

    def resolve(
        self,
        old_pos: np.ndarray,
        new_pos: np.ndarray,
        t_old: np.ndarray | float,
        t_new: np.ndarray | float,
        groups: np.ndarray | Sequence[int],
        project_fn: Callable[[np.ndarray], Any] | None = None,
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
               stopped, or stood, in the obstacle's way) has its whole group translated out —
               first along the obstacle's motion, else along the contact normal or one of 7
               other directions — to ``skin`` from every obstacle, without passing through
               another obstacle, then re-projected. It is reported as a collision (and
               ``pushed``). If no direction frees it, the group stays and is flagged ``crushed``.
        """
        old = self._pos("old_pos", old_pos)
        new = self._pos("new_pos", new_pos)
        t0, t1 = self._time("t_old", t_old), self._time("t_new", t_new)
        gl = _group_labels(groups, self.num_robots)
        b_, n_ = old.shape[:2]
        ng = int(gl.max()) + 1
        skin = self.skin
        rr = self.robot_radius[None, :]
        collided = np.zeros((b_, n_), dtype=bool)
        obstacle = np.full((b_, n_), -1, dtype=np.intp)
        pushed = np.zeros((b_, n_), dtype=bool)
        crushed = np.zeros((b_, n_), dtype=bool)
        if self.num_parts == 0:
            return Resolution(new.copy(), collided, np.ones((b_, n_)), obstacle, pushed, crushed)
        tab = self.table
        disp0, disp1 = self.part_displacement(t0), self.part_displacement(t1)
        delta = new - old
        dd = None if disp0 is None else disp1 - disp0
        rel = delta[:, :, None, :] if dd is None else delta[:, :, None, :] - dd[:, None]
        length = np.linalg.norm(rel, axis=-1)
        cut = rr + length.max(axis=-1, initial=0.0) + 3 * skin
        d0, n0, _ = part_distances(tab, old, disp0, cut)
        c0p = d0 - rr[..., None]
        c0 = c0p.min(axis=-1)
        # rule 1, contact zone: the distance to a convex part is convex along a line, so a
        # robot touching a part and not moving into it can only gain clearance from it
        inward_p = (c0p < _ZONE * skin) & (np.einsum("bnpk,bnpk->bnp", n0, rel) < -1e-9 * length)
        inward = np.any(inward_p, axis=-1)
        margin = np.where(c0 >= _ZONE * skin, skin, c0 - np.maximum(0.5 * np.abs(c0), 1e-12))
        radius = np.maximum(rr + margin, 0.0)
        alpha, part, c_end = self._sweep(old, new, disp0, disp1, radius, ~inward, c0p)
        alpha[inward] = 0.0
        part[inward] = np.argmin(np.where(inward_p, c0p, np.inf), axis=-1)[inward]
        hit = alpha < 1.0
        collided |= hit
        obstacle[hit] = self._part_obstacle[part[hit]]

        # rule 2: groups stop together and are re-projected
        fg = np.ones((b_, ng))
        np.minimum.at(fg, (slice(None), gl), alpha)
        pos = new.copy()
        final_c = c_end
        if np.any(fg < 1.0):
            pos, fg = self._stop_groups(old, new, fg, gl, disp0, disp1, radius, project_fn)
            rows = np.flatnonzero(np.any(fg < 1.0, axis=1))
            final_c = c_end.copy()
            final_c[rows] = part_distances(tab, pos[rows], None if disp1 is None else disp1[rows],
                                           rr + 2 * skin)[0] - rr[..., None]
        fraction = fg[:, gl]

        # rule 3: moving obstacles push what they reach
        over = np.min(final_c, axis=-1) < 0.0
        if np.any(over):
            for b in np.flatnonzero(np.any(over, axis=1)):
                for g in np.unique(gl[over[b]]):
                    members = np.flatnonzero(gl == g)
                    q, ok, hits = self._push_group(b, members, pos[b], final_c[b, members], disp0, disp1, project_fn)
                    if ok:
                        pos[b, members] = q
                        pushed[b, members] = True
                        touched = members[hits >= 0]
                        collided[b, touched] = True
                        obstacle[b, touched] = self._part_obstacle[hits[hits >= 0]]
                    else:
                        crushed[b, members] = True
                        collided[b, members[hits >= 0]] = True
        return Resolution(pos, collided, fraction, obstacle, pushed, crushed)

    def _stop_groups(self, old, new, fg, gl, disp0, disp1, radius, project_fn):
        """Rule 2 of :meth:`resolve`: stopped groups at their fraction, projected and re-checked."""
        rr = self.robot_radius[None, :]
        margin = radius - rr
        check_radius = np.maximum(rr + margin - 0.5 * np.abs(margin), 0.0)
        delta = new - old
        for attempt in range(self.max_bisections + 1):
            f = fg[:, gl]
            stopped = f < 1.0
            pos = np.where(stopped[..., None], old + f[..., None] * delta, new)
            rows = np.flatnonzero(np.any(stopped & (f > 0.0), axis=1))
            if project_fn is None or len(rows) == 0:
                pos = np.where((f == 0.0)[..., None], old, pos)
                return pos, fg
            interp = pos[rows]
            proj = np.asarray(project_fn(interp).pos, dtype=np.float64)
            take = stopped[rows] & (f[rows] > 0.0)
            sub = np.where(take[..., None], proj, interp)
            pos[rows] = sub
            pos = np.where((f == 0.0)[..., None], old, pos)
            moved = np.zeros(stopped.shape, dtype=bool)
            moved[rows] = take & np.any(sub != interp, axis=-1)
            if not np.any(moved):
                return pos, fg
            # a projected path is no longer part of the swept one: sweep it again
            a, _, _ = self._sweep(old, pos, disp0, disp1, check_radius, moved)
            bad = moved & (a < 1.0)
            if not np.any(bad):
                return pos, fg
            bad_g = np.zeros(fg.shape, dtype=bool)
            bad_g[np.nonzero(bad)[0], gl[np.nonzero(bad)[1]]] = True
            fg = np.where(bad_g, 0.5 * fg if attempt < self.max_bisections - 1 else 0.0, fg)
        f = fg[:, gl]
        return np.where((f == 0.0)[..., None], old, pos), fg

    def _exit_distance(self, b: int, p: int, q: np.ndarray, d: np.ndarray, radius: float, disp: np.ndarray | None) -> float:
        """How far point ``q`` must move along unit ``d`` to be ``radius`` from part ``p`` (0 if already)."""
        tab = self.table
        centre = tab.center[p] + (0.0 if disp is None else disp[b, p])
        far_len = float(np.linalg.norm(q - centre)) + float(tab.bound[p]) + radius + 1.0
        far = q + far_len * d
        # cast back from beyond the part: the first hit is where q's ray leaves the grown part
        info = self._part_shapes[b][p].segment_query((float(far[0]), float(far[1])), (float(q[0]), float(q[1])), radius)
        if info is None:
            return 0.0
        return far_len * (1.0 - float(info.alpha))

    def _push_group(self, b, members, row_pos, c_over, disp0, disp1, project_fn):
        """Rule 3 of :meth:`resolve` for group ``members`` of row ``b``: (new member positions, freed?, hit part per member)."""
        tab = self.table
        skin = self.skin
        rr = self.robot_radius[members]
        p0 = row_pos[members]
        d1 = None if disp1 is None else disp1[b : b + 1]
        self._place(b, disp1)
        over = c_over < 0.0
        hits = np.where(np.any(over, axis=1), np.argmin(c_over, axis=1), -1)
        pushers = [set(self._part_element[over[m]].tolist()) for m in range(len(members))]
        m_star, p_star = np.unravel_index(np.argmin(c_over), c_over.shape)
        _, n1, _ = part_distances(tab, p0[None], d1)
        normal = n1[0, m_star, p_star]
        dirs = []
        if disp0 is not None:
            move = disp1[b, p_star] - disp0[b, p_star]
            if np.linalg.norm(move) > 0:
                dirs.append(move / np.linalg.norm(move))
        for k in range(8):
            c, s = np.cos(k * np.pi / 4), np.sin(k * np.pi / 4)
            dirs.append(np.array([c * normal[0] - s * normal[1], s * normal[0] + c * normal[1]]))
        for d in dirs:
            shift = 0.0
            for _ in range(self.max_push_iterations):
                q = p0 + shift * d
                c = part_distances(tab, q[None], d1, rr[None] + 2 * skin)[0][0] - rr[:, None]
                need = np.argwhere(c < 0.5 * skin)
                if len(need) == 0:
                    break
                shift += max(self._exit_distance(b, int(p), q[m], d, float(rr[m]) + skin, disp1) for m, p in need)
            else:
                continue
            q = p0 + shift * d
            if project_fn is not None:
                full = row_pos.copy()
                full[members] = q
                q = np.asarray(project_fn(full[None]).pos, dtype=np.float64)[0, members]
            c_q = part_distances(tab, q[None], d1)[0][0] - rr[:, None]
            if np.any(c_q < 0.0):
                continue
            if self._push_path_blocked(b, p0, q, rr, pushers, d1):
                continue
            return q, True, hits
        return p0, False, hits

    def _push_path_blocked(self, b, p0, q, rr, pushers, d1) -> bool:
        """A pushed member's straight path would cross a part of an obstacle that was not pushing it."""
        tab = self.table
        length = np.linalg.norm(q - p0, axis=-1)
        c_a = part_distances(tab, p0[None], d1)[0][0] - rr[:, None]
        c_b = part_distances(tab, q[None], d1)[0][0] - rr[:, None]
        near = 0.5 * (c_a + c_b - length[:, None]) <= 0.0
        shapes = self._part_shapes[b]
        for m, p in zip(*np.nonzero(near)):
            if int(self._part_element[p]) in pushers[m] or length[m] == 0:
                continue
            radius = float(rr[m]) + 0.5 * max(float(c_a[m, p]), 0.0)
            info = shapes[p].segment_query((float(p0[m, 0]), float(p0[m, 1])), (float(q[m, 0]), float(q[m, 1])), radius)
            if info is not None:
                return True
        return False
