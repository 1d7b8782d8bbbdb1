"""The world camera: world metres (y up) ⇄ frame pixels (row 0 at the top).

A renderer's *base* view is ``config.render.bounds`` or, when that is ``None``,
:func:`scene_bounds` of everything that can appear in an episode (obstacles, spawn, goal).
``config.render.camera`` says what happens when robots leave it:

* ``follow`` (default): the base view while every robot is in it; otherwise the smallest pan
  of it that shows every robot (24 px inside the edge), zoomed out only when the team is
  wider than the frame (:func:`follow_view`). It depends on the robots' positions alone, so
  a frame is still a function of the state, and walled scenes never move.
* ``fixed``: always the base view (robots may leave the picture).
* ``reach``: a fixed view that also covers every point a robot can reach in an episode
  (:func:`reach_bounds`: the spawn area grown by ``law.v_max`` × the episode's duration, cut
  to an arena that holds the spawn): nothing ever leaves it, at the price of a smaller scale
  in open scenes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from formation_env.render.errors import RenderError

__all__ = [
    "CAMERA_MODES",
    "Camera",
    "camera_for",
    "check_camera_mode",
    "check_size",
    "follow_view",
    "reach_bounds",
    "scene_bounds",
]

#: what the camera does when robots leave the base view (``config.render.camera``)
CAMERA_MODES = ("follow", "fixed", "reach")

#: [px] how far inside the frame's edge the follow camera keeps every robot's disc
FOLLOW_MARGIN_PX = 24.0


def check_camera_mode(mode: object, name: str = "camera") -> str:
    """``mode`` if it is one of :data:`CAMERA_MODES`, else :class:`RenderError`."""
    if not isinstance(mode, str) or mode not in CAMERA_MODES:
        raise RenderError(f"{name}: expected one of {list(CAMERA_MODES)}, got {mode!r}")
    return mode


def check_size(size: object, name: str = "size") -> tuple[int, int]:
    """``size`` as a (width, height) pair of positive ints [px], else :class:`RenderError`."""
    try:
        w, h = size  # type: ignore[misc]
    except (TypeError, ValueError):
        raise RenderError(f"{name}: expected (width, height) in pixels, got {size!r}") from None
    out = []
    for v in (w, h):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise RenderError(
                f"{name}: width and height must be positive integers (pixels), got {size!r}"
            )
        if v > 8192:
            raise RenderError(f"{name}: width and height must be at most 8192 pixels, got {size!r}")
        out.append(int(v))
    return out[0], out[1]


@dataclass(frozen=True)
class Camera:
    """Uniform-scale map from the world rectangle ``bounds`` into a ``size`` frame.

    Args:
        bounds: (xmin, ymin, xmax, ymax) [m] that must be visible; the scale is the largest
            that fits them, and the frame is centred on them (the other axis shows more).
        size: (width, height) [px].

    Pixel coordinates are continuous: pixel (col, row) covers [col, col+1) × [row, row+1),
    so its centre is (col + 0.5, row + 0.5). World y grows up, pixel rows grow down.
    """

    bounds: tuple[float, float, float, float]
    size: tuple[int, int]

    def __post_init__(self) -> None:
        b = np.asarray(self.bounds, dtype=np.float64)
        if b.shape != (4,) or not np.all(np.isfinite(b)) or not (b[0] < b[2] and b[1] < b[3]):
            raise RenderError(
                f"bounds: expected finite [xmin, ymin, xmax, ymax] with xmin < xmax and "
                f"ymin < ymax, got {self.bounds!r}"
            )
        object.__setattr__(self, "bounds", tuple(float(v) for v in b))
        object.__setattr__(self, "size", check_size(self.size))

    @property
    def scale(self) -> float:
        """Pixels per metre."""
        x0, y0, x1, y1 = self.bounds
        w, h = self.size
        return min(w / (x1 - x0), h / (y1 - y0))

    @property
    def center(self) -> np.ndarray:
        """(2,) world point at the frame centre [m]."""
        x0, y0, x1, y1 = self.bounds
        return np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)])

    @property
    def view(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) [m] of the whole frame (⊇ ``bounds``)."""
        c = self.center
        hw, hh = 0.5 * self.size[0] / self.scale, 0.5 * self.size[1] / self.scale
        return (c[0] - hw, c[1] - hh, c[0] + hw, c[1] + hh)

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """World points (..., 2) [m] -> continuous pixel coordinates (..., 2) (col, row)."""
        xy = np.asarray(xy, dtype=np.float64)
        s = self.scale
        c = self.center
        col = 0.5 * self.size[0] + (xy[..., 0] - c[0]) * s
        row = 0.5 * self.size[1] - (xy[..., 1] - c[1]) * s
        return np.stack([col, row], axis=-1)

    def to_world(self, px: np.ndarray) -> np.ndarray:
        """Continuous pixel coordinates (..., 2) (col, row) -> world points (..., 2) [m]."""
        px = np.asarray(px, dtype=np.float64)
        s = self.scale
        c = self.center
        x = c[0] + (px[..., 0] - 0.5 * self.size[0]) / s
        y = c[1] - (px[..., 1] - 0.5 * self.size[1]) / s
        return np.stack([x, y], axis=-1)

    def pixel_centers(self, step: int = 1) -> np.ndarray:
        """World coordinates (rows, cols, 2) of the centres of ``step`` × ``step`` pixel blocks."""
        w, h = self.size
        cols = np.arange(0, w, step) + 0.5 * step
        rows = np.arange(0, h, step) + 0.5 * step
        cc, rr = np.meshgrid(cols, rows)
        return self.to_world(np.stack([cc, rr], axis=-1))

    def length(self, metres: float | np.ndarray) -> float | np.ndarray:
        """A world length [m] in pixels."""
        return metres * self.scale


def scene_bounds(core: object, *, margin: float = 0.5) -> tuple[float, float, float, float]:
    """Bounds [m] of everything an episode of ``core`` (a FormationCore) can show.

    Obstacles (moving ones over the whole episode), the spawn area (jitters and robot radii
    included), the goal (point, region, or path over the episode, with the formation slots
    around it) and circle constraints, plus ``margin`` [m] on every side. Computed once.
    """
    cfg = core.config  # type: ignore[attr-defined]
    sc = core.scenario  # type: ignore[attr-defined]
    world = core.world  # type: ignore[attr-defined]
    horizon = cfg.episode.max_cycles * cfg.law.dt
    ts = np.linspace(0.0, horizon, 201)
    pts: list[np.ndarray] = []
    rmax = float(np.max(sc.radius))
    for el in world.elements:
        disp = el.motion.displacement(ts, el.anchor) if el.motion.moving else np.zeros((1, 2))
        for part in el.parts:
            v = np.asarray(part.vertices, dtype=np.float64)
            lo = v.min(axis=0) - part.radius
            hi = v.max(axis=0) + part.radius
            pts += [disp + lo, disp + hi]
    sp = cfg.robots.spawn
    reach = np.asarray(sp.center_jitter, dtype=np.float64) + sp.jitter + rmax
    pts += [sc.nominal_spawn - reach, sc.nominal_spawn + reach]
    g = cfg.goal
    if sc.trajectory is not None:
        goals = sc.trajectory.position(ts)
    elif g.type == "region":
        r = g.region
        goals = np.array([[r[0], r[1]], [r[2], r[3]]], dtype=np.float64)
    else:
        goals = np.asarray(g.point, dtype=np.float64)[None]
    slot_lo = sc.slots.min(axis=0) - rmax - g.tolerance
    slot_hi = sc.slots.max(axis=0) + rmax + g.tolerance
    pts += [goals + slot_lo, goals + slot_hi]
    for con in sc.model.holonomic:
        center = getattr(con, "center", None)
        if center is not None:
            rad = float(con.radius)
            pts += [np.asarray(center)[None] - rad, np.asarray(center)[None] + rad]
    allp = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in pts])
    lo = allp.min(axis=0) - margin
    hi = allp.max(axis=0) + margin
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def reach_bounds(core: object, *, margin: float = 0.5) -> tuple[float, float, float, float]:
    """Bounds [m] of every point a robot of ``core`` can reach in an episode, and the scene.

    A robot moves at most ``law.v_max`` (the law saturates every velocity, actions included),
    so it stays within ``v_max`` × ``max_cycles`` × ``dt`` of the spawn area (jitters and its
    radius included); an arena (``walls``) around the whole spawn area holds it inside. The
    union with :func:`scene_bounds`, plus ``margin`` [m]. A moving obstacle that pushes a
    robot can carry it farther; that is not covered.
    """
    from formation_env.config import WallsObs

    cfg = core.config  # type: ignore[attr-defined]
    sc = core.scenario  # type: ignore[attr-defined]
    sp = cfg.robots.spawn
    rmax = float(np.max(sc.radius))
    travel = cfg.law.v_max * cfg.episode.max_cycles * cfg.law.dt
    nominal = np.asarray(sc.nominal_spawn, dtype=np.float64)
    jitter = np.asarray(sp.center_jitter, dtype=np.float64) + sp.jitter
    spawn_lo, spawn_hi = nominal.min(axis=0) - jitter, nominal.max(axis=0) + jitter
    lo, hi = spawn_lo - travel - rmax, spawn_hi + travel + rmax
    for o in cfg.obstacles:
        if isinstance(o, WallsObs):
            a, b = np.asarray(o.bounds[:2]), np.asarray(o.bounds[2:])
            if np.all(spawn_lo >= a) and np.all(spawn_hi <= b):
                lo, hi = np.maximum(lo, a), np.minimum(hi, b)
    s = scene_bounds(core, margin=0.0)
    lo = np.minimum(lo, s[:2]) - margin
    hi = np.maximum(hi, s[2:]) + margin
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def camera_for(
    core: object,
    size: Sequence[int] | None = None,
    *,
    mode: str | None = None,
    bounds: Sequence[float] | None = None,
) -> Camera:
    """The base camera of a core at ``size`` (default ``config.render.size``).

    ``bounds`` (default ``config.render.bounds``, else :func:`scene_bounds`) is the view; in
    ``mode`` ``"reach"`` (default ``config.render.camera``) grown to cover
    :func:`reach_bounds`. The ``follow`` mode starts from this view (:func:`follow_view`).
    """
    cfg = core.config  # type: ignore[attr-defined]
    mode = check_camera_mode(cfg.render.camera if mode is None else mode)
    if bounds is None:
        bounds = cfg.render.bounds if cfg.render.bounds is not None else scene_bounds(core)
    b = tuple(float(v) for v in bounds)
    if mode == "reach" and len(b) == 4:
        r = reach_bounds(core)
        b = (min(b[0], r[0]), min(b[1], r[1]), max(b[2], r[2]), max(b[3], r[3]))
    return Camera(b, tuple(size) if size is not None else tuple(cfg.render.size))


def follow_view(
    base: Camera, pos: np.ndarray, radius: np.ndarray | float, margin_px: float = FOLLOW_MARGIN_PX
) -> Camera:
    """The follow camera for robots at ``pos`` (N, 2) [m] with radii ``radius`` [m].

    ``base`` itself while every robot's disc lies ``margin_px`` inside its frame; otherwise
    the frame of ``base``'s size, panned from ``base`` as little as shows them all, at
    ``base``'s scale, or zoomed out just enough when the team is wider than that.
    """
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 2)
    rad = np.broadcast_to(np.asarray(radius, dtype=np.float64), pos.shape[:1])[:, None]
    pad = margin_px / base.scale
    lo = (pos - rad).min(axis=0) - pad
    hi = (pos + rad).max(axis=0) + pad
    v = base.view
    if lo[0] >= v[0] and lo[1] >= v[1] and hi[0] <= v[2] and hi[1] <= v[3]:
        return base
    w, h = base.size
    extent = hi - lo
    scale = min(base.scale, w / extent[0], h / extent[1])
    half = 0.5 * np.array([w, h]) / scale
    c = np.clip(base.center, hi - half, lo + half)
    return Camera((c[0] - half[0], c[1] - half[1], c[0] + half[0], c[1] + half[1]), base.size)
