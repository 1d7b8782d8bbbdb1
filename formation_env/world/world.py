"""The pymunk world: obstacle shapes, distance fields, continuous collision, lidar.

This is the only layer that imports pymunk (DESIGN §9). It turns obstacle specs into
one pymunk ``Space`` per batch row and answers, batched over (B, N), the geometric
questions of DESIGN §3 (obstacle distance field for the FIRAS term) and §4 step 9
(swept collisions), plus lidar and robot–robot contacts. The law receives plain numpy
arrays (:class:`formation_env.law.ObstacleGeometry`).

:class:`World` is a façade over modules with one concept each:

* :mod:`~formation_env.world.spaces` — the pymunk ``Space`` of every row, its shapes and bodies;
* :mod:`~formation_env.world.motion` — obstacle poses (the motion model of kinematic shapes);
* :mod:`~formation_env.world.queries` — distance field, clearances, spawn checks;
* :mod:`~formation_env.world.sensing` — lidar and robot contact counts;
* :mod:`~formation_env.world.collision` — swept collision, group stops, pushes (``resolve``).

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
from typing import Any

import numpy as np
import pymunk

from formation_env.errors import GeometryError, ShapeError
from formation_env.law._checks import as_float_array
from formation_env.law.fields import ObstacleGeometry
from formation_env.world import collision, queries, sensing
from formation_env.world.collision import Resolution
from formation_env.world.fast import PartTable
from formation_env.world.motion import ObstacleMotion
from formation_env.world.shapes import ArenaWalls, Element, ObstacleSpec, obstacle_from_dict
from formation_env.world.spaces import (
    CAT_MOVING,
    CAT_ROBOT,
    CAT_STATIC,
    RowSpaces,
    part_layout,
    part_table,
)

__all__ = ["CAT_MOVING", "CAT_ROBOT", "CAT_STATIC", "CONTACT_MODES", "Resolution", "World"]

_BACKENDS = ("fast", "pymunk")
#: what robots do when they meet (``World(robot_contact=...)``, rule 3 of :meth:`World.resolve`)
CONTACT_MODES = ("slide", "stop", "off")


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
        robot_contact: what robots do when they meet (:meth:`resolve`, rule 3): ``"slide"``
            (default: stop at contact, a free robot then slides along the contact tangent),
            ``"stop"`` (stop at contact), or ``"off"`` (robots pass through each other; the
            world only counts overlaps, :meth:`robot_contacts`).
        max_contact_passes: re-projections of groups stopped by robots, before the groups
            still changing stay where they were.
        max_contact_rounds: rounds of contact events per pass before the robots still
            colliding stop where they started.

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
        robot_contact: str = "slide",
        max_contact_passes: int = 8,
        max_contact_rounds: int = 64,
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
        self.robot_contact = self._contact_mode(robot_contact)
        self.max_contact_passes = int(max_contact_passes)
        self.max_contact_rounds = int(max_contact_rounds)

        self.elements: tuple[Element, ...] = tuple(
            e for i, s in enumerate(specs) for e in s.elements(i)
        )
        self._arenas = [(i, s) for i, s in enumerate(specs) if isinstance(s, ArenaWalls)]
        # the pymunk spaces are built on first use (:attr:`_pymunk`): the fast backend never
        # queries them, and a procedural layout's row world is built at every reset of its row
        self._spaces: RowSpaces | None = None
        self._part_element, self._part_mover = part_layout(self.elements)
        self._part_moves = self._part_mover >= 0
        self._part_obstacle = np.array(
            [self.elements[e].index for e in self._part_element], dtype=np.intp
        )
        self.table: PartTable = part_table(
            self.elements, self._part_obstacle, self._arenas, self._part_element
        )
        # element → its parts, padded with -1 (an element may have several convex parts); the
        # parts come element by element, so element e's are a run starting at first[e]
        counts = np.bincount(self._part_element, minlength=self.num_elements)
        self._single_part = bool(np.all(counts == 1))
        self._element_parts = np.full(
            (self.num_elements, max(1, int(counts.max(initial=1)))), -1, dtype=np.intp
        )
        first = np.cumsum(counts) - counts
        ids = np.arange(self._part_element.shape[0], dtype=np.intp)
        self._element_parts[self._part_element, ids - first[self._part_element]] = ids
        self._motion = ObstacleMotion(self.elements, self._element_parts, self.num_parts)
        self._movers = self._motion.movers

    @property
    def _pymunk(self) -> RowSpaces:
        """The rows' pymunk spaces (:class:`~formation_env.world.spaces.RowSpaces`), built at the
        first call; their shapes give :attr:`table` bit for bit (``tests/world/test_world_distance.py``)."""
        if self._spaces is None:
            self._spaces = RowSpaces(self.elements, self.robot_radius, self.num_envs)
        return self._spaces

    @staticmethod
    def _backend(backend: str | None) -> str:
        if backend not in _BACKENDS:
            raise ShapeError(f"backend: expected one of {_BACKENDS}, got {backend!r}")
        return backend

    def _contact_mode(self, mode: str | None) -> str:
        mode = getattr(self, "robot_contact", None) if mode is None else mode
        if mode not in CONTACT_MODES:
            raise ShapeError(f"robot_contact: expected one of {CONTACT_MODES}, got {mode!r}")
        return mode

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
        return list(self._pymunk.part_shapes[b])

    def space(self, b: int, t: float = 0.0) -> pymunk.Space:
        """Row ``b``'s pymunk Space with its moving obstacles placed at time ``t`` (for drawing, debugging)."""
        self._pymunk.place(b, self.part_displacement(np.full(self.num_envs, float(t))))
        return self._pymunk.spaces[b]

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

    # ------------------------------------------------------------------ poses (world.motion)

    def element_displacement(self, t: np.ndarray | float) -> np.ndarray:
        """(B, E, 2) translation of every distance-field element at times ``t`` (B,) [s] (0 if static)."""
        return self._motion.element_displacement(self._time("t", t))

    def element_velocity(self, t: np.ndarray | float) -> np.ndarray:
        """(B, E, 2) velocity [length/s] of every element at times ``t`` (B,) [s]: the analytic
        derivative of :meth:`element_displacement` from the motion model (right-sided at a
        waypoint corner; 0 for static elements)."""
        ev = self._motion.element_velocity(self._time("t", t))
        return np.zeros((self.num_envs, self.num_elements, 2)) if ev is None else ev

    @property
    def moving(self) -> bool:
        """True when some obstacle moves (its queries then depend on the time)."""
        return bool(self._motion.moving)

    def part_displacement(self, t: np.ndarray | float) -> np.ndarray | None:
        """(B, P, 2) translation of every convex part at ``t``, or ``None`` when nothing moves."""
        if not self._motion.moving:
            return None
        return self._motion.part_displacement(self._time("t", t))

    # ------------------------------------------------------------------ distance field (world.queries)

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
        return queries.element_distances(self, pos, t, cutoff=cutoff, backend=backend)

    def geometry(
        self,
        pos: np.ndarray,
        t: np.ndarray | float,
        influence: float,
        *,
        backend: str | None = None,
        check: bool = True,
    ) -> ObstacleGeometry:
        """Every obstacle element whose clearance is below ``influence``, per robot (DESIGN §3).

        Args:
            pos: (B, N, 2) robot centres [length]; t: (B,) or scalar time [s].
            influence: the FIRAS influence distance d0 [length]: an element is listed when
                its clearance (surface distance − robot radius) is below it.
            backend: ``"fast"`` or ``"pymunk"`` (default: the world's).
            check: ``False`` skips validating ``pos``, ``t`` and ``influence``, for callers whose
                arrays are well formed by construction (the env core: float64 (B, N, 2) and
                (B,), finite); bad input then fails deep inside numpy.

        Returns:
            :class:`ObstacleGeometry` with K = the largest number of listed elements of any
            robot: ``distance`` (B, N, K) centre-to-surface distance (negative inside),
            ``normal`` (B, N, K, 2) its unit gradient, ``rho`` (B, N, K) the distance to the
            centre of curvature of the nearest boundary point (inf on flat faces), ``mask``.
            One entry per element (a concave polygon reports its nearest convex part), so a
            corridor between two walls gives two entries and its FIRAS terms add.
            ``velocity`` (B, N, K, 2) [length/s]: the velocity of each entry's element at
            ``t`` (:meth:`element_velocity`: analytic from the motion model, 0 for static
            elements and on padding), or ``None`` when no obstacle of the world moves.
        """
        return queries.geometry(self, pos, t, influence, backend=backend, check=check)

    def geometry_fn(
        self, influence: float, *, backend: str | None = None, check: bool = True
    ) -> Callable[[np.ndarray, np.ndarray], ObstacleGeometry]:
        """``(pos, t) -> ObstacleGeometry`` for :func:`formation_env.law.law_step` (``geometry_fn``)."""
        return functools.partial(self.geometry, influence=influence, backend=backend, check=check)

    def clearance(
        self, pos: np.ndarray, t: np.ndarray | float, *, backend: str | None = None, check: bool = True
    ) -> np.ndarray:
        """(B, N) smallest clearance (surface distance − robot radius) of each robot; inf without
        obstacles. ``check=False``: as :meth:`geometry`'s."""
        return queries.clearance(self, pos, t, backend=backend, check=check)

    def check_spawn(self, pos: np.ndarray, t: np.ndarray | float = 0.0) -> None:
        """Raise :class:`GeometryError` if a robot starts inside or overlapping an obstacle, or outside an arena.

        The message names the env row, the robot, the obstacle (index and kind) and the clearance.
        """
        queries.check_spawn(self, pos, t)

    # ------------------------------------------------------------------ lidar, contacts (world.sensing)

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
        return sensing.lidar(
            self, pos, heading, t, num_rays, max_range, fov, include_robots, backend=backend
        )

    def robot_contacts(self, pos: np.ndarray, *, backend: str | None = None) -> np.ndarray:
        """(B, N) int: how many other robots each robot's circle overlaps.

        ``pymunk`` backend: ``Space.shape_query``; ``fast``: the same circle-overlap test in numpy
        (checked equal to pymunk's in ``tests/world/test_world_lidar.py``).
        """
        return sensing.robot_contacts(self, pos, backend=backend)

    # ------------------------------------------------------------------ continuous collision (world.collision)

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
        free: np.ndarray | Sequence[bool] | None = None,
        robot_contact: str | None = None,
        check: bool = True,
        clearance: bool = False,
    ) -> Resolution:
        """Continuous collision of one step (DESIGN §4 step 9): no robot ends inside an obstacle
        or inside another robot, at any speed.

        Args:
            old_pos: (B, N, 2) positions at ``t_old`` (outside every obstacle, robots apart).
            new_pos: (B, N, 2) positions the law wants at ``t_new``.
            t_old, t_new: (B,) or scalar times [s] of the two poses of moving obstacles.
            groups: (N,) integer labels; robots with one label (joined by constraints, see
                :func:`formation_env.law.constraint_groups`) stop together.
            project_fn: ``pos (B', N, 2) -> object with .pos (B', N, 2)``, the projection onto
                the holonomic constraints (``FormationModel.project``); ``None`` if there are none.
            backend: narrow phase of the sweeps: ``"fast"`` (analytic, compiled kernels) or
                ``"pymunk"`` (``Space.segment_query_first`` / ``Shape.segment_query``).
            free: (N,) bool, the robots that may slide along a contact (in no constraint,
                holonomic vehicles); default: the robots alone in their group when
                ``project_fn`` is ``None``, else none.
            robot_contact: ``"slide"``, ``"stop"`` or ``"off"`` (default: the world's).
            check: ``False`` skips validating the poses and times (as :meth:`geometry`'s).
            clearance: ask for :meth:`clearance` of the result at ``t_new`` on the way: the
                result's ``clearance`` holds it where the step computed it at no extra launch
                (a small batch, compiled kernels, nobody stopped or met), else ``None``.

        Rules:
            1. Each robot's circle, grown by ``skin``, is swept from its old to its new centre
               against every obstacle (moving ones in relative motion); a robot that would hit
               stops at the contact fraction. A robot already within ``skin`` of a part and
               moving into it stops at once (fraction 0); one moving away sweeps with a gap
               of half its current clearance, so clearances never creep to zero.
            2. A group stops at the smallest fraction of its members; a stopped group is
               projected with ``project_fn`` and its straight paths re-swept; if that would
               touch an obstacle the fraction is halved (``max_bisections`` times, then 0).
            3. Robots are solid (:mod:`formation_env.world.contacts`): every pair's relative
               motion along the robots' paths is swept (closed-form time of impact, behind a
               sort-and-sweep broad phase); a robot moving into another stops at contact
               (``skin`` apart) with its whole group, or with ``"slide"``, if it is free,
               slides along the contact tangent (once per step, swept against the
               obstacles). Groups stopped this way are re-projected as in rule 2 and the
               contacts re-checked on the new paths.
            4. Moving obstacles: a robot that a moving obstacle overlaps at ``t_new`` (it
               stopped, or stood, in the obstacle's way) has its whole group translated out
               to ``skin`` from every obstacle, then re-projected: along the obstacle's
               motion if that frees it without crossing another obstacle or robot, else
               along the contact normal, else along the motion turned by ±45°, ±90°; robots
               in the way are pushed along (bulldozed). It is reported as a collision (and
               ``pushed``). A push moves a group at most twice as far as the obstacle moved
               (plus its depth), never against the motion; where none works the robot is
               ``crushed`` and leaves the obstacle by the shortest way out that is clear of
               every obstacle and robot, its constraints notwithstanding.

        Returns:
            A :class:`Resolution`.
        """
        return collision.resolve(
            self, old_pos, new_pos, t_old, t_new, groups, project_fn,
            backend=backend, free=free, robot_contact=robot_contact, check=check, clearance=clearance,
        )  # fmt: skip

    def _sweep(self, *args: Any, **kwargs: Any) -> tuple[np.ndarray, np.ndarray]:
        """:func:`formation_env.world.collision.sweep` on this world."""
        return collision.sweep(self, *args, **kwargs)

    def _resolve_start(self, *args: Any, **kwargs: Any) -> tuple:
        """:func:`formation_env.world.collision.resolve_start` on this world (rule 1 of resolve)."""
        return collision.resolve_start(self, *args, **kwargs)
