"""The fixed world camera: world metres (y up) ⇄ frame pixels (row 0 at the top).

The view is set once per renderer by the arena — ``config.render.bounds`` or, when that is
``None``, :func:`scene_bounds` of everything that can appear in an episode — so static
obstacles never appear to move and frames of one scenario can be compared pixel by pixel.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from formation_env.render.errors import RenderError

__all__ = ["Camera", "check_size", "scene_bounds"]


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


def camera_for(core: object, size: Sequence[int] | None = None) -> Camera:
    """The fixed camera of a core: ``config.render.bounds`` or :func:`scene_bounds`, at ``size``."""
    cfg = core.config  # type: ignore[attr-defined]
    bounds = cfg.render.bounds if cfg.render.bounds is not None else scene_bounds(core)
    return Camera(tuple(bounds), tuple(size) if size is not None else tuple(cfg.render.size))
