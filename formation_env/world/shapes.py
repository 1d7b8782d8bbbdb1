"""Obstacle specifications: plain frozen data, validated on construction.

An obstacle is a shape (circle, box, polygon, segment, arena walls) and a motion
(static, constant velocity, waypoint path). Units are length units (metres) and
seconds. A moving obstacle only translates: its pose at time ``t`` is its spec pose
shifted by ``motion.displacement(t, anchor)``, a pure function of ``t`` (rows of a
batch have their own ``t``), so nothing is advanced by stepping.

Specs know nothing of pymunk or of batches; :class:`formation_env.world.World`
turns them into pymunk shapes. :func:`obstacle_from_dict` builds them from config
dicts and names the obstacle by index in every error.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from formation_env.errors import GeometryError
from formation_env.law.fields import PolylinePath
from formation_env.world._polygon import convex_decomposition, polygon_problem, signed_area

__all__ = [
    "MOTION_KINDS",
    "OBSTACLE_KINDS",
    "ArenaWalls",
    "BoxObstacle",
    "CircleObstacle",
    "ConstantVelocity",
    "Motion",
    "ObstacleSpec",
    "PolygonObstacle",
    "SegmentObstacle",
    "Static",
    "WaypointPath",
    "motion_from_dict",
    "obstacle_from_dict",
]


def _vec(owner: str, name: str, value: object, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a read-only float64 array of ``shape`` (None = any), else GeometryError."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise GeometryError(f"{owner}: {name} must be numeric, got {value!r}") from None
    if arr.shape != shape and (  # (the exact shape first: specs are built per layout at each reset)
        arr.ndim != len(shape) or any(w is not None and g != w for g, w in zip(arr.shape, shape))
    ):
        want = "(" + ", ".join("*" if w is None else str(w) for w in shape) + ")"
        raise GeometryError(f"{owner}: {name} must have shape {want}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise GeometryError(f"{owner}: {name} holds NaN or infinite values: {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def _scalar(
    owner: str, name: str, value: object, *, minimum: float | None = None, strict: bool = False
) -> float:
    """``value`` as a finite float, optionally ``>= minimum`` (``> minimum`` if ``strict``)."""
    if isinstance(value, bool):
        raise GeometryError(f"{owner}: {name} must be a number, got {value!r}")
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise GeometryError(f"{owner}: {name} must be a number, got {value!r}") from None
    if not np.isfinite(x):
        raise GeometryError(f"{owner}: {name} must be finite, got {x}")
    if minimum is not None and (x < minimum or (strict and x == minimum)):
        rel = "positive" if strict and minimum == 0 else f"{'>' if strict else '>='} {minimum}"
        if not strict and minimum == 0:
            rel = "non-negative"
        raise GeometryError(f"{owner}: {name} must be {rel}, got {x}")
    return x


# ----------------------------------------------------------------------------- motion


class Motion:
    """How an obstacle translates in time. Subclasses are frozen dataclasses."""

    kind: ClassVar[str] = "motion"

    @property
    def moving(self) -> bool:
        return True

    def trajectory(self, anchor: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """The function t (B,) [s] -> translation (B, 2) of the obstacle from its spec pose."""
        raise NotImplementedError

    def velocity_trajectory(self, anchor: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """The function t (B,) [s] -> velocity (B, 2) [length/s]: the time derivative of
        :meth:`trajectory`, analytic (right-sided where the motion has a corner)."""
        raise NotImplementedError

    def displacement(self, t: np.ndarray, anchor: np.ndarray) -> np.ndarray:
        """Translation (B, 2) of the obstacle at times ``t`` (B,) [s] from its spec pose."""
        return self.trajectory(np.asarray(anchor, dtype=np.float64))(
            np.asarray(t, dtype=np.float64)
        )

    def check_anchor(self, owner: str, anchor: np.ndarray) -> None:
        """Raise GeometryError if this motion cannot start from ``anchor`` (2,)."""


@dataclass(frozen=True)
class Static(Motion):
    """The obstacle never moves."""

    kind: ClassVar[str] = "static"

    @property
    def moving(self) -> bool:
        return False

    def trajectory(self, anchor: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        return lambda t: np.zeros((np.shape(t)[0], 2))

    def velocity_trajectory(self, anchor: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        return lambda t: np.zeros((np.shape(t)[0], 2))


@dataclass(frozen=True)
class ConstantVelocity(Motion):
    """Translation ``velocity * t`` (velocity (2,) in length units per second)."""

    velocity: np.ndarray
    kind: ClassVar[str] = "velocity"

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "velocity", _vec("velocity motion", "velocity", self.velocity, (2,))
        )

    @property
    def moving(self) -> bool:
        return bool(np.any(self.velocity != 0))

    def trajectory(self, anchor: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        v = self.velocity
        return lambda t: np.asarray(t, dtype=np.float64)[:, None] * v

    def velocity_trajectory(self, anchor: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        v = self.velocity
        return lambda t: np.broadcast_to(v, (np.shape(t)[0], 2)).copy()


@dataclass(frozen=True)
class WaypointPath(Motion):
    """The obstacle's anchor moves at ``speed`` from its spec position through ``waypoints`` (W, 2).

    The route starts at the anchor (circle/box centre, polygon centroid, segment
    midpoint) at ``t = start_time``; it stops at the last waypoint, or with ``loop``
    returns to the anchor and repeats. Before ``start_time`` the obstacle waits at the
    anchor.
    """

    waypoints: np.ndarray
    speed: float
    loop: bool = False
    start_time: float = 0.0
    kind: ClassVar[str] = "path"

    def __post_init__(self) -> None:
        w = _vec("path motion", "waypoints", self.waypoints, (None, 2))
        if w.shape[0] < 1:
            raise GeometryError("path motion: waypoints must hold at least one point")
        object.__setattr__(self, "waypoints", w)
        object.__setattr__(
            self, "speed", _scalar("path motion", "speed", self.speed, minimum=0, strict=True)
        )
        object.__setattr__(
            self, "start_time", _scalar("path motion", "start_time", self.start_time)
        )
        if not isinstance(self.loop, bool | np.bool_):
            raise GeometryError(f"path motion: loop must be true or false, got {self.loop!r}")

    def _route(self, anchor: np.ndarray) -> np.ndarray:
        return np.vstack([anchor[None, :], self.waypoints])

    def check_anchor(self, owner: str, anchor: np.ndarray) -> None:
        route = self._route(anchor)
        pts = np.vstack([route, route[:1]]) if self.loop else route
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if np.any(seg <= 0):
            k = int(np.argmax(seg <= 0))
            if k == 0:
                why = "path waypoint 0 equals the obstacle's start position"
            elif k < len(route) - 1:
                why = f"path waypoints {k - 1} and {k} coincide"
            else:
                why = "the last path waypoint equals the obstacle's start position, so the loop has a zero-length leg"
            raise GeometryError(f"{owner}: {why}")

    def trajectory(self, anchor: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        path = self._path(anchor)
        return lambda t: path.position(np.asarray(t, dtype=np.float64)) - anchor

    def _path(self, anchor: np.ndarray) -> PolylinePath:
        return PolylinePath(
            self._route(anchor), self.speed, loop=bool(self.loop), start_time=self.start_time
        )

    def velocity_trajectory(self, anchor: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        # along the current leg at ``speed``; 0 before ``start_time`` and after the last waypoint
        path = self._path(anchor)
        return lambda t: path.velocity(np.asarray(t, dtype=np.float64))


MOTION_KINDS: dict[str, type[Motion]] = {
    "static": Static,
    "velocity": ConstantVelocity,
    "path": WaypointPath,
}


def _check_motion(owner: str, motion: object) -> Motion:
    if not isinstance(motion, Motion):
        raise GeometryError(
            f"{owner}: motion must be a Motion (Static, ConstantVelocity, WaypointPath), got {motion!r}"
        )
    return motion


# ----------------------------------------------------------------------------- shapes


@dataclass(frozen=True)
class ConvexPart:
    """One convex pymunk shape of an obstacle, in the obstacle's rest pose.

    ``kind`` is ``"circle"`` (one vertex: the centre), ``"segment"`` (two vertices) or
    ``"poly"`` (≥ 3 counter-clockwise vertices); ``radius`` rounds it (circle radius,
    segment half-thickness, polygon rounding).
    """

    kind: str
    vertices: np.ndarray
    radius: float


@dataclass(frozen=True)
class Element:
    """One term of the distance field: an obstacle, or one wall of an arena.

    ``index`` is the obstacle's position in the world's list, ``label`` a readable name.
    """

    index: int
    kind: str
    label: str
    parts: tuple[ConvexPart, ...]
    motion: Motion
    anchor: np.ndarray


class ObstacleSpec:
    """Base of the obstacle specs; each has a ``kind`` name and a :class:`Motion`."""

    kind: ClassVar[str] = "obstacle"
    motion: Motion

    @property
    def anchor(self) -> np.ndarray:
        """(2,) the point a :class:`WaypointPath` moves."""
        raise NotImplementedError

    def elements(self, index: int) -> tuple[Element, ...]:
        """The distance-field terms of this obstacle (one, except for arena walls)."""
        return (
            Element(
                index,
                self.kind,
                f"obstacle {index} ({self.kind})",
                self.parts(),
                self.motion,
                self.anchor,
            ),
        )

    def parts(self) -> tuple[ConvexPart, ...]:
        """Convex parts in the rest pose."""
        raise NotImplementedError

    def _finish(self) -> None:
        m = _check_motion(f"{self.kind} obstacle", self.motion)
        m.check_anchor(f"{self.kind} obstacle", self.anchor)


@dataclass(frozen=True)
class CircleObstacle(ObstacleSpec):
    """Disc of ``radius`` (> 0) around ``center`` (2,)."""

    center: np.ndarray
    radius: float
    motion: Motion = field(default_factory=Static)
    kind: ClassVar[str] = "circle"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec("circle obstacle", "center", self.center, (2,)))
        object.__setattr__(
            self,
            "radius",
            _scalar("circle obstacle", "radius", self.radius, minimum=0, strict=True),
        )
        self._finish()

    @property
    def anchor(self) -> np.ndarray:
        return self.center

    def parts(self) -> tuple[ConvexPart, ...]:
        return (ConvexPart("circle", self.center[None, :].copy(), self.radius),)


@dataclass(frozen=True)
class BoxObstacle(ObstacleSpec):
    """Rectangle of ``size`` (width, height) centred on ``center``, rotated by ``angle`` [rad].

    ``radius`` (≥ 0) rounds the corners and grows the box by that much on every side.
    """

    center: np.ndarray
    size: np.ndarray
    angle: float = 0.0
    radius: float = 0.0
    motion: Motion = field(default_factory=Static)
    kind: ClassVar[str] = "box"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec("box obstacle", "center", self.center, (2,)))
        size = _vec("box obstacle", "size", self.size, (2,))
        if np.any(size <= 0):
            raise GeometryError(
                f"box obstacle: size must be positive (width, height), got {size.tolist()}"
            )
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "angle", _scalar("box obstacle", "angle", self.angle))
        object.__setattr__(
            self, "radius", _scalar("box obstacle", "radius", self.radius, minimum=0)
        )
        self._finish()

    @property
    def anchor(self) -> np.ndarray:
        return self.center

    def vertices(self) -> np.ndarray:
        """(4, 2) counter-clockwise corners of the core rectangle."""
        hw, hh = 0.5 * self.size
        local = np.array([[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh]])
        c, s = np.cos(self.angle), np.sin(self.angle)
        return local @ np.array([[c, s], [-s, c]]) + self.center

    def parts(self) -> tuple[ConvexPart, ...]:
        return (ConvexPart("poly", self.vertices(), self.radius),)


@dataclass(frozen=True)
class PolygonObstacle(ObstacleSpec):
    """Simple polygon with ``vertices`` (V, 2) in either orientation, rounded by ``radius`` ≥ 0.

    Convex or concave; a concave polygon is split into convex parts (exactly, see
    :func:`formation_env.world._polygon.convex_decomposition`), which still count as
    one obstacle. Degenerate input (fewer than 3 vertices, repeated vertices, zero
    area, self-intersection) raises :class:`GeometryError`.
    """

    vertices: np.ndarray
    radius: float = 0.0
    motion: Motion = field(default_factory=Static)
    kind: ClassVar[str] = "polygon"

    def __post_init__(self) -> None:
        try:
            v = np.array(self.vertices, dtype=np.float64)
        except (TypeError, ValueError):
            raise GeometryError(
                f"polygon obstacle: vertices must be numeric, got {self.vertices!r}"
            ) from None
        problem = polygon_problem(v)
        if problem is not None:
            raise GeometryError(f"polygon obstacle: {problem}")
        v.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(
            self, "radius", _scalar("polygon obstacle", "radius", self.radius, minimum=0)
        )
        self._finish()

    @property
    def anchor(self) -> np.ndarray:
        """Area centroid of the polygon."""
        v = self.vertices
        x, y = v[:, 0], v[:, 1]
        xn, yn = np.roll(x, -1), np.roll(y, -1)
        cr = x * yn - xn * y
        a = signed_area(v)
        return np.array([np.sum((x + xn) * cr), np.sum((y + yn) * cr)]) / (6.0 * a)

    def ccw_vertices(self) -> np.ndarray:
        v = np.array(self.vertices)
        return v if signed_area(v) > 0 else v[::-1].copy()

    def parts(self) -> tuple[ConvexPart, ...]:
        return tuple(
            ConvexPart("poly", p, self.radius) for p in convex_decomposition(self.ccw_vertices())
        )


@dataclass(frozen=True)
class SegmentObstacle(ObstacleSpec):
    """Wall from ``a`` to ``b`` (2,) of full ``thickness`` ≥ 0 (a capsule of radius thickness/2)."""

    a: np.ndarray
    b: np.ndarray
    thickness: float = 0.0
    motion: Motion = field(default_factory=Static)
    kind: ClassVar[str] = "segment"

    def __post_init__(self) -> None:
        a = _vec("segment obstacle", "a", self.a, (2,))
        b = _vec("segment obstacle", "b", self.b, (2,))
        if np.array_equal(a, b):
            raise GeometryError(
                f"segment obstacle: endpoints a and b coincide ({a.tolist()}); use a circle"
            )
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        object.__setattr__(
            self, "thickness", _scalar("segment obstacle", "thickness", self.thickness, minimum=0)
        )
        self._finish()

    @property
    def anchor(self) -> np.ndarray:
        return 0.5 * (self.a + self.b)

    def parts(self) -> tuple[ConvexPart, ...]:
        return (ConvexPart("segment", np.stack([self.a, self.b]), 0.5 * self.thickness),)


@dataclass(frozen=True)
class ArenaWalls(ObstacleSpec):
    """Four static walls whose inner faces are the rectangle ``bounds`` = (xmin, ymin, xmax, ymax).

    Each wall is a capsule of full ``thickness`` lying outside the bounds and is its own
    term of the distance field, so a narrow arena is a valley between two walls.
    Robots must start inside the bounds (``World.check_spawn``).
    """

    bounds: np.ndarray
    thickness: float = 0.1
    kind: ClassVar[str] = "arena"
    motion: Motion = field(default_factory=Static, init=False, repr=False)

    def __post_init__(self) -> None:
        b = _vec("arena obstacle", "bounds", self.bounds, (4,))
        if not (b[0] < b[2] and b[1] < b[3]):
            raise GeometryError(
                f"arena obstacle: bounds must be (xmin, ymin, xmax, ymax) with xmin < xmax and ymin < ymax, got {b.tolist()}"
            )
        object.__setattr__(self, "bounds", b)
        object.__setattr__(
            self, "thickness", _scalar("arena obstacle", "thickness", self.thickness, minimum=0)
        )

    @property
    def anchor(self) -> np.ndarray:
        return np.array(
            [0.5 * (self.bounds[0] + self.bounds[2]), 0.5 * (self.bounds[1] + self.bounds[3])]
        )

    def walls(self) -> tuple[tuple[str, np.ndarray], ...]:
        """(name, (2, 2) capsule axis) for the left, right, bottom and top walls."""
        x0, y0, x1, y1 = self.bounds
        h = 0.5 * self.thickness
        # axes sit h outside the bounds so the inner faces are exactly the bounds; the
        # extended ends close the corners
        return (
            ("left", np.array([[x0 - h, y0 - h], [x0 - h, y1 + h]])),
            ("right", np.array([[x1 + h, y0 - h], [x1 + h, y1 + h]])),
            ("bottom", np.array([[x0 - h, y0 - h], [x1 + h, y0 - h]])),
            ("top", np.array([[x0 - h, y1 + h], [x1 + h, y1 + h]])),
        )

    def parts(self) -> tuple[ConvexPart, ...]:
        return tuple(ConvexPart("segment", axis, 0.5 * self.thickness) for _, axis in self.walls())

    def elements(self, index: int) -> tuple[Element, ...]:
        return tuple(
            Element(
                index,
                self.kind,
                f"obstacle {index} (arena, {name} wall)",
                (ConvexPart("segment", axis, 0.5 * self.thickness),),
                self.motion,
                self.anchor,
            )
            for name, axis in self.walls()
        )


OBSTACLE_KINDS: dict[str, type[ObstacleSpec]] = {
    "circle": CircleObstacle,
    "box": BoxObstacle,
    "polygon": PolygonObstacle,
    "segment": SegmentObstacle,
    "arena": ArenaWalls,
}


def _init_fields(cls: type) -> list[str]:
    return [f.name for f in fields(cls) if f.init]


def motion_from_dict(data: Mapping[str, Any], owner: str = "motion") -> Motion:
    """Build a motion from ``{"kind": "static" | "velocity" | "path", ...fields}`` (strict keys)."""
    if not isinstance(data, Mapping):
        raise GeometryError(f"{owner}: motion must be a mapping with a 'kind', got {data!r}")
    kind = data.get("kind", "static")
    cls = MOTION_KINDS.get(kind)
    if cls is None:
        raise GeometryError(
            f"{owner}: unknown motion kind {kind!r}, expected one of {sorted(MOTION_KINDS)}"
        )
    allowed = _init_fields(cls)
    extra = sorted(set(data) - {"kind", *allowed})
    if extra:
        raise GeometryError(
            f"{owner}: unknown motion field(s) {extra} for kind {kind!r}, expected {allowed}"
        )
    try:
        return cls(**{k: v for k, v in data.items() if k != "kind"})
    except TypeError as exc:
        raise GeometryError(f"{owner}: bad {kind!r} motion {dict(data)!r}: {exc}") from None


def obstacle_from_dict(data: Mapping[str, Any], index: int) -> ObstacleSpec:
    """Build obstacle ``index`` of a config list from ``{"kind": ..., fields..., "motion": {...}}``.

    Every error is a :class:`GeometryError` that starts with ``obstacle <index> (<kind>)``.
    """
    if not isinstance(data, Mapping):
        raise GeometryError(f"obstacle {index}: expected a mapping with a 'kind', got {data!r}")
    kind = data.get("kind")
    cls = OBSTACLE_KINDS.get(kind)  # type: ignore[arg-type]
    if cls is None:
        raise GeometryError(
            f"obstacle {index}: unknown kind {kind!r}, expected one of {sorted(OBSTACLE_KINDS)}"
        )
    owner = f"obstacle {index} ({kind})"
    allowed = _init_fields(cls)
    extra = sorted(set(data) - {"kind", *allowed})
    if extra:
        raise GeometryError(f"{owner}: unknown field(s) {extra}, expected {allowed}")
    kwargs = {k: v for k, v in data.items() if k != "kind"}
    try:
        if "motion" in kwargs and not isinstance(kwargs["motion"], Motion):
            kwargs["motion"] = motion_from_dict(kwargs["motion"], owner)
        return cls(**kwargs)
    except GeometryError as exc:
        msg = str(exc)
        prefix = f"{kind} obstacle: "
        raise GeometryError(
            f"{owner}: {msg[len(prefix) :] if msg.startswith(prefix) else msg}"
        ) from None
    except TypeError as exc:
        raise GeometryError(f"{owner}: {exc}") from None
