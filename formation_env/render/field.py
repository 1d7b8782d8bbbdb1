"""φ_ext of a probe robot over the frame: the heat-map and contour overlays (numpy only).

The probe is one robot of the team's mean radius and mass, attracted to the goal point.
Its φ_ext is the sum of the scenario's external field terms — goal attraction (quadratic or
Huber), FIRAS obstacle repulsion, uniform field — evaluated by the law's own
:func:`~formation_env.law.evaluate_fields` at every cell of a grid over the camera view,
with the obstacle distances from the world's vectorised geometry (the same convex pymunk
parts, :func:`formation_env.world.fast.part_distances`). So the map is the landscape a
lone robot would descend, with the configuration-space obstacles (clearance < 0) at its
peaks.

:class:`FieldMap` caches the grid: a field is recomputed only when its inputs change — the
goal point, or the pose of a moving obstacle — so the map of a static field costs nothing
after the first frame.
"""

from __future__ import annotations

import functools

import numpy as np

from formation_env.law import (
    FieldContext,
    GoalAttraction,
    StaticTarget,
    UniformField,
    evaluate_fields,
    firas,
)
from formation_env.render.camera import Camera
from formation_env.world.fast import part_distances

__all__ = ["FieldMap", "colorize", "probe_potential"]

# viridis, sampled at 9 evenly spaced points (perceptually uniform, colour-blind safe)
_VIRIDIS = np.array(
    [
        (68, 1, 84),
        (71, 44, 122),
        (59, 81, 139),
        (44, 113, 142),
        (33, 144, 141),
        (39, 173, 129),
        (92, 200, 99),
        (170, 220, 50),
        (253, 231, 37),
    ],
    dtype=np.float64,
)


@functools.lru_cache(maxsize=8)
def _lut(background: tuple[int, int, int], strength: float) -> np.ndarray:
    """(256, 3) uint8 viridis blended toward ``background``, so robots stay readable over it."""
    x = np.linspace(0.0, 1.0, 256)
    k = np.linspace(0.0, 1.0, len(_VIRIDIS))
    rgb = np.stack([np.interp(x, k, _VIRIDIS[:, c]) for c in range(3)], axis=-1)
    bg = np.asarray(background, dtype=np.float64)
    return np.round(strength * rgb + (1.0 - strength) * bg).astype(np.uint8)


def _distances(world: object, points: np.ndarray, t: float) -> np.ndarray:
    """Signed distance (G, 1, P) [m] from probe centres (G, 1, 2) to every convex part at time ``t``."""
    disp = world.part_displacement(float(t))  # type: ignore[attr-defined]
    if disp is not None:
        disp = np.broadcast_to(disp[:1], (points.shape[0], *disp.shape[1:]))
    out = part_distances(world.table, points, disp)  # type: ignore[attr-defined]
    return out[0] if isinstance(out, tuple) else out  # older world versions also returned normals


def probe_potential(
    core: object, points: np.ndarray, goal: np.ndarray, t: float, *, split: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """φ_ext (G,) of the probe robot at ``points`` (G, 2) [m], goal point ``goal`` (2,), time ``t`` [s].

    Goal attraction and the uniform field are the law's field terms; obstacle repulsion is
    the law's FIRAS potential (:func:`~formation_env.law.firas`) of the probe's clearance to
    each distance-field element (an obstacle, or one arena wall: its nearest convex part,
    as the world reports it), summed as :class:`~formation_env.law.ObstacleRepulsion` does.
    Where the probe would overlap an obstacle the FIRAS term continues as the law's Taylor
    extension, so values there are the largest. With ``split``, returns (φ_ext, the
    obstacle-free part: goal attraction + uniform field), both (G,).
    """
    cfg = core.config  # type: ignore[attr-defined]
    sc = core.scenario  # type: ignore[attr-defined]
    world = core.world  # type: ignore[attr-defined]
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 1, 2)  # (G, 1, 2): G one-robot envs
    g = pts.shape[0]
    radius = float(np.mean(sc.radius))
    mass = np.array([float(np.mean(sc.model.mass))])
    gc = cfg.goal
    terms: list = [
        GoalAttraction(
            gc.stiffness,
            StaticTarget(np.asarray(goal, dtype=np.float64)),
            np.zeros((1, 2)),
            None,
            gc.huber_radius,
        )
    ]
    if cfg.fields.uniform is not None:
        terms.append(UniformField(np.asarray(cfg.fields.uniform, dtype=np.float64), mass))
    smooth = evaluate_fields(terms, pts, FieldContext(np.full(g, float(t)))).value
    value = smooth
    rep = cfg.fields.obstacle
    if rep is not None and world.num_parts > 0:
        dist = _distances(world, pts, t)[:, 0, :]  # (G, P)
        elem = np.asarray(world.part_element)
        for e in np.unique(elem):
            d_e = dist[:, elem == e].min(axis=-1)  # union of the element's convex parts
            value = value + firas(d_e - radius, rep.eta, rep.d0, rep.min_clearance)[0]
    return (value, smooth) if split else value


class FieldMap:
    """The probe's φ_ext on a grid of ``cell`` × ``cell`` pixel blocks of ``camera``, cached.

    ``cell`` defaults to 2 px for a static field and 4 px for a moving one.

    Attributes:
        computations: how many times the grid has been evaluated (the cache's misses).
        static: True when nothing the field depends on moves within an episode.
    """

    def __init__(self, core: object, camera: Camera, cell: int | None = None) -> None:
        self.core = core
        self.camera = camera
        world = core.world  # type: ignore[attr-defined]
        sc = core.scenario  # type: ignore[attr-defined]
        self._movers = any(el.motion.moving for el in world.elements)
        self._moving_goal = sc.trajectory is not None and sc.trajectory.moving
        self.static = not (self._movers or self._moving_goal)
        # a static map is computed once, so it can afford a finer grid
        self.cell = int(cell) if cell is not None else (2 if self.static else 4)
        self.points = camera.pixel_centers(self.cell)  # (R, C, 2)
        self.computations = 0
        self._key: bytes | None = None
        self._values: np.ndarray | None = None
        self._smooth: np.ndarray | None = None
        self._scale: tuple[float, float] | None = None

    def key(self, goal: np.ndarray, t: float) -> bytes:
        """What the field depends on now: the goal point and, if any, moving obstacles' poses."""
        parts = [np.asarray(goal, dtype=np.float64).tobytes()]
        seeds = getattr(self.core, "layout_seeds", None)  # procedural layouts: row 0's obstacles
        if seeds is not None:
            parts.append(np.asarray(seeds[:1]).tobytes())
        if self._movers:
            parts.append(self.core.world.part_displacement(float(t))[0].tobytes())  # type: ignore[attr-defined]
        return b"".join(parts)

    def values(self, goal: np.ndarray, t: float) -> np.ndarray:
        """φ_ext (R, C) at the grid cells, recomputed only when :meth:`key` changes."""
        key = self.key(goal, t)
        if key != self._key or self._values is None:
            pts = self.points.reshape(-1, 2)
            shape = self.points.shape[:2]
            value, smooth = probe_potential(self.core, pts, goal, t, split=True)
            self._values, self._smooth = value.reshape(shape), smooth.reshape(shape)
            self._key = key
            self.computations += 1
        return self._values

    def reset(self) -> None:
        """Forget the colour scale (a new episode may have a new goal); keep the cached grid."""
        self._scale = None

    def normalised(self, goal: np.ndarray, t: float) -> np.ndarray:
        """(R, C) in [0, 1]: log(1 + φ − min φ) on a scale where the goal landscape fills [0, 0.8].

        The obstacle-free part of φ_ext (goal attraction, uniform field) spans the colour map
        up to 0.8 over the view; FIRAS peaks, orders of magnitude higher, saturate at 1. The
        scale is fixed at the episode's first frame, so colours do not flicker when a moving
        field is recomputed.
        """
        v = self.values(goal, t)
        assert self._smooth is not None
        if self._scale is None:
            low = float(np.min(v))
            top = float(np.log1p(max(float(np.max(self._smooth)) - low, 0.0)))
            self._scale = (low, max(top / 0.8, 1e-9))
        low, span = self._scale
        return np.clip(np.log1p(np.maximum(v - low, 0.0)) / span, 0.0, 1.0)


@functools.lru_cache(maxsize=16)
def _lerp_axis(n_px: int, n_cells: int, cell: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel centre along one axis: the two cell indices around it and the weight of the second."""
    g = np.clip((np.arange(n_px) + 0.5) / cell - 0.5, 0.0, n_cells - 1)
    i0 = np.floor(g).astype(np.intp)
    return i0, np.minimum(i0 + 1, n_cells - 1), (g - i0).astype(np.float32)


def colorize(
    u: np.ndarray,
    size: tuple[int, int],
    cell: int,
    *,
    heatmap: bool,
    contours: bool,
    background: tuple[int, int, int],
    levels: int = 14,
    strength: float = 0.5,
) -> np.ndarray:
    """RGB image (H, W, 3) uint8 of a normalised grid ``u`` (R, C) of ``cell``-pixel blocks.

    Bilinear upsampling to full resolution, then the colour map (``heatmap``) and/or dark
    iso-lines at ``levels`` equally spaced values (``contours``) over ``background``.
    """
    w, h = size
    rows, cols = u.shape
    # separable bilinear upsampling: along columns on the small grid first, then along rows
    c0, c1, fc = _lerp_axis(w, cols, cell)
    r0, r1, fr = _lerp_axis(h, rows, cell)
    u32 = u.astype(np.float32)
    part = u32[:, c0] * (1 - fc) + u32[:, c1] * fc  # (R, W)
    full = part[r0] * (1 - fr)[:, None] + part[r1] * fr[:, None]  # (H, W)
    idx = (full * 255 + 0.5).astype(np.intp)
    if contours:
        band = np.floor(full * levels).astype(np.intp)
        edge = np.zeros((h, w), dtype=bool)
        edge[1:, :] |= band[1:, :] != band[:-1, :]
        edge[:, 1:] |= band[:, 1:] != band[:, :-1]
        edge &= full < 0.999  # no iso-lines inside the saturated peaks around obstacles
        idx += 256 * edge  # the second half of the table is the darkened colours
    return np.take(_table(background, strength, heatmap), idx, axis=0)


@functools.lru_cache(maxsize=8)
def _table(background: tuple[int, int, int], strength: float, heatmap: bool) -> np.ndarray:
    """(512, 3) uint8: 256 colours for u in [0, 1], then the same darkened for iso-lines."""
    base = (
        _lut(background, strength)
        if heatmap
        else np.tile(np.asarray(background, np.uint8), (256, 1))
    )
    return np.concatenate([base, (base * 0.62).astype(np.uint8)])
