"""Scenario configuration: a strict, typed schema, YAML loading and dotted-path overrides.

A scenario is stored as YAML (``configs/*.yaml``) and loaded into :class:`ScenarioConfig`.
Loading is strict: an unknown key, a wrong type (YAML's ``1e5`` is a *string*: write
``1.0e5``), a NaN, or an out-of-range value raises :class:`~formation_env.errors.ConfigError`
naming the dotted path, the value and what was expected. Cross-field checks (robot indices in
range, per-robot lists of the right length, constraint references) run after the field checks.

    cfg = load_config("corridor", overrides={"law.v_max": 4.0, "control.mode": "shaping"})
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from formation_env.errors import ConfigError

__all__ = [
    "ScenarioConfig",
    "apply_overrides",
    "list_scenarios",
    "load_config",
    "scenario_path",
]

#: every length, coordinate, weight and rate in a scenario lies within ±LIMIT: far beyond any
#: formation, and small enough that squares and sums of them stay finite in float64
LIMIT = 1.0e6
Real = Annotated[float, Field(ge=-LIMIT, le=LIMIT)]
Vec2 = Annotated[list[Real], Field(min_length=2, max_length=2)]
Box4 = Annotated[list[Real], Field(min_length=4, max_length=4)]
#: positive quantities lie in [MIN_POSITIVE, LIMIT]: the law takes reciprocals of masses, radii,
#: lengths, time constants and floors, and 1/1e-150 overflows what it multiplies
MIN_POSITIVE = 1.0e-6
PosFloat = Annotated[float, Field(ge=MIN_POSITIVE, le=LIMIT)]
NonNegFloat = Annotated[float, Field(ge=0, le=LIMIT)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


# ----------------------------------------------------------------------------- robots


class LimitsConfig(_Strict):
    """Vehicle limits (each a scalar or one value per robot)."""

    omega_max: PosFloat | list[PosFloat] = 2.0
    wheel_speed_max: PosFloat | list[PosFloat] = 1.0
    track_width: PosFloat | list[PosFloat] = 0.2
    steer_max: (
        Annotated[float, Field(gt=0, lt=1.5707)] | list[Annotated[float, Field(gt=0, lt=1.5707)]]
    ) = 0.6
    wheelbase: PosFloat | list[PosFloat] = 0.3


class SpawnConfig(_Strict):
    """Where episodes start: the formation slots placed at ``center`` (rotated by ``angle``),
    then a random translation within ±``center_jitter``, per-robot noise within ±``jitter``, and a
    projection onto the holonomic constraints."""

    center: Vec2 = [0.0, 0.0]
    angle: Real = 0.0
    center_jitter: Annotated[list[NonNegFloat], Field(min_length=2, max_length=2)] = [0.0, 0.0]
    jitter: NonNegFloat = 0.0
    heading: Real | list[Real] | Literal["goal", "random"] = "goal"
    heading_jitter: NonNegFloat = 0.0
    positions: list[Vec2] | None = None


VehicleKind = Literal["holonomic", "unicycle", "diff_drive", "car"]


#: the largest team: the local scheme's step is O(N) (law.scheme: local), measured up to this
#: size in docs/benchmarks.md; the global scheme's is O(N³) and stops at GLOBAL_SCHEME_MAX_ROBOTS
MAX_ROBOTS = 10_000
#: the largest team the global scheme takes: one eigenproblem of size 2N per step (at 200
#: robots, n = 400, about 40 ms with LAPACK)
GLOBAL_SCHEME_MAX_ROBOTS = 200
#: teams with more robots than this default to law.scheme: local (docs/law.md, "Local scheme")
LOCAL_SCHEME_FROM = 64


class RobotsConfig(_Strict):
    count: Annotated[int, Field(ge=1, le=MAX_ROBOTS)] = 3
    radius: PosFloat | list[PosFloat] = 0.15
    mass: PosFloat | list[PosFloat] = 1.0
    vehicle: VehicleKind | list[VehicleKind] = "holonomic"
    limits: LimitsConfig = LimitsConfig()
    spawn: SpawnConfig = SpawnConfig()


# ----------------------------------------------------------------------------- formation


class FormationConfig(_Strict):
    """Formation shape (slots around the goal) and the internal field that holds it."""

    shape: Literal["line", "wedge", "ring", "grid", "offsets", "column"] = "line"
    spacing: PosFloat = 0.8
    radius: PosFloat | None = None  # ring radius (default from spacing)
    offsets: list[Vec2] | None = None
    graph: (
        Literal["complete", "chain", "ring", "star", "knn", "none"]
        | list[Annotated[list[int], Field(min_length=2, max_length=2)]]
    ) = "complete"
    knn: Annotated[int, Field(ge=1)] = 4  # neighbours per robot for graph 'knn'
    kind: Literal["displacement", "distance", "none"] = "displacement"
    stiffness: PosFloat = 1.0


# ----------------------------------------------------------------------------- constraints


class _Con(_Strict):
    pass


class CircleCon(_Con):
    type: Literal["circle"]
    robots: list[Annotated[int, Field(ge=0)]] = Field(min_length=1)
    center: Vec2 = [0.0, 0.0]
    radius: PosFloat


class DistanceCon(_Con):
    type: Literal["distance"]
    robots: Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=2, max_length=2)]
    length: PosFloat | Literal["auto"] = "auto"


class RigidCon(_Con):
    type: Literal["rigid"]
    robots: list[Annotated[int, Field(ge=0)]] = Field(min_length=2)
    pairs: Literal["complete", "chain"] = "complete"


class RelativePositionCon(_Con):
    type: Literal["relative_position"]
    robots: Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=2, max_length=2)]
    offset: Vec2 | Literal["auto"] = "auto"


class PinCon(_Con):
    type: Literal["pin"]
    robot: Annotated[int, Field(ge=0)]
    point: Vec2 | Literal["spawn"] = "spawn"


class LineCon(_Con):
    type: Literal["line"]
    robot: Annotated[int, Field(ge=0)]
    point: Vec2 | Literal["spawn"] = "spawn"
    direction: Vec2

    @field_validator("direction")
    @classmethod
    def _nonzero(cls, v: list[float]) -> list[float]:
        if math.hypot(*v) == 0:
            raise ValueError("direction must be non-zero")
        return v


class TowingCon(_Con):
    type: Literal["towing"]
    follower: Annotated[int, Field(ge=0)]
    leader: Annotated[int, Field(ge=0)]
    length: PosFloat | Literal["auto"] = "auto"


class PursuitCon(_Con):
    type: Literal["pursuit"]
    follower: Annotated[int, Field(ge=0)]
    target: Annotated[int, Field(ge=0)]


class EqualSpeedCon(_Con):
    type: Literal["equal_speed"]
    robots: Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=2, max_length=2)]


class ParallelHeadingCon(_Con):
    type: Literal["parallel_heading"]
    robots: Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=2, max_length=2)]


ConstraintConfig = Annotated[
    CircleCon
    | DistanceCon
    | RigidCon
    | RelativePositionCon
    | PinCon
    | LineCon
    | TowingCon
    | PursuitCon
    | EqualSpeedCon
    | ParallelHeadingCon,
    Field(discriminator="type"),
]


# ----------------------------------------------------------------------------- obstacles


class MotionConfig(_Strict):
    """Kinematic motion of an obstacle: a constant velocity, or a waypoint path at a speed."""

    type: Literal["velocity", "waypoints"]
    velocity: Vec2 | None = None
    waypoints: list[Vec2] | None = None
    speed: PosFloat | None = None
    loop: bool = True

    @model_validator(mode="after")
    def _complete(self) -> MotionConfig:
        if self.type == "velocity" and self.velocity is None:
            raise ValueError("a 'velocity' motion needs 'velocity: [vx, vy]'")
        if self.type == "waypoints" and (
            self.waypoints is None or len(self.waypoints) < 2 or self.speed is None
        ):
            raise ValueError("a 'waypoints' motion needs at least 2 'waypoints' and a 'speed'")
        return self


class _Obs(_Strict):
    motion: MotionConfig | None = None


class CircleObs(_Obs):
    type: Literal["circle"]
    center: Vec2
    radius: PosFloat


class BoxObs(_Obs):
    type: Literal["box"]
    center: Vec2
    size: Annotated[list[PosFloat], Field(min_length=2, max_length=2)]
    angle: Real = 0.0


class PolygonObs(_Obs):
    type: Literal["polygon"]
    vertices: list[Vec2] = Field(min_length=3)
    radius: NonNegFloat = 0.0


class SegmentObs(_Obs):
    type: Literal["segment"]
    a: Vec2
    b: Vec2
    thickness: PosFloat = 0.05


class WallsObs(_Obs):
    type: Literal["walls"]
    bounds: Box4
    thickness: PosFloat = 0.1

    @field_validator("bounds")
    @classmethod
    def _ordered(cls, v: list[float]) -> list[float]:
        if not (v[0] < v[2] and v[1] < v[3]):
            raise ValueError(
                "bounds must be [xmin, ymin, xmax, ymax] with xmin < xmax and ymin < ymax"
            )
        return v


ObstacleConfig = Annotated[
    CircleObs | BoxObs | PolygonObs | SegmentObs | WallsObs, Field(discriminator="type")
]


# ----------------------------------------------------------------------------- procedural layouts

Range = Annotated[list[NonNegFloat], Field(min_length=2, max_length=2)]
Count = Annotated[list[Annotated[int, Field(ge=0, le=64)]], Field(min_length=2, max_length=2)]
Fraction = Annotated[list[Annotated[float, Field(ge=0, le=1)]], Field(min_length=2, max_length=2)]
Angle = Annotated[float, Field(ge=0, le=math.pi)]


def _ordered_pair(v: list, what: str) -> list:
    if v[0] > v[1]:
        raise ValueError(f"{what} must be [min, max] with min <= max, got {v}")
    return v


class _Family(_Strict):
    @field_validator("*")
    @classmethod
    def _ranges(cls, v: Any, info: Any) -> Any:
        if isinstance(v, list) and len(v) == 2 and all(isinstance(x, int | float) for x in v):
            return _ordered_pair(v, info.field_name)
        return v


class TrapsConfig(_Family):
    """U-, L- and V-shaped traps across the line from the spawn to the goal, opening toward the
    spawn (see :mod:`formation_env.envs.procedural`)."""

    count: Count = [1, 1]
    kinds: list[Literal["u", "l", "v"]] = Field(default=["u", "l", "v"], min_length=1)
    width: Range = [2.2, 3.4]  # opening width across the trap [m]
    depth: Range = [1.2, 2.0]  # arm length, opening to back wall [m]
    thickness: PosFloat = 0.15
    along: Fraction = [0.35, 0.65]  # back wall's position, fraction of the spawn-goal distance
    across: Annotated[list[Real], Field(min_length=2, max_length=2)] = [-0.5, 0.5]  # [m]
    orientation: Angle = 0.5  # largest turn of the opening away from facing the spawn [rad]


class PillarsConfig(_Family):
    """Circular pillars scattered over the arena between the spawn and the goal."""

    count: Count = [0, 4]
    radius: Range = [0.15, 0.3]
    along: Fraction = [0.15, 0.9]


class WallsConfig(_Family):
    """Walls across the arena, from side to side, each with one gap at a random place."""

    count: Count = [0, 0]
    gap: Range = [1.2, 2.0]  # width of the opening [m]
    thickness: PosFloat = 0.15
    along: Fraction = [0.25, 0.75]
    angle: Angle = 0.3  # largest tilt away from perpendicular to the spawn-goal line [rad]


class LayoutConfig(_Strict):
    """Obstacles drawn per episode (``kind: procedural``) inside a walled arena.

    At every reset a layout seed is drawn from the episode's generator — an odd number for
    ``split: heldout``, an even one for ``split: train`` — and the layout is a pure function
    of it (and of ``seed_offset``). Fixed ``obstacles`` of the scenario are added to every
    layout. Every layout leaves a free path from the spawn to the goal (checked on a grid) and
    no obstacle within ``keepout`` of the spawn area or the goal slots.
    """

    kind: Literal["procedural"]
    arena: Box4  # xmin ymin xmax ymax: inner faces of the arena walls
    arena_thickness: PosFloat = 0.1
    traps: TrapsConfig = TrapsConfig()
    pillars: PillarsConfig = PillarsConfig()
    walls: WallsConfig = WallsConfig()
    density: Annotated[float, Field(ge=0, le=8)] = 1.0  # multiplies every family's count
    keepout: NonNegFloat = 0.3  # free margin around the spawn area and the goal slots [m]
    path_clearance: PosFloat | None = None  # default: the largest robot radius + 0.05 [m]
    check_resolution: Annotated[float, Field(ge=0.02, le=1.0)] = 0.1
    max_attempts: Annotated[int, Field(ge=1, le=1000)] = 30
    seed_offset: Annotated[int, Field(ge=0, le=2**62)] = 0
    split: Literal["heldout", "train"] = "heldout"

    @field_validator("arena")
    @classmethod
    def _arena(cls, v: list[float]) -> list[float]:
        if not (v[0] < v[2] and v[1] < v[3]):
            raise ValueError("arena must be [xmin, ymin, xmax, ymax] with xmin < xmax and ymin < ymax")
        return v


# ----------------------------------------------------------------------------- goal, fields, law


class PathConfig(_Strict):
    type: Literal["waypoints", "circle"]
    waypoints: list[Vec2] | None = None
    speed: PosFloat | None = None
    loop: bool = False
    center: Vec2 | None = None
    radius: PosFloat | None = None
    angular_speed: Real | None = None
    phase: Real = 0.0

    @model_validator(mode="after")
    def _complete(self) -> PathConfig:
        if self.type == "waypoints" and (
            self.waypoints is None or len(self.waypoints) < 2 or self.speed is None
        ):
            raise ValueError("a 'waypoints' path needs at least 2 'waypoints' and a 'speed'")
        if self.type == "circle" and (
            self.center is None or self.radius is None or self.angular_speed is None
        ):
            raise ValueError("a 'circle' path needs 'center', 'radius' and 'angular_speed'")
        return self


class GoalConfig(_Strict):
    """Where the team goes: a point, a random point in a box region per episode, or a moving path."""

    type: Literal["point", "region", "path"] = "point"
    point: Vec2 = [5.0, 0.0]
    region: Box4 | None = (
        None  # xmin ymin xmax ymax
    )
    path: PathConfig | None = None
    target: Literal["slots", "centroid"] = "slots"
    robots: list[Annotated[int, Field(ge=0)]] | Literal["all"] = (
        "all"  # which robots the goal attracts
    )
    stiffness: PosFloat = 1.0
    huber_radius: PosFloat | None = 1.0
    tolerance: PosFloat = 0.25
    formation_angle: Real = 0.0

    @model_validator(mode="after")
    def _complete(self) -> GoalConfig:
        if self.type == "region":
            r = self.region
            if r is None or not (r[0] < r[2] and r[1] < r[3]):
                raise ValueError(
                    "a 'region' goal needs 'region: [xmin, ymin, xmax, ymax]' with min < max"
                )
        if self.type == "path" and self.path is None:
            raise ValueError("a 'path' goal needs a 'path'")
        return self


class RepulsionConfig(_Strict):
    eta: PosFloat = 0.5
    d0: PosFloat = 1.0
    min_clearance: PosFloat = 0.01


class FieldsConfig(_Strict):
    obstacle: RepulsionConfig | None = RepulsionConfig()
    robot_repulsion: RepulsionConfig | None = RepulsionConfig(eta=0.1, d0=0.4)
    uniform: Vec2 | None = None  # force per unit mass


class LawConfig(_Strict):
    dt: Annotated[float, Field(ge=MIN_POSITIVE, le=1.0)] = 0.05
    substeps: Annotated[int, Field(ge=1, le=100)] = 1
    integrator: Literal["euler", "rk4"] = "euler"
    tau: PosFloat = 0.5
    mu_floor: PosFloat = 0.05
    v_max: PosFloat = 1.0
    # step 3 over the whole team, or per constrained group on the diagonal blocks of J (the
    # local scheme, O(N)); unset: "local" for teams above LOCAL_SCHEME_FROM robots, else "global"
    scheme: Literal["global", "local"] = "global"


class ControlConfig(_Strict):
    """Action decoding (all action spaces are Box(-1, 1); the zero action is the pure law)."""

    mode: Literal["lambda", "shaping", "velocity"] = "lambda"
    sigma_max: Annotated[float, Field(ge=1.0, le=LIMIT)] = 2.0
    alpha_max: Annotated[float, Field(gt=0, le=3.1416)] = 1.4
    offset_max: PosFloat = 1.0
    # stiffness multipliers exp(a k), |a| ≤ 1: k ≤ 20 keeps them within e^±20 (≈ 5e8), where every
    # product the law forms with them stays finite (exp overflows from k ≈ 709)
    log_stiffness_max: Annotated[float, Field(ge=MIN_POSITIVE, le=20.0)] = 1.0


class LidarConfig(_Strict):
    rays: Annotated[int, Field(ge=0, le=256)] = 0
    range: PosFloat = 3.0
    fov: Annotated[float, Field(gt=0, le=2 * math.pi)] = 2 * math.pi
    include_robots: bool = False


class ObservationConfig(_Strict):
    neighbours: Annotated[int, Field(ge=0)] | Literal["all"] = "all"
    clip: PosFloat = 1.0e4  # observation (and state) bounds: every entry lies in [-clip, clip]
    lidar: LidarConfig = LidarConfig()
    spectrum: bool = True


class RewardConfig(_Strict):
    progress: NonNegFloat = 1.0
    # distance the progress term measures: straight line, or shortest path around static obstacles
    progress_metric: Literal["euclidean", "geodesic"] = "euclidean"
    geodesic_resolution: Annotated[float, Field(gt=0.005, le=LIMIT)] = 0.05
    formation: NonNegFloat = 0.1
    collision: NonNegFloat = 1.0
    residual: NonNegFloat = 0.0
    energy: NonNegFloat = 0.01
    success: NonNegFloat = 10.0
    shared: bool = True


class EpisodeConfig(_Strict):
    max_cycles: Annotated[int, Field(ge=1)] = 400
    terminate_on_success: bool = True
    terminate_on_collision: bool = False
    # end the episode when a moving obstacle crushes a robot (infos[agent]["crushed"])
    terminate_on_crush: bool = False
    formation_tolerance: PosFloat = 0.3


class RenderConfig(_Strict):
    fps: Annotated[int, Field(ge=1, le=240)] = 20
    bounds: Box4 | None = None
    # when robots leave the view: follow them (pan, zoom out if needed), stay fixed, or
    # cover from the start every point a robot can reach (docs/rendering.md)
    camera: Literal["follow", "fixed", "reach"] = "follow"
    size: Annotated[
        list[Annotated[int, Field(ge=16, le=4096)]], Field(min_length=2, max_length=2)
    ] = [512, 512]


class WorldConfig(_Strict):
    skin: Annotated[float, Field(gt=0, le=0.01)] = 1.0e-5
    # robots are solid: "slide" (stop at contact, free robots slide along the tangent),
    # "stop" (stop at contact), "off" (pass through each other, overlaps only counted)
    robot_contact: Literal["slide", "stop", "off"] = "slide"


class ScenarioConfig(_Strict):
    """A whole scenario. See the README's scenario section for what each field means."""

    name: str = "custom"
    description: str = ""
    robots: RobotsConfig = RobotsConfig()
    formation: FormationConfig = FormationConfig()
    constraints: list[ConstraintConfig] = []
    obstacles: list[ObstacleConfig] = []
    layout: LayoutConfig | None = None  # per-episode obstacles (procedural layouts)
    goal: GoalConfig = GoalConfig()
    fields: FieldsConfig = FieldsConfig()
    law: LawConfig = LawConfig()
    control: ControlConfig = ControlConfig()
    observation: ObservationConfig = ObservationConfig()
    reward: RewardConfig = RewardConfig()
    episode: EpisodeConfig = EpisodeConfig()
    render: RenderConfig = RenderConfig()
    world: WorldConfig = WorldConfig()

    @model_validator(mode="before")
    @classmethod
    def _default_scheme(cls, data: Any) -> Any:
        """An unset ``law.scheme`` is "local" for teams above :data:`LOCAL_SCHEME_FROM` robots."""
        if not isinstance(data, dict):
            return data
        law = data.get("law")
        if law is not None and (not isinstance(law, dict) or "scheme" in law):
            return data
        robots = data.get("robots")
        count = robots.get("count") if isinstance(robots, dict) else None
        if isinstance(count, int) and not isinstance(count, bool) and count > LOCAL_SCHEME_FROM:
            return {**data, "law": {**(law or {}), "scheme": "local"}}
        return data

    @model_validator(mode="after")
    def _cross_checks(self) -> ScenarioConfig:
        n = self.robots.count
        r = self.robots
        if self.law.scheme == "global" and n > GLOBAL_SCHEME_MAX_ROBOTS:
            raise ValueError(
                f"law.scheme: 'global' solves one eigenproblem of size 2N = {2 * n} per step (O(N³)); it "
                f"takes at most {GLOBAL_SCHEME_MAX_ROBOTS} robots, robots.count is {n}: use law.scheme: local"
            )
        for name in ("radius", "mass", "vehicle"):
            v = getattr(r, name)
            if isinstance(v, list) and len(v) != n:
                raise ValueError(f"robots.{name}: expected one value per robot ({n}), got {len(v)}")
        for name in LimitsConfig.model_fields:
            v = getattr(r.limits, name)
            if isinstance(v, list) and len(v) != n:
                raise ValueError(
                    f"robots.limits.{name}: expected one value per robot ({n}), got {len(v)}"
                )
        if isinstance(r.spawn.heading, list) and len(r.spawn.heading) != n:
            raise ValueError(
                f"robots.spawn.heading: expected one value per robot ({n}), got {len(r.spawn.heading)}"
            )
        if r.spawn.positions is not None and len(r.spawn.positions) != n:
            raise ValueError(
                f"robots.spawn.positions: expected {n} positions, got {len(r.spawn.positions)}"
            )
        f = self.formation
        if f.shape == "offsets" and (f.offsets is None or len(f.offsets) != n):
            raise ValueError(
                f"formation.offsets: shape 'offsets' needs exactly {n} offsets, got "
                f"{None if f.offsets is None else len(f.offsets)}"
            )
        if isinstance(f.graph, list):
            for k, (a, b) in enumerate(f.graph):
                if not (0 <= a < n and 0 <= b < n) or a == b:
                    raise ValueError(
                        f"formation.graph.{k}: edge {[a, b]} must join two different robots in [0, {n})"
                    )
        if self.reward.progress_metric == "geodesic":
            if self.goal.type != "point":
                raise ValueError("reward.progress_metric: 'geodesic' needs a fixed goal (goal.type: point)")
            if any(o.motion is not None for o in self.obstacles):
                raise ValueError("reward.progress_metric: 'geodesic' needs static obstacles (one has a motion)")
        if self.layout is not None:
            lay = self.layout
            x0, y0, x1, y1 = lay.arena
            if self.goal.type != "point":
                raise ValueError("layout: procedural layouts need a fixed goal (goal.type: point)")
            if any(o.motion is not None for o in self.obstacles):
                raise ValueError("layout: procedural layouts take static obstacles only (one has a motion)")
            for what, (px, py) in (("robots.spawn.center", r.spawn.center), ("goal.point", self.goal.point)):
                if not (x0 < px < x1 and y0 < py < y1):
                    raise ValueError(f"layout.arena: {what} {[px, py]} lies outside the arena {lay.arena}")
            if math.dist(r.spawn.center, self.goal.point) == 0:
                raise ValueError("layout: the spawn centre and the goal coincide")
        if isinstance(self.goal.robots, list):
            if not self.goal.robots:
                raise ValueError("goal.robots: must list at least one robot (or be 'all')")
            for v in self.goal.robots:
                if v >= n:
                    raise ValueError(f"goal.robots: robot index {v} out of range for {n} robots")
        for k, con in enumerate(self.constraints):
            idx = []
            for attr in ("robots", "robot", "follower", "leader", "target"):
                v = getattr(con, attr, None)
                if v is None:
                    continue
                idx.extend(v if isinstance(v, list) else [v])
            for v in idx:
                if v >= n:
                    raise ValueError(
                        f"constraints.{k} ({con.type}): robot index {v} out of range for {n} robots"
                    )
            if len(set(idx)) != len(idx):
                raise ValueError(
                    f"constraints.{k} ({con.type}): robot indices must differ, got {idx}"
                )
        self._check_apart()  # last: it relies on the index checks above
        return self

    def _check_apart(self) -> None:
        """Slots the law drives robots to, and the nominal spawn, must keep robots apart.

        Two slots closer than their robots' radii add up to (identical offsets, a spacing or
        ring radius too small for the robots) push those robots into each other forever: the
        formation field or the goal pulls them together, contact holds them apart. Slots
        matter when a formation field acts between the robots or a slot goal attracts both.
        """
        n = self.robots.count
        if n < 2:
            return
        import numpy as np

        from formation_env.scenario import _rot, formation_slots  # same layer, imports this one

        f, g, sp = self.formation, self.goal, self.robots.spawn
        slots = formation_slots(self)
        r = np.broadcast_to(np.asarray(self.robots.radius, dtype=np.float64), (n,))
        attracted = np.zeros(n, dtype=bool)
        attracted[list(range(n)) if g.robots == "all" else g.robots] = True
        field = f.kind != "none" and f.graph not in ("none", [])
        if f.shape == "offsets":
            where, what = "formation.offsets", "slots"
        else:
            where = "formation.radius" if f.shape == "ring" and f.radius is not None else "formation.spacing"
            what = f"the {f.shape} formation's slots"

        from formation_env.law.neighbours import close_pairs  # O(N log N): teams of thousands

        def pairs(points: np.ndarray):
            for i, j in close_pairs(points, r):
                yield int(i), int(j), float(np.linalg.norm(points[j] - points[i]))

        for i, j, d in pairs(slots):
            if field or (g.target == "slots" and attracted[i] and attracted[j]):
                raise ValueError(
                    f"{where}: {what} {i} and {j} are {d:.3g} m apart "
                    f"({np.round(slots[i], 4).tolist()} and {np.round(slots[j], 4).tolist()}), less "
                    f"than the robots' radii add up to ({r[i] + r[j]:.3g} m): the law would drive "
                    f"robots {i} and {j} into each other"
                )
        if sp.positions is not None:
            nominal, where = np.asarray(sp.positions, dtype=np.float64), "robots.spawn.positions"
        else:
            nominal = np.asarray(sp.center) + slots @ _rot(sp.angle).T
        for i, j, d in pairs(nominal):
            raise ValueError(
                f"{where}: robots {i} and {j} start {d:.3g} m apart "
                f"({np.round(nominal[i], 4).tolist()} and {np.round(nominal[j], 4).tolist()}), "
                f"closer than their radii add up to ({r[i] + r[j]:.3g} m)"
            )


# ----------------------------------------------------------------------------- loading


def _configs_dir() -> Path:
    return Path(str(resources.files("formation_env._configs")))


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios (``configs/*.yaml``)."""
    return sorted(p.stem for p in _configs_dir().glob("*.yaml"))


def scenario_path(name: str) -> Path:
    """Path of a shipped scenario's YAML file."""
    p = _configs_dir() / f"{name}.yaml"
    if not p.is_file():
        raise ConfigError(
            f"scenario: unknown scenario {name!r}; expected one of {list_scenarios()} or a path to a YAML file"
        )
    return p


def read_yaml_mapping(path: Path, what: str = "scenario") -> dict[str, Any]:
    """The top-level mapping of the YAML file ``path`` (a ``what``: scenario, recipe).

    Raises:
        ConfigError: naming the file when it is a directory, unreadable, not UTF-8 text, not
            valid YAML, empty (no document: an empty file or only comments — write ``{}`` for
            all defaults) or not a mapping at the top level.
    """
    if path.is_dir():
        raise ConfigError(f"{what}: {path} is a directory, not a YAML file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start}); "
            "save the file as UTF-8"
        ) from None
    except OSError as exc:
        raise ConfigError(f"{what}: cannot read {path} ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    if data is None:
        raise ConfigError(
            f"{path}: the file holds no YAML document (empty, or only comments); "
            f"write '{{}}' for a {what} of all defaults"
        )
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def apply_overrides(raw: Mapping[str, Any], overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """Return a copy of ``raw`` with dotted-path ``overrides`` set (``"law.v_max"``, ``"obstacles.0.radius"``)."""
    out = copy.deepcopy(dict(raw))
    if not overrides:
        return out
    if not isinstance(overrides, Mapping):
        raise ConfigError(
            f"overrides: expected a mapping of dotted paths to values, got {type(overrides).__name__}"
        )
    for path, value in overrides.items():
        if not isinstance(path, str) or not path:
            raise ConfigError(
                f"overrides: keys must be dotted paths like 'law.v_max', got {path!r}"
            )
        keys = path.split(".")
        node: Any = out
        for depth, key in enumerate(keys):
            last = depth == len(keys) - 1
            where = ".".join(keys[: depth + 1])
            if isinstance(node, list):
                if not key.isdigit() or int(key) >= len(node):
                    raise ConfigError(
                        f"overrides.{path}: {where} is not an index of a list of {len(node)}"
                    )
                idx = int(key)
                if last:
                    node[idx] = copy.deepcopy(value)
                else:
                    node = node[idx]
            elif isinstance(node, dict):
                if last:
                    node[key] = copy.deepcopy(value)
                else:
                    if key not in node or node[key] is None:
                        node[key] = {}
                    node = node[key]
            else:
                raise ConfigError(
                    f"overrides.{path}: {'.'.join(keys[:depth])} holds a value, not a section"
                )
    return out


def _format_errors(exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "<root>"
        msg = err["msg"]
        if err["type"] == "value_error" and msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        got = err.get("input")
        got_s = repr(got) if not isinstance(got, dict) else "a mapping"
        if len(got_s) > 80:
            got_s = got_s[:77] + "..."
        if err["type"] == "value_error" and not err["loc"]:
            lines.append(msg)
        else:
            lines.append(f"{loc}: {msg} (got {got_s})")
    return "; ".join(lines)


def load_config(
    scenario: str | Path | Mapping[str, Any] | ScenarioConfig = "paper_circle",
    overrides: Mapping[str, Any] | None = None,
) -> ScenarioConfig:
    """Load and validate a scenario: a shipped name, a path to a YAML file, a dict, or a config.

    Raises:
        ConfigError: naming the dotted path, the value and what was expected.
    """
    if isinstance(scenario, ScenarioConfig):
        raw: dict[str, Any] = scenario.model_dump()
    elif isinstance(scenario, Mapping):
        raw = dict(scenario)
    elif isinstance(scenario, str | Path):
        s = str(scenario)
        path = Path(s)
        if s.endswith((".yaml", ".yml")) or path.is_file():
            raw = read_yaml_mapping(path)
        elif path.is_dir() and s not in list_scenarios():  # a shipped name wins over a folder
            raise ConfigError(f"scenario: {path} is a directory, not a YAML file or a scenario name")
        else:
            raw = read_yaml_mapping(scenario_path(s))
            raw.setdefault("name", s)
    else:
        raise ConfigError(
            f"scenario: expected a scenario name, a YAML path or a dict, got {type(scenario).__name__}"
        )
    raw = apply_overrides(raw, overrides)
    try:
        return ScenarioConfig.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(_format_errors(exc)) from None
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:  # defensive: never leak another exception type
        raise ConfigError(f"scenario: invalid configuration ({exc})") from None
