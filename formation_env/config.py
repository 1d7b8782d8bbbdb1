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
PosFloat = Annotated[float, Field(gt=0, le=LIMIT)]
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


class RobotsConfig(_Strict):
    count: Annotated[int, Field(ge=1, le=200)] = 3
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
    dt: Annotated[float, Field(gt=0, le=1.0)] = 0.05
    substeps: Annotated[int, Field(ge=1, le=100)] = 1
    integrator: Literal["euler", "rk4"] = "euler"
    tau: PosFloat = 0.5
    mu_floor: PosFloat = 0.05
    v_max: PosFloat = 1.0


class ControlConfig(_Strict):
    """Action decoding (all action spaces are Box(-1, 1); the zero action is the pure law)."""

    mode: Literal["lambda", "shaping", "velocity"] = "lambda"
    sigma_max: Annotated[float, Field(ge=1.0, le=LIMIT)] = 2.0
    alpha_max: Annotated[float, Field(gt=0, le=3.1416)] = 1.4
    offset_max: PosFloat = 1.0
    log_stiffness_max: PosFloat = 1.0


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
    goal: GoalConfig = GoalConfig()
    fields: FieldsConfig = FieldsConfig()
    law: LawConfig = LawConfig()
    control: ControlConfig = ControlConfig()
    observation: ObservationConfig = ObservationConfig()
    reward: RewardConfig = RewardConfig()
    episode: EpisodeConfig = EpisodeConfig()
    render: RenderConfig = RenderConfig()
    world: WorldConfig = WorldConfig()

    @model_validator(mode="after")
    def _cross_checks(self) -> ScenarioConfig:
        n = self.robots.count
        r = self.robots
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
        return self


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


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    except OSError as exc:
        raise ConfigError(f"scenario: cannot read {path} ({exc.strerror})") from None
    if data is None:
        data = {}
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
            raw = _read_yaml(path)
        else:
            raw = _read_yaml(scenario_path(s))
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
