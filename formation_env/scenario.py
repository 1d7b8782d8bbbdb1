"""From a validated :class:`~formation_env.config.ScenarioConfig` to the law's objects.

:class:`Scenario` holds everything fixed about a scenario — formation slots, graph, the
:class:`~formation_env.law.FormationModel` (masses, constraints, vehicles, parameters),
obstacle specs — and builds, per step, the field terms that depend on per-env data
(goal points, shaping actions). It imports the law and the world's plain obstacle specs;
it does not touch pymunk itself.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from formation_env.config import (
    CircleCon,
    DistanceCon,
    EqualSpeedCon,
    LineCon,
    ParallelHeadingCon,
    PinCon,
    PursuitCon,
    RelativePositionCon,
    RigidCon,
    ScenarioConfig,
    TowingCon,
)
from formation_env.errors import ConfigError, FormationError
from formation_env.law import (
    KIND_NAMES,
    CentroidGoal,
    CircleConstraint,
    CirclePath,
    CollinearConstraint,
    DisplacementFormation,
    DistanceConstraint,
    DistanceFormation,
    EqualSpeedConstraint,
    FieldTerm,
    FormationModel,
    GoalAttraction,
    HolonomicConstraint,
    LawParams,
    LineConstraint,
    ObstacleRepulsion,
    ParallelHeadingConstraint,
    PinConstraint,
    PolylinePath,
    PursuitConstraint,
    RelativePositionConstraint,
    RigidConstraint,
    RobotRepulsion,
    StaticTarget,
    TowingConstraint,
    Trajectory,
    UniformField,
    VehicleSpec,
    VelocityConstraint,
)

__all__ = ["Scenario", "formation_edges", "formation_slots"]


def _rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def formation_slots(cfg: ScenarioConfig) -> np.ndarray:
    """Slot offsets (N, 2) relative to the goal point, formation facing +x (then ``goal.formation_angle``)."""
    n = cfg.robots.count
    f = cfg.formation
    s = f.spacing
    if f.shape == "offsets":
        assert f.offsets is not None
        slots = np.asarray(f.offsets, dtype=np.float64)
        return slots @ _rot(cfg.goal.formation_angle).T
    if f.shape == "line":  # abreast, perpendicular to the direction of travel
        slots = np.stack([np.zeros(n), (np.arange(n) - (n - 1) / 2) * s], -1)
    elif f.shape == "column":
        slots = np.stack([-np.arange(n) * s, np.zeros(n)], -1)
    elif f.shape == "wedge":
        k = np.arange(n)
        row = (k + 1) // 2
        side = np.where(k % 2 == 1, 1.0, -1.0)
        slots = np.stack([-row * s, side * row * s], -1)
    elif f.shape == "ring":
        r = (
            f.radius
            if f.radius is not None
            else (s / (2 * math.sin(math.pi / n)) if n > 1 else 0.0)
        )
        ang = 2 * math.pi * np.arange(n) / n
        slots = r * np.stack([np.cos(ang), np.sin(ang)], -1)
    else:  # grid
        cols = math.ceil(math.sqrt(n))
        k = np.arange(n)
        slots = np.stack([-(k // cols) * s, (k % cols - (cols - 1) / 2) * s], -1).astype(float)
    slots = slots - slots.mean(axis=0)
    return slots @ _rot(cfg.goal.formation_angle).T


def formation_edges(cfg: ScenarioConfig, slots: np.ndarray) -> np.ndarray:
    """Edges (E, 2) of the formation graph."""
    n = cfg.robots.count
    g = cfg.formation.graph
    if isinstance(g, list):
        e = {tuple(sorted(p)) for p in g}
    elif g == "none" or n < 2:
        e = set()
    elif g == "complete":
        e = {(i, j) for i in range(n) for j in range(i + 1, n)}
    elif g == "chain":
        e = {(i, i + 1) for i in range(n - 1)}
    elif g == "ring":
        e = {(i, i + 1) for i in range(n - 1)} | ({(0, n - 1)} if n > 2 else set())
    elif g == "star":
        e = {(0, i) for i in range(1, n)}
    else:  # knn: each slot's k nearest slots (ties by index), fixed by the config's slots
        from formation_env.law.neighbours import nearest

        k = min(cfg.formation.knn, n - 1)
        nb = nearest(slots[None], k)[0]
        pairs = np.stack([np.repeat(np.arange(n), k), nb.reshape(-1)], 1)
        return np.unique(np.sort(pairs, axis=1), axis=0).astype(np.intp).reshape(-1, 2)
    return np.array(sorted(e), dtype=np.intp).reshape(-1, 2)


def _collinear(points: np.ndarray, tol: float = 1e-9) -> bool:
    centred = points - points.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    return bool(sv[-1] <= tol * max(sv[0], 1.0))


def _per_robot(value: Any, n: int) -> list[Any]:
    return list(value) if isinstance(value, list) else [value] * n


@dataclass(frozen=True)
class Scenario:
    """The static part of a scenario, built once from its config."""

    config: ScenarioConfig
    slots: np.ndarray  # (N, 2)
    edges: np.ndarray  # (E, 2)
    radius: np.ndarray  # (N,)
    model: FormationModel  # fields are built per step by :meth:`fields`
    goal_robots: np.ndarray  # (N,) weights of the goal attraction
    trajectory: Trajectory | None  # moving goal, or None for point / region goals
    nominal_spawn: np.ndarray  # (N, 2) spawn positions before any randomisation
    _static_fields: tuple[FieldTerm, ...] = field(default=(), repr=False)

    # ------------------------------------------------------------------ construction
    @staticmethod
    def from_config(cfg: ScenarioConfig) -> Scenario:
        try:
            return Scenario._build(cfg)
        except ConfigError:
            raise
        except FormationError as exc:
            raise ConfigError(f"scenario {cfg.name!r}: {exc}") from None

    @staticmethod
    def _build(cfg: ScenarioConfig) -> Scenario:
        n = cfg.robots.count
        r = cfg.robots
        slots = formation_slots(cfg)
        edges = formation_edges(cfg, slots)
        radius = np.array(_per_robot(r.radius, n), dtype=np.float64)
        mass = np.array(_per_robot(r.mass, n), dtype=np.float64)
        kinds = np.array([KIND_NAMES[k] for k in _per_robot(r.vehicle, n)], dtype=np.int64)
        lim = r.limits
        vehicles = VehicleSpec(
            kinds,
            np.full(n, cfg.law.v_max),
            np.array(_per_robot(lim.omega_max, n), float),
            np.array(_per_robot(lim.wheel_speed_max, n), float),
            np.array(_per_robot(lim.track_width, n), float),
            np.array(_per_robot(lim.steer_max, n), float),
            np.array(_per_robot(lim.wheelbase, n), float),
        )
        if r.spawn.positions is not None:
            nominal = np.asarray(r.spawn.positions, dtype=np.float64)
        else:
            nominal = np.asarray(r.spawn.center) + slots @ _rot(r.spawn.angle).T
        hol, vel = Scenario._constraints(cfg, slots, nominal)
        law = cfg.law
        if law.integrator == "rk4" and np.any(kinds != KIND_NAMES["holonomic"]):
            bad = [f"robot {i} ({_per_robot(r.vehicle, n)[i]})" for i in np.flatnonzero(kinds != KIND_NAMES["holonomic"])]
            raise ConfigError(
                f"law.integrator: 'rk4' cannot integrate non-holonomic vehicles ({', '.join(bad)} in "
                "robots.vehicle): the average of four stage velocities along four headings is along none "
                "of them; use 'euler' with law.substeps"
            )
        params = LawParams(
            dt=law.dt,
            substeps=law.substeps,
            integrator=law.integrator,
            tau=law.tau,
            mu_floor=law.mu_floor,
            scheme=law.scheme,
        )
        model = FormationModel(mass, (), tuple(hol), tuple(vel), vehicles, params)
        goal_w = np.ones(n)
        if isinstance(cfg.goal.robots, list):
            goal_w = np.zeros(n)
            goal_w[cfg.goal.robots] = 1.0
        traj: Trajectory | None = None
        if cfg.goal.type == "path":
            p = cfg.goal.path
            assert p is not None
            if p.type == "waypoints":
                traj = PolylinePath(np.asarray(p.waypoints, float), float(p.speed), loop=p.loop)
            else:
                traj = CirclePath(
                    np.asarray(p.center, float), float(p.radius), float(p.angular_speed), p.phase
                )
        static: list[FieldTerm] = []
        fc = cfg.fields
        if fc.obstacle is not None and (cfg.obstacles or cfg.layout is not None):
            static.append(
                ObstacleRepulsion(
                    fc.obstacle.eta, fc.obstacle.d0, radius, fc.obstacle.min_clearance
                )
            )
        if fc.robot_repulsion is not None and n > 1:
            rr = fc.robot_repulsion
            static.append(RobotRepulsion(radius, rr.eta, rr.d0, min_clearance=rr.min_clearance))
        if fc.uniform is not None:
            static.append(UniformField(np.asarray(fc.uniform, float), mass))
        # a first projection of the nominal spawn: inconsistent constraints fail here, at load time
        model.feasible_start(nominal[None])
        return Scenario(cfg, slots, edges, radius, model, goal_w, traj, nominal, tuple(static))

    @staticmethod
    def _constraints(
        cfg: ScenarioConfig, slots: np.ndarray, nominal: np.ndarray
    ) -> tuple[list[HolonomicConstraint], list[VelocityConstraint]]:
        hol: list[HolonomicConstraint] = []
        vel: list[VelocityConstraint] = []

        def length(i: int, j: int, given: float | str, where: str) -> float:
            if given != "auto":
                return float(given)
            d = float(np.linalg.norm(slots[j] - slots[i]))
            if d <= 1e-9:
                raise ConfigError(
                    f"{where}: 'auto' length between robots {i} and {j} is zero (their slots coincide)"
                )
            return d

        for k, c in enumerate(cfg.constraints):
            where = f"constraints.{k} ({c.type})"
            if isinstance(c, CircleCon):
                hol.extend(
                    CircleConstraint(i, np.asarray(c.center, float), c.radius) for i in c.robots
                )
            elif isinstance(c, DistanceCon):
                i, j = c.robots
                hol.append(DistanceConstraint(i, j, length(i, j, c.length, where)))
            elif isinstance(c, RigidCon):
                rob = c.robots
                if len(rob) >= 3 and _collinear(slots[rob]):
                    # a rigid set of distances between collinear points is infinitesimally flexible;
                    # a straight rigid line is its bars plus one collinearity row per inner robot
                    order = sorted(
                        rob, key=lambda i: float(slots[i] @ (slots[rob[-1]] - slots[rob[0]]))
                    )
                    for a_, b_ in itertools.pairwise(order):
                        hol.append(DistanceConstraint(a_, b_, length(a_, b_, "auto", where)))
                    hol.extend(CollinearConstraint(order[0], m_, order[-1]) for m_ in order[1:-1])
                    continue
                pairs = (
                    [(rob[a], rob[b]) for a in range(len(rob)) for b in range(a + 1, len(rob))]
                    if c.pairs == "complete"
                    else [(rob[a], rob[a + 1]) for a in range(len(rob) - 1)]
                )
                lengths = [length(i, j, "auto", where) for i, j in pairs]
                hol.append(RigidConstraint(np.array(pairs, dtype=np.intp), np.array(lengths)))
            elif isinstance(c, RelativePositionCon):
                i, j = c.robots
                off = slots[j] - slots[i] if c.offset == "auto" else np.asarray(c.offset, float)
                hol.append(RelativePositionConstraint(i, j, off))
            elif isinstance(c, PinCon):
                pt = nominal[c.robot] if c.point == "spawn" else np.asarray(c.point, float)
                hol.append(PinConstraint(c.robot, pt))
            elif isinstance(c, LineCon):
                pt = nominal[c.robot] if c.point == "spawn" else np.asarray(c.point, float)
                hol.append(LineConstraint(c.robot, pt, np.asarray(c.direction, float)))
            elif isinstance(c, TowingCon):
                if c.follower == c.leader:
                    raise ConfigError(f"{where}: follower and leader must differ")
                hol.append(
                    DistanceConstraint(
                        c.leader, c.follower, length(c.leader, c.follower, c.length, where)
                    )
                )
                vel.append(TowingConstraint(c.follower, c.leader))
            elif isinstance(c, PursuitCon):
                vel.append(PursuitConstraint(c.follower, c.target))
            elif isinstance(c, EqualSpeedCon):
                vel.append(EqualSpeedConstraint(*c.robots))
            elif isinstance(c, ParallelHeadingCon):
                vel.append(ParallelHeadingConstraint(*c.robots))
        return hol, vel

    # ------------------------------------------------------------------ per step
    @property
    def num_robots(self) -> int:
        return int(self.slots.shape[0])

    @property
    def has_formation_field(self) -> bool:
        return self.config.formation.kind != "none" and len(self.edges) > 0

    def goal_position(self, goal_point: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(B, 2) goal at time t: the moving path, or the per-env point."""
        return self.trajectory.position(t) if self.trajectory is not None else goal_point

    def fields(
        self,
        goal_point: np.ndarray,
        slot_shift: np.ndarray | None = None,
        stiffness_mult: np.ndarray | None = None,
    ) -> tuple[FieldTerm, ...]:
        """Field terms for one step.

        Args:
            goal_point: (B, 2) per-env goal (ignored for path goals).
            slot_shift: (B, N, 2) shaping offsets added to the slots, or None.
            stiffness_mult: (B, N) shaping multipliers of each robot's formation edges, or None.
        """
        cfg = self.config
        g = cfg.goal
        target = self.trajectory if self.trajectory is not None else StaticTarget(goal_point)
        slots = self.slots if slot_shift is None else self.slots[None] + slot_shift
        terms: list[FieldTerm] = []
        if g.target == "centroid":
            terms.append(CentroidGoal(g.stiffness, target, self.model.mass, g.huber_radius))
        else:
            terms.append(
                GoalAttraction(g.stiffness, target, slots, self.goal_robots, g.huber_radius)
            )
        if self.has_formation_field:
            i, j = self.edges[:, 0], self.edges[:, 1]
            w = cfg.formation.stiffness
            weights: Any = w
            if stiffness_mult is not None:
                weights = w * np.sqrt(stiffness_mult[:, i] * stiffness_mult[:, j])
            diff = slots[..., j, :] - slots[..., i, :]
            n = self.num_robots
            if cfg.formation.kind == "displacement":
                terms.append(DisplacementFormation(n, self.edges, diff, weights))
            else:
                dist = np.maximum(np.linalg.norm(diff, axis=-1), 1e-3)
                terms.append(DistanceFormation(n, self.edges, dist, weights))
        terms.extend(self._static_fields)
        return tuple(terms)


def obstacle_specs(cfg: ScenarioConfig) -> tuple[Any, ...]:
    """The world's obstacle specs for the config's ``obstacles`` list (errors name the index)."""
    from formation_env.config import BoxObs, CircleObs, PolygonObs, SegmentObs, WallsObs
    from formation_env.errors import GeometryError
    from formation_env.world import (
        ArenaWalls,
        BoxObstacle,
        CircleObstacle,
        ConstantVelocity,
        PolygonObstacle,
        SegmentObstacle,
        Static,
        WaypointPath,
    )

    out = []
    for k, o in enumerate(cfg.obstacles):
        try:
            motion: Any = Static()
            if o.motion is not None:
                m = o.motion
                if m.type == "velocity":
                    motion = ConstantVelocity(np.asarray(m.velocity, float))
                else:
                    motion = WaypointPath(
                        np.asarray(m.waypoints, float), float(m.speed), loop=m.loop
                    )
            if isinstance(o, CircleObs):
                spec: Any = CircleObstacle(np.asarray(o.center, float), o.radius, motion=motion)
            elif isinstance(o, BoxObs):
                spec = BoxObstacle(
                    np.asarray(o.center, float), np.asarray(o.size, float), o.angle, motion=motion
                )
            elif isinstance(o, PolygonObs):
                spec = PolygonObstacle(np.asarray(o.vertices, float), o.radius, motion=motion)
            elif isinstance(o, SegmentObs):
                spec = SegmentObstacle(
                    np.asarray(o.a, float), np.asarray(o.b, float), o.thickness, motion=motion
                )
            elif isinstance(o, WallsObs):
                if o.motion is not None:
                    raise GeometryError("arena walls cannot move")
                spec = ArenaWalls(np.asarray(o.bounds, float), o.thickness)
            else:  # pragma: no cover - the schema admits no other type
                raise ConfigError(f"obstacles.{k}: unknown obstacle type {o.type!r}")
        except FormationError as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError(f"obstacles.{k} ({o.type}): {exc}") from None
        out.append(spec)
    return tuple(out)
