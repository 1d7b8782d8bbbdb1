"""Frames of a formation episode: :class:`Renderer` draws a :class:`~formation_env.envs.core.CoreState`.

Rendering observes (CONVENTIONS): a frame is made from the state, the scenario and the
world's obstacle shapes and never feeds back into the env. What the renderer keeps between
calls is display state only — robot trails, the cached background, the heat map.

Layers, bottom to top: background grid; φ_ext heat map / contours (overlays); goal region
and path, obstacle paths, the circle of eq. (20), line and pin constraints; static
obstacles (one cached surface, rebuilt only when the field map changes); moving obstacles
at the state's time; goal and slot targets; trails; the formation graph (edges coloured by
strain, the desired shape as rings around the team centroid); bars, rigid links and towing
links; lidar rays; robots with heading marks; h and velocity arrows; collision and residual
markers; the text panel.
"""

from __future__ import annotations

import colorsys
import math
import sys
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from formation_env.law import (
    CircleConstraint,
    DistanceConstraint,
    LineConstraint,
    PinConstraint,
    PursuitConstraint,
    RelativePositionConstraint,
    RigidConstraint,
    TowingConstraint,
)
from formation_env.render import _backend
from formation_env.render.camera import (
    Camera,
    camera_for,
    check_camera_mode,
    check_size,
    follow_view,
)
from formation_env.render.errors import RenderError
from formation_env.render.field import FieldMap, colorize

__all__ = [
    "DEFAULT_OVERLAYS",
    "OVERLAYS",
    "RENDER_MODES",
    "Renderer",
    "attach_renderer",
    "check_overlays",
]

RENDER_MODES = ("rgb_array", "human")

#: Optional layers, by name (``overlays=``): φ_ext heat map and contour lines, the span
#: direction h and the applied velocity as arrows, lidar rays, collision and constraint
#: residual markers, the text panel (scenario, step, time, return, success), and a legend
#: of the markers drawn (bottom right, only where the frame has room for it).
OVERLAYS = ("heatmap", "contours", "span", "velocity", "lidar", "markers", "text", "legend")
DEFAULT_OVERLAYS = ("markers", "text", "legend")

Color = tuple[int, int, int]

BACKGROUND: Color = (248, 248, 246)
GRID: Color = (231, 231, 226)
OBSTACLE: Color = (74, 85, 104)
OBSTACLE_EDGE: Color = (40, 46, 58)
MOVING: Color = (128, 90, 190)
MOVING_EDGE: Color = (78, 52, 128)
MOVING_PATH: Color = (196, 180, 226)
GOAL: Color = (204, 146, 28)
GOAL_REGION: Color = (250, 236, 198)
GOAL_PATH: Color = (226, 192, 120)
CIRCLE_CON: Color = (84, 132, 196)
BAR: Color = (55, 55, 60)
TOWING: Color = (128, 70, 24)
PURSUIT: Color = (150, 150, 150)
TEMPLATE: Color = (150, 150, 150)
EDGE_OK: Color = (120, 170, 120)
EDGE_BAD: Color = (222, 64, 52)
SPAN: Color = (36, 92, 210)
VELOCITY: Color = (16, 16, 16)
LIDAR_HIT: Color = (232, 120, 120)
LIDAR_MISS: Color = (205, 205, 205)
ALERT: Color = (228, 26, 28)
TEXT: Color = (28, 28, 30)
HEADING: Color = (255, 255, 255)

# distinct robot colours (no greys, none close to the obstacle, goal or alert colours)
_ROBOT_COLORS: tuple[Color, ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (148, 103, 189),
    (23, 190, 207),
    (227, 119, 194),
    (140, 86, 75),
    (188, 189, 34),
)

_TRAIL_CHUNKS = 6  # trails fade in this many steps of colour (one polyline each: cheap)
_ARROW_TIME = 0.5  # [s] an arrow shows where its velocity would carry the robot in this time
_ARROW_MAX = 1.0  # [m] arrows longer than this are clipped (h is unbounded far from the goal)
_RESIDUAL_TOL = 1e-6  # [m] constraint residual above which a marker is drawn
_DEFAULT_LIDAR = (16, 3.0)  # rays, range [m] drawn when the scenario's observation has no lidar


def robot_colors(n: int) -> list[Color]:
    """``n`` distinct robot colours: a fixed palette, then evenly spaced hues."""
    if n <= len(_ROBOT_COLORS):
        return list(_ROBOT_COLORS[:n])
    out = []
    for i in range(n):
        r, g, b = colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.72, 0.86)
        out.append((int(255 * r), int(255 * g), int(255 * b)))
    return out


def _blend(c: Color, bg: Color, a: float) -> Color:
    return (
        round(a * c[0] + (1 - a) * bg[0]),
        round(a * c[1] + (1 - a) * bg[1]),
        round(a * c[2] + (1 - a) * bg[2]),
    )


def _darker(c: Color, f: float = 0.6) -> Color:
    return (int(c[0] * f), int(c[1] * f), int(c[2] * f))


def _mark(
    pg: Any, surf: Any, color: Color, p: np.ndarray, arm: float, width: int, *, diagonal: bool
) -> None:
    """A ``+`` (or, ``diagonal``, an ``×``) of half-size ``arm`` [px] centred on pixel point ``p``."""
    a = np.array([arm, arm]) if diagonal else np.array([arm, 0.0])
    b = np.array([arm, -arm]) if diagonal else np.array([0.0, arm])
    pg.draw.line(surf, color, p - a, p + a, width)
    pg.draw.line(surf, color, p - b, p + b, width)


def check_overlays(overlays: str | Iterable[str] | None) -> frozenset[str]:
    """Overlay names as a set: ``None`` → the defaults, ``"all"``, ``"none"``, or names from :data:`OVERLAYS`."""
    if overlays is None:
        return frozenset(DEFAULT_OVERLAYS)
    if isinstance(overlays, str):
        if overlays == "all":
            return frozenset(OVERLAYS)
        if overlays == "none":
            return frozenset()
        overlays = [s for s in overlays.replace(",", " ").split() if s]
    names = list(overlays)
    bad = [o for o in names if o not in OVERLAYS]
    if bad:
        raise RenderError(
            f"overlays: unknown overlay(s) {bad}; expected names from {list(OVERLAYS)}, 'all' or 'none'"
        )
    return frozenset(names)


def _rounded_outline(vertices: np.ndarray, radius: float, step: float = math.pi / 10) -> np.ndarray:
    """Boundary (K, 2) of a convex polygon (or capsule axis, 2 vertices) grown by ``radius``.

    ``vertices`` are counter-clockwise; each corner becomes an arc between the outward
    normals of its two edges — the exact shape of a rounded pymunk ``Poly`` / ``Segment``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if radius <= 0.0:
        return v.copy()
    n = len(v)
    out = []
    for k in range(n):
        e_in = v[k] - v[k - 1]
        e_out = v[(k + 1) % n] - v[k]
        a0 = math.atan2(
            -e_in[0], e_in[1]
        )  # outward normal of the incoming edge (right perpendicular)
        a1 = math.atan2(-e_out[0], e_out[1])
        span = (a1 - a0) % (2 * math.pi)
        m = max(1, math.ceil(span / step))
        for j in range(m + 1):
            a = a0 + span * j / m
            out.append((v[k, 0] + radius * math.cos(a), v[k, 1] + radius * math.sin(a)))
    return np.asarray(out)


class _Shape:
    """One convex pymunk part ready to draw: a circle, or a filled outline polygon (world, rest pose)."""

    __slots__ = ("center", "element", "kind", "outline", "radius")

    def __init__(self, shape: Any, element: int) -> None:
        # duck-typed on pymunk's Circle / Segment / Poly, so this layer never imports pymunk
        # (the world is the only place that does)
        self.element = element
        self.radius = float(shape.radius)
        if hasattr(shape, "get_vertices"):
            axis = np.array([tuple(p) for p in shape.get_vertices()], dtype=np.float64)
        elif hasattr(shape, "a") and hasattr(shape, "b"):
            axis = np.array([tuple(shape.a), tuple(shape.b)], dtype=np.float64)
        else:
            self.kind = "circle"
            self.center = np.array(tuple(shape.offset), dtype=np.float64)
            self.outline = None
            return
        self.kind = "outline"
        self.center = None
        self.outline = _rounded_outline(axis, self.radius)


class Renderer:
    """Draws one row of a :class:`~formation_env.envs.core.FormationCore`'s state.

    Args:
        core: the env core (scenario, world, config).
        mode: ``"rgb_array"`` (:meth:`render` returns a frame) or ``"human"`` (a pygame
            window at ``fps``; :meth:`render` returns ``None``).
        size: (width, height) [px]; default ``config.render.size`` (512 × 512 unless set).
        overlays: names from :data:`OVERLAYS`, ``"all"``, ``"none"`` or ``None`` (the defaults,
            :data:`DEFAULT_OVERLAYS`).
        trail_length: how many past rendered positions each robot's fading trail keeps (0: none).
        bounds: (xmin, ymin, xmax, ymax) [m] the base view must show; default
            ``config.render.bounds``, else :func:`~formation_env.render.scene_bounds`.
        camera: ``"follow"``, ``"fixed"`` or ``"reach"`` (see :mod:`~formation_env.render.camera`);
            default ``config.render.camera``. ``self.camera`` is the view of the last frame.
        fps: frames per second of the ``human`` window; default ``config.render.fps``.
        row: which batch row of the state to draw.
        heatmap_cell: the φ_ext grid's cell size [px]; default 2 for a static field (computed
            once), 4 when obstacles or the goal move (recomputed every frame).

    Frames are ``uint8`` arrays (H, W, 3) with world y up. Missing pygame raises
    :class:`~formation_env.render.MissingDependencyError`. ``human`` mode without a display
    warns once (:class:`~formation_env.render.HeadlessDisplayWarning`) and keeps drawing
    offscreen, as Gymnasium's environments do; ``SDL_VIDEODRIVER=dummy`` is honoured.
    """

    def __init__(
        self,
        core: Any,
        mode: str = "rgb_array",
        *,
        size: Sequence[int] | None = None,
        overlays: str | Iterable[str] | None = None,
        trail_length: int = 60,
        bounds: Sequence[float] | None = None,
        fps: float | None = None,
        row: int = 0,
        heatmap_cell: int | None = None,
        camera: str | None = None,
    ) -> None:
        if mode not in RENDER_MODES:
            raise RenderError(f"mode: expected one of {list(RENDER_MODES)}, got {mode!r}")
        size = check_size(size if size is not None else core.config.render.size)
        self.overlays = check_overlays(overlays)
        if isinstance(trail_length, bool) or not isinstance(trail_length, int) or trail_length < 0:
            raise RenderError(
                f"trail_length: expected a non-negative integer, got {trail_length!r}"
            )
        fps = core.config.render.fps if fps is None else fps
        if (
            isinstance(fps, bool)
            or not isinstance(fps, int | float)
            or not (math.isfinite(fps) and fps > 0)
        ):
            raise RenderError(f"fps: expected a positive number of frames per second, got {fps!r}")
        if isinstance(row, bool) or not isinstance(row, int) or not 0 <= row < core.num_envs:
            raise RenderError(f"row: expected a batch row in [0, {core.num_envs}), got {row!r}")
        if heatmap_cell is not None and (
            isinstance(heatmap_cell, bool) or not isinstance(heatmap_cell, int) or heatmap_cell < 1
        ):
            raise RenderError(
                f"heatmap_cell: expected a positive integer (pixels), got {heatmap_cell!r}"
            )
        self.pg = _backend.load_pygame()
        self.core = core
        self.mode = mode
        self.fps = float(fps)
        self.row = row
        self.trail_length = trail_length
        self.camera_mode = check_camera_mode(
            core.config.render.camera if camera is None else camera, "camera"
        )
        if bounds is not None:
            Camera(tuple(bounds), size)  # the same checks and errors as before
        #: the view frames start from; ``camera`` differs from it only while following
        self.base_camera = camera_for(core, size, mode=self.camera_mode, bounds=bounds)
        self.camera = self.base_camera
        self.field: FieldMap | None = (
            FieldMap(core, self.camera, heatmap_cell)
            if self.overlays & {"heatmap", "contours"}
            else None
        )
        self._base_field = self.field
        self._legend: Any = None
        self._prepare_scene()
        pg = self.pg
        self._surface = pg.Surface(self.camera.size)
        self._planes = self._byte_planes(self._surface)
        self._static: Any = None
        self._static_key: bytes | None = None
        self.static_builds = 0  # how often the cached background was (re)drawn
        self._trails: list[deque] = [
            deque(maxlen=max(trail_length, 1)) for _ in range(self.num_robots)
        ]
        self._last_step = -1
        px = min(self.camera.size)
        self._font = pg.font.Font(None, max(13, min(22, px // 30)))
        self._text_cache: dict[str, Any] = {}
        self._window: Any = None
        self._clock: Any = None
        if mode == "human":
            self._window = _backend.open_window(
                pg, self.camera.size, f"formation_env: {core.config.name}"
            )
            self._clock = pg.time.Clock()

    # ------------------------------------------------------------------ set-up
    @property
    def num_robots(self) -> int:
        return int(self.core.num_robots)

    def _prepare_scene(self) -> None:
        """Everything fixed for the renderer's life: shapes, constraint drawing lists, colours."""
        core = self.core
        world = core.world
        sc = core.scenario
        moving_elements = {e for e, el in enumerate(world.elements) if el.motion.moving}
        shapes = world.part_shapes(self.row)
        self._layout_drawn = self._layout_seed()
        elem = np.asarray(world.part_element)
        self._static_shapes: list[_Shape] = []
        self._moving_shapes: list[tuple[int, _Shape]] = []  # (part index, shape)
        for p, shape in enumerate(shapes):
            s = _Shape(shape, int(elem[p]))
            if s.element in moving_elements:
                self._moving_shapes.append((p, s))
            else:
                self._static_shapes.append(s)
        self._mover_paths: list[np.ndarray] = []
        horizon = core.config.episode.max_cycles * core.config.law.dt
        ts = np.linspace(0.0, horizon, 240)
        for e in sorted(moving_elements):
            el = world.elements[e]
            self._mover_paths.append(el.anchor + el.motion.displacement(ts, el.anchor))
        self._goal_path = sc.trajectory.position(ts) if sc.trajectory is not None else None
        self.colors = robot_colors(self.num_robots)
        # trail chunks fade from old (faint) to new
        self._trail_colors = [
            [
                _blend(c, BACKGROUND, 0.25 + 0.6 * (k + 1) / _TRAIL_CHUNKS)
                for k in range(_TRAIL_CHUNKS)
            ]
            for c in self.colors
        ]
        self._chunk_bounds: dict[int, list[int]] = {}
        self._radius = np.asarray(sc.radius, dtype=np.float64)
        # constraints, by how they are drawn
        towing = {
            (c.follower, c.target) for c in sc.model.velocity if isinstance(c, TowingConstraint)
        }
        tow_pairs = {frozenset(p) for p in towing}
        bars: set[tuple[int, int]] = set()
        for c in sc.model.holonomic:
            if isinstance(c, DistanceConstraint | RelativePositionConstraint):
                pair = (min(c.i, c.j), max(c.i, c.j))
                if frozenset(pair) not in tow_pairs:
                    bars.add(pair)
            elif isinstance(c, RigidConstraint):
                bars.update((int(min(a, b)), int(max(a, b))) for a, b in c.pairs)
        self._bars = np.array(sorted(bars), dtype=np.intp).reshape(-1, 2)
        self._towing = sorted(towing)  # (follower, leader)
        self._pursuit = [
            (c.follower, c.target)
            for c in sc.model.velocity
            if isinstance(c, PursuitConstraint) and not isinstance(c, TowingConstraint)
        ]
        self._circles = [c for c in sc.model.holonomic if isinstance(c, CircleConstraint)]
        self._pins = [c for c in sc.model.holonomic if isinstance(c, PinConstraint)]
        self._lines = [c for c in sc.model.holonomic if isinstance(c, LineConstraint)]
        self._formation = sc.has_formation_field
        self._edges = np.asarray(sc.edges, dtype=np.intp).reshape(-1, 2)
        self._attracted = np.flatnonzero(np.asarray(sc.goal_robots) > 0)
        lid = core.config.observation.lidar
        self._lidar = (
            (lid.rays, lid.range, min(lid.fov, 2 * math.pi), lid.include_robots)
            if lid.rays > 0
            else (_DEFAULT_LIDAR[0], _DEFAULT_LIDAR[1], 2 * math.pi, False)
        )

    # ------------------------------------------------------------------ public API
    def reset(self) -> None:
        """Start a new episode: clear trails and the heat map's colour scale."""
        for tr in self._trails:
            tr.clear()
        self._last_step = -1
        for field in {id(f): f for f in (self.field, self._base_field) if f is not None}.values():
            field.reset()

    def render(self, state: Any, last: Mapping[str, Any] | None = None) -> np.ndarray | None:
        """Draw ``state``; return the frame (``rgb_array``) or show it and return ``None`` (``human``).

        ``last`` is ``{"out": StepOutput, "actions": (B, N, A)}`` of the step that produced
        ``state`` (or empty after a reset): it feeds the collision markers and the text panel.
        """
        surface = self.draw(state, last)
        if self.mode == "human":
            self._show(surface)
            return None
        return self._to_array(surface)

    def frame(self, state: Any, last: Mapping[str, Any] | None = None) -> np.ndarray:
        """Draw ``state`` and return the frame (H, W, 3) uint8, in any mode (no window update)."""
        return self._to_array(self.draw(state, last))

    def close(self) -> None:
        """Close the window (``human``); a closed renderer still draws frames."""
        if self._window is not None:
            self.pg.display.quit()
            self._window = None

    # ------------------------------------------------------------------ output
    def _to_array(self, surface: Any) -> np.ndarray:
        """The surface as a fresh (H, W, 3) uint8 array.

        A 32-bit surface is read through its pixel buffer, one colour plane at a time —
        about 3× faster than ``pygame.image.tobytes`` — else through ``tobytes``.
        """
        w, h = self.camera.size
        planes = self._planes
        if planes is None:
            buf = self.pg.image.tobytes(surface, "RGB")
            return np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3).copy()
        out = np.empty((h, w, 3), dtype=np.uint8)
        proxy = surface.get_buffer()  # locks the surface until released below
        try:
            raw = np.frombuffer(proxy, dtype=np.uint8).reshape(h, surface.get_pitch())
            px = raw[:, : 4 * w].reshape(h, w, 4)
            for c, byte in enumerate(planes):
                out[..., c] = px[..., byte]
            del raw, px
        finally:
            del proxy
        return out

    def _byte_planes(self, surface: Any) -> tuple[int, int, int] | None:
        """Byte offsets of R, G, B within a 32-bit pixel, or None if the format is not byte-aligned."""
        if surface.get_bitsize() != 32:
            return None
        shifts = surface.get_shifts()[:3]
        if any(sh % 8 for sh in shifts):
            return None
        little = sys.byteorder == "little"
        return tuple(sh // 8 if little else 3 - sh // 8 for sh in shifts)  # type: ignore[return-value]

    def _show(self, surface: Any) -> None:
        pg = self.pg
        if self._window is None:
            return
        for event in pg.event.get():
            if (
                event.type == pg.QUIT
            ):  # the user closed the window: stop showing, keep the episode going
                self.close()
                return
        self._window.blit(surface, (0, 0))
        pg.display.flip()
        self._clock.tick(self.fps)

    # ------------------------------------------------------------------ drawing
    def _px(self, xy: np.ndarray) -> np.ndarray:
        return self.camera.to_pixels(xy)

    def draw(self, state: Any, last: Mapping[str, Any] | None = None) -> Any:
        """Draw ``state`` onto the renderer's offscreen pygame ``Surface`` and return it."""
        core = self.core
        b = self.row
        law = state.law
        t = float(law.t[b])
        pos = np.asarray(law.pos[b], dtype=np.float64)
        heading = np.asarray(law.heading[b], dtype=np.float64)
        goal_now = np.asarray(core.scenario.goal_position(state.goal, law.t)[b], dtype=np.float64)
        out = (last or {}).get("out")
        step = int(state.steps[b])
        if step < self._last_step:  # a new episode that nobody announced with reset()
            self.reset()
        if self.trail_length and step != self._last_step:  # the same step drawn twice adds no point
            for i in range(self.num_robots):
                self._trails[i].append(pos[i].copy())
        self._last_step = step
        if self.camera_mode == "follow":
            self._use_camera(follow_view(self.base_camera, pos, self._radius))

        surf = self._surface
        surf.blit(self._background(goal_now, t), (0, 0))
        self._draw_moving_obstacles(surf, t)
        self._draw_goal(surf, state, goal_now)
        if self.trail_length:
            self._draw_trails(surf)
        if self._formation:
            self._draw_formation(surf, state, pos)
        self._draw_constraints(surf, pos)
        if "lidar" in self.overlays:
            self._draw_lidar(surf, state)
        self._draw_robots(surf, pos, heading)
        if "span" in self.overlays:
            self._draw_arrows(surf, pos, np.asarray(state.h[b]), SPAN)
        if "velocity" in self.overlays:
            self._draw_arrows(surf, pos, np.asarray(law.vel[b]), VELOCITY)
        if "markers" in self.overlays:
            self._draw_markers(surf, pos, out)
        if "text" in self.overlays:
            self._draw_text(surf, state, out)
        if "legend" in self.overlays:
            self._draw_legend(surf)
        return surf

    def _layout_seed(self) -> int:
        """The drawn row's procedural layout seed (-1 for fixed obstacles)."""
        seeds = getattr(self.core, "layout_seeds", None)
        return -1 if seeds is None else int(seeds[self.row])

    def _draw_legend(self, surf: Any) -> None:
        """The legend of the markers, bottom right (skipped where the frame has no room)."""
        if self._legend is None:
            self._legend = _legend_surface(self)
        if self._legend is False:
            return
        w, h = self.camera.size
        surf.blit(self._legend, (w - self._legend.get_width() - 6, h - self._legend.get_height() - 6))

    def _use_camera(self, cam: Camera) -> None:
        """Draw from ``cam`` on: the background (and any heat map grid) follow the view."""
        if cam == self.camera:
            return
        self.camera = cam
        self._static_key = None  # the cached background was drawn for the old view
        if self._base_field is not None:
            if cam == self.base_camera:
                self.field = self._base_field
            else:
                old = self.field
                self.field = FieldMap(self.core, cam, self._base_field.cell)
                # keep the episode's colour scale, so colours do not jump as the view pans
                self.field._scale = old._scale

    def _background(self, goal_now: np.ndarray, t: float) -> Any:
        """The cached static layers; redrawn only when the field map's inputs change."""
        if self._layout_seed() != self._layout_drawn:  # a new procedural layout
            self._prepare_scene()
        key = b"" if self.field is None else self.field.key(goal_now, t)
        key += self._layout_drawn.to_bytes(8, "little", signed=True)
        if self._static is not None and key == self._static_key:
            return self._static
        pg = self.pg
        cam = self.camera
        surf = self._static if self._static is not None else pg.Surface(cam.size)
        if self.field is not None:
            u = self.field.normalised(goal_now, t)
            img = colorize(
                u,
                cam.size,
                self.field.cell,
                heatmap="heatmap" in self.overlays,
                contours="contours" in self.overlays,
                background=BACKGROUND,
            )
            surf.blit(pg.image.frombuffer(img.tobytes(), cam.size, "RGB"), (0, 0))
        else:
            surf.fill(BACKGROUND)
            self._draw_grid(surf)
        self._draw_static_scene(surf)
        self._static = surf
        self._static_key = key
        self.static_builds += 1
        return surf

    def _draw_grid(self, surf: Any) -> None:
        pg = self.pg
        cam = self.camera
        x0, y0, x1, y1 = cam.view
        spacing = 1.0 if cam.scale >= 18 else 5.0  # lines at least ~18 px apart
        w, h = cam.size
        for x in np.arange(math.ceil(x0 / spacing) * spacing, x1, spacing):
            c = cam.to_pixels(np.array([x, 0.0]))[0]
            pg.draw.line(surf, GRID, (c, 0), (c, h))
        for y in np.arange(math.ceil(y0 / spacing) * spacing, y1, spacing):
            r = cam.to_pixels(np.array([0.0, y]))[1]
            pg.draw.line(surf, GRID, (0, r), (w, r))
        # scale bar, bottom left: 1 m (or 5 m)
        bar = cam.length(spacing)
        y = h - 10
        pg.draw.line(surf, TEXT, (10, y), (10 + bar, y), 2)
        pg.draw.line(surf, TEXT, (10, y - 4), (10, y + 4))
        pg.draw.line(surf, TEXT, (10 + bar, y - 4), (10 + bar, y + 4))
        label = self._font.render(f"{spacing:g} m", True, TEXT)
        surf.blit(label, (14 + bar, y - label.get_height() // 2))

    def _draw_static_scene(self, surf: Any) -> None:
        pg = self.pg
        cam = self.camera
        cfg = self.core.config
        if cfg.goal.type == "region":
            r = cfg.goal.region
            a = cam.to_pixels(np.array([r[0], r[3]]))
            c = cam.to_pixels(np.array([r[2], r[1]]))
            rect = pg.Rect(int(a[0]), int(a[1]), max(1, int(c[0] - a[0])), max(1, int(c[1] - a[1])))
            pg.draw.rect(surf, GOAL_REGION, rect)
            pg.draw.rect(surf, GOAL, rect, 1)
        if self._goal_path is not None:
            self._dashed(surf, GOAL_PATH, cam.to_pixels(self._goal_path), 2)
        for path in self._mover_paths:
            self._dashed(surf, MOVING_PATH, cam.to_pixels(path), 1)
        seen = set()
        for c in self._circles:  # eq. (20): robots held on a circle
            key = (tuple(np.round(c.center, 9)), round(float(c.radius), 9))
            if key in seen:
                continue
            seen.add(key)
            ctr = cam.to_pixels(c.center)
            pg.draw.aacircle(surf, CIRCLE_CON, ctr, cam.length(c.radius), 2)
            _mark(pg, surf, CIRCLE_CON, ctr, 4.0, 1, diagonal=False)
        x0, y0, x1, y1 = cam.view
        reach = math.hypot(x1 - x0, y1 - y0)
        for c in self._lines:
            a = cam.to_pixels(c.point - reach * c.direction)
            e = cam.to_pixels(c.point + reach * c.direction)
            pg.draw.aaline(surf, CIRCLE_CON, a, e)
        for c in self._pins:
            p = cam.to_pixels(c.point)
            _mark(pg, surf, BAR, p, 5.0, 2, diagonal=True)
        for s in self._static_shapes:
            self._draw_shape(surf, s, None, OBSTACLE, OBSTACLE_EDGE)

    def _draw_shape(
        self, surf: Any, s: _Shape, disp: np.ndarray | None, fill: Color, edge: Color
    ) -> None:
        pg = self.pg
        cam = self.camera
        if s.kind == "circle":
            ctr = cam.to_pixels(s.center if disp is None else s.center + disp)
            rad = cam.length(s.radius)
            pg.draw.circle(surf, fill, ctr, rad)
            pg.draw.aacircle(surf, edge, ctr, rad, 1)
            return
        pts = cam.to_pixels(s.outline if disp is None else s.outline + disp)
        if len(pts) >= 3:
            pg.draw.polygon(surf, fill, pts)
            pg.draw.aalines(surf, edge, True, pts)
        else:
            pg.draw.line(surf, fill, pts[0], pts[1], 1)

    def _dashed(
        self, surf: Any, color: Color, pts: np.ndarray, width: int, dash: float = 8.0
    ) -> None:
        """A dashed polyline through pixel points (K, 2): dashes of ``dash`` pixels."""
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        if arc[-1] <= 0:
            return
        s = np.arange(0.0, arc[-1], dash)
        xy = np.stack([np.interp(s, arc, pts[:, 0]), np.interp(s, arc, pts[:, 1])], axis=-1)
        for k in range(0, len(xy) - 1, 2):
            self.pg.draw.line(surf, color, xy[k], xy[k + 1], width)

    def _draw_moving_obstacles(self, surf: Any, t: float) -> None:
        if not self._moving_shapes:
            return
        disp = self.core.world.part_displacement(t)
        for p, s in self._moving_shapes:
            d = None if disp is None else disp[self.row, p]
            self._draw_shape(surf, s, d, MOVING, MOVING_EDGE)

    def _draw_goal(self, surf: Any, state: Any, goal_now: np.ndarray) -> None:
        pg = self.pg
        cam = self.camera
        cfg = self.core.config
        g = cam.to_pixels(goal_now)
        tol = cam.length(cfg.goal.tolerance)
        if cfg.goal.target == "centroid":
            pg.draw.aacircle(surf, GOAL, g, max(tol, 3.0), 2)
        arm = max(6.0, 0.6 * tol)
        _mark(pg, surf, GOAL, g, arm, 2, diagonal=False)
        if cfg.goal.target != "slots":
            return
        targets = cam.to_pixels(np.asarray(self.core.targets(state)[self.row]))
        arm = max(3.0, 0.7 * cam.length(float(np.mean(self._radius))))
        for i in self._attracted:
            c = _blend(self.colors[i], BACKGROUND, 0.8)
            p = targets[i]
            _mark(pg, surf, c, p, arm, 2, diagonal=True)

    def _draw_trails(self, surf: Any) -> None:
        pg = self.pg
        for i, trail in enumerate(self._trails):
            k = len(trail)
            if k < 2:
                continue
            pts = self.camera.to_pixels(np.asarray(trail))
            bounds = self._chunk_bounds.get(k)
            if bounds is None:
                bounds = np.linspace(0, k - 1, _TRAIL_CHUNKS + 1).round().astype(int).tolist()
                self._chunk_bounds[k] = bounds
            colors = self._trail_colors[i]
            for c in range(_TRAIL_CHUNKS):
                lo, hi = bounds[c], bounds[c + 1]
                if hi > lo:
                    pg.draw.lines(surf, colors[c], False, pts[lo : hi + 1], 2)

    def _draw_formation(self, surf: Any, state: Any, pos: np.ndarray) -> None:
        """Formation graph: edges by strain (actual vs slot offset), desired shape around the centroid."""
        pg = self.pg
        cam = self.camera
        slots = np.asarray(self.core.scenario.slots) + np.asarray(state.shift[self.row])
        px = cam.to_pixels(pos)
        if len(self._edges):
            i, j = self._edges[:, 0], self._edges[:, 1]
            want = slots[j] - slots[i]
            have = pos[j] - pos[i]
            strain = np.linalg.norm(have - want, axis=-1) / np.maximum(
                np.linalg.norm(want, axis=-1), 1e-9
            )
            mix = np.clip(strain / 0.5, 0.0, 1.0)
            for e in range(len(i)):
                m = float(mix[e])
                col = _blend(EDGE_BAD, EDGE_OK, m)
                pg.draw.aaline(surf, col, px[i[e]], px[j[e]])
        template = pos.mean(axis=0) + (slots - slots.mean(axis=0))
        tp = cam.to_pixels(template)
        r = cam.length(self._radius)
        for k in range(len(tp)):
            pg.draw.aacircle(surf, TEMPLATE, tp[k], max(float(r[k]), 2.0), 1)

    def _draw_constraints(self, surf: Any, pos: np.ndarray) -> None:
        pg = self.pg
        cam = self.camera
        px = cam.to_pixels(pos)
        rmin = float(np.min(cam.length(self._radius)))
        width = max(2, round(0.35 * rmin))
        for c in self._circles:
            pg.draw.aaline(surf, CIRCLE_CON, cam.to_pixels(c.center), px[c.robot])
        for c in self._pins:
            pg.draw.aaline(surf, BAR, cam.to_pixels(c.point), px[c.robot])
        for a, b in self._bars:
            pg.draw.line(surf, BAR, px[a], px[b], width)
        for f, lead in self._towing:
            pg.draw.line(surf, TOWING, px[f], px[lead], width)
            # the hitch: a chevron on the bar pointing from the trailer to its leader
            d = px[lead] - px[f]
            n = float(np.hypot(*d))
            if n > 1e-9:
                u = d / n
                v = np.array([-u[1], u[0]])
                tip = px[f] + u * min(0.5 * n, rmin + 2 * width + 4)
                size = 2.0 * width + 2
                pg.draw.polygon(
                    surf, TOWING, [tip, tip - u * size + v * size, tip - u * size - v * size]
                )
        for f, tgt in self._pursuit:
            self._dashed(surf, PURSUIT, np.stack([px[f], px[tgt]]), 1, 5.0)

    def _draw_lidar(self, surf: Any, state: Any) -> None:
        pg = self.pg
        rays, rng, fov, with_robots = self._lidar
        law = state.law
        hits = self.core.world.lidar(law.pos, law.heading, law.t, rays, rng, fov, with_robots)[
            self.row
        ]
        if fov >= 2 * math.pi - 1e-12:
            offsets = 2 * np.pi * np.arange(rays) / rays
        elif rays == 1:
            offsets = np.zeros(1)
        else:
            offsets = -0.5 * fov + fov * np.arange(rays) / (rays - 1)
        pos = np.asarray(law.pos[self.row])
        ang = (
            np.asarray(law.heading[self.row])[:, None] + offsets
        )  # (N, K), the world's ray directions
        ends = pos[:, None, :] + (hits * rng)[..., None] * np.stack([np.cos(ang), np.sin(ang)], -1)
        o = self.camera.to_pixels(pos)
        e = self.camera.to_pixels(ends)
        hit = hits < 1.0
        for i in range(len(o)):
            # one polyline per robot and colour, out and back along each ray: few draw calls; not
            # anti-aliased, because AA costs ~4x per pixel and hundreds of rays would dominate the frame
            for sel, color in ((~hit[i], LIDAR_MISS), (hit[i], LIDAR_HIT)):
                k = int(sel.sum())
                if k == 0:
                    continue
                star = np.empty((2 * k + 1, 2))
                star[0::2] = o[i]
                star[1::2] = e[i, sel]
                pg.draw.lines(surf, color, False, star)
            for p in e[i, hit[i]]:
                pg.draw.circle(surf, ALERT, p, 2)

    def _draw_robots(self, surf: Any, pos: np.ndarray, heading: np.ndarray) -> None:
        pg = self.pg
        px = self.camera.to_pixels(pos)
        rad = self.camera.length(self._radius)
        cos, sin = np.cos(heading), np.sin(heading)
        for i in range(len(px)):
            r = max(float(rad[i]), 2.0)
            c = px[i]
            pg.draw.circle(surf, self.colors[i], c, r)
            pg.draw.aacircle(surf, _darker(self.colors[i]), c, r, 1)
            tip = c + r * np.array([cos[i], -sin[i]])  # pixel rows grow down: world y flips
            pg.draw.line(surf, HEADING, c, tip, max(1, round(r / 4)))

    def _draw_arrows(self, surf: Any, pos: np.ndarray, vec: np.ndarray, color: Color) -> None:
        pg = self.pg
        cam = self.camera
        d = vec * _ARROW_TIME
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        d = d * np.minimum(1.0, _ARROW_MAX / np.maximum(n, 1e-12))
        a = cam.to_pixels(pos)
        e = cam.to_pixels(pos + d)
        for i in range(len(a)):
            v = e[i] - a[i]
            ln = float(np.hypot(*v))
            if ln < 1.0:
                continue
            u = v / ln
            w = np.array([-u[1], u[0]])
            head = min(7.0, 0.45 * ln)
            pg.draw.line(surf, color, a[i], e[i] - u * head * 0.5, 2)
            pg.draw.polygon(
                surf,
                color,
                [e[i], e[i] - u * head + w * head * 0.5, e[i] - u * head - w * head * 0.5],
            )

    def _draw_markers(self, surf: Any, pos: np.ndarray, out: Any) -> None:
        """Red rings on robots that collided this step, red crosses on robots of a violated constraint."""
        pg = self.pg
        cam = self.camera
        px = cam.to_pixels(pos)
        rad = cam.length(self._radius)
        if out is not None:
            hit = np.flatnonzero(np.asarray(out.collisions)[self.row] > 0)
            for i in hit:
                pg.draw.circle(surf, ALERT, px[i], max(float(rad[i]) * 1.7, 6.0), 2)
        bad: set[int] = set()
        p = pos[None]
        for c in self.core.scenario.model.holonomic:
            if np.max(np.abs(c.residual(p))) > _RESIDUAL_TOL:
                bad.update(int(r) for r in c.robots)
        for i in bad:
            s = max(float(rad[i]) * 1.2, 5.0)
            _mark(pg, surf, ALERT, px[i], s, 2, diagonal=True)

    def _text(self, s: str) -> Any:
        surf = self._text_cache.get(s)
        if surf is None:
            if len(self._text_cache) > 256:
                self._text_cache.clear()
            surf = self._font.render(s, True, TEXT)
            self._text_cache[s] = surf
        return surf

    def _draw_text(self, surf: Any, state: Any, out: Any) -> None:
        b = self.row
        lines = [
            f"{self.core.config.name}   step {int(state.steps[b])}   t = {float(state.law.t[b]):.2f} s",
            f"return {float(state.episode_return[b]):+.2f}   success {'yes' if bool(state.success[b]) else 'no'}",
        ]
        if out is not None:
            lines.append(
                f"collisions {int(np.sum(np.asarray(out.collisions)[b]))}   "
                f"|c| {float(out.holonomic_residual[b]):.1e}   "
                f"|c'| {float(out.velocity_residual[b]):.1e}"
            )
        rendered = [self._text(s) for s in lines]
        w = max(r.get_width() for r in rendered) + 12
        h = sum(r.get_height() for r in rendered) + 8
        panel = self.pg.Surface((w, h), self.pg.SRCALPHA)
        panel.fill((255, 255, 255, 210))
        surf.blit(panel, (6, 6))
        y = 10
        for r in rendered:
            surf.blit(r, (12, y))
            y += r.get_height()


# ----------------------------------------------------------------------------- legend

#: the legend fits when its panel takes at most this share of the frame's width and height
_LEGEND_ROOM = 0.45


def _legend_entries(r: Renderer) -> list[tuple[str, str]]:
    """(symbol, label) rows for what ``r`` draws: symbol names understood by :func:`_legend_symbol`."""
    cfg = r.core.config
    rows = [("goal", "goal")]
    if cfg.goal.target == "slots" and len(r._attracted):
        rows.append(("slot", "slot target (robot's colour)"))
    if r._formation:
        rows.append(("template", "desired shape"))
    if "span" in r.overlays:
        rows.append(("span", "span direction h"))
    if "velocity" in r.overlays:
        rows.append(("velocity", "velocity"))
    if "markers" in r.overlays:
        rows.append(("collision", "collision this step"))
        if r.core.scenario.model.holonomic:
            rows.append(("violated", "constraint violated"))
    if "text" in r.overlays:
        rows.append(("|c|", "holonomic residual"))
        rows.append(("|c'|", "velocity residual"))
    return rows


def _legend_symbol(r: Renderer, surf: Any, kind: str, c: np.ndarray, size: float) -> None:
    """Draw the legend's symbol ``kind`` centred on pixel point ``c``, as the frame draws it."""
    pg = r.pg
    a = 0.42 * size
    if kind == "goal":
        _mark(pg, surf, GOAL, c, a, 2, diagonal=False)
    elif kind == "slot":
        _mark(pg, surf, _blend(r.colors[int(r._attracted[0])], BACKGROUND, 0.8), c, 0.8 * a, 2, diagonal=True)
    elif kind == "template":
        pg.draw.aacircle(surf, TEMPLATE, c, a, 1)
    elif kind in ("span", "velocity"):
        color = SPAN if kind == "span" else VELOCITY
        tip = c + np.array([a, 0.0])
        pg.draw.line(surf, color, c - np.array([a, 0.0]), tip - np.array([2.0, 0.0]), 2)
        pg.draw.polygon(surf, color, [tip, tip + np.array([-5.0, 3.0]), tip + np.array([-5.0, -3.0])])
    elif kind == "collision":
        pg.draw.circle(surf, ALERT, c, a, 2)
    elif kind == "violated":
        _mark(pg, surf, ALERT, c, 0.8 * a, 2, diagonal=True)
    else:  # a text symbol: the text panel's |c| and |c'|
        label = r._text(kind)
        surf.blit(label, (c[0] - label.get_width() / 2, c[1] - label.get_height() / 2))


def _legend_surface(r: Renderer) -> Any:
    """The legend panel (built once per renderer), or ``False`` when the frame has no room."""
    pg = r.pg
    rows = _legend_entries(r)
    labels = [r._text(text) for _, text in rows]
    line = max(16, r._font.get_linesize())
    sym = max(22, int(1.4 * line))  # symbol column: room for "|c'|" in the panel's font
    w = 8 + sym + 6 + max(s.get_width() for s in labels) + 8
    h = 6 + line * len(rows) + 6
    fw, fh = r.camera.size
    if w > _LEGEND_ROOM * fw or h > _LEGEND_ROOM * fh:
        return False
    panel = pg.Surface((w, h), pg.SRCALPHA)
    panel.fill((255, 255, 255, 210))
    for k, ((kind, _), label) in enumerate(zip(rows, labels)):
        y = 6 + k * line
        _legend_symbol(r, panel, kind, np.array([8 + sym / 2, y + line / 2]), float(line))
        panel.blit(label, (8 + sym + 6, y + (line - label.get_height()) // 2))
    return panel


def attach_renderer(env: Any, **options: Any) -> Renderer:
    """Give ``env`` a :class:`Renderer` built with ``options`` (size, overlays, trail_length, ...).

    ``env`` is a :class:`~formation_env.FormationParallelEnv` (or a Gymnasium / PettingZoo
    wrapper around one, or the centralised Gymnasium env) with a ``render_mode``; its
    ``render()`` then uses this renderer instead of the default one, and the env keeps the
    options to rebuild it the same way after unpickling. Returns the renderer.
    """
    par = _parallel(env)
    if par.render_mode is None:
        raise RenderError(
            "attach_renderer: the env has no render_mode; create it with render_mode='rgb_array' or 'human'"
        )
    renderer = Renderer(par.core, mode=par.render_mode, **options)
    if par._renderer is not None:
        par._renderer.close()
    par._renderer = renderer
    par._renderer_options = dict(options)
    return renderer


def _is_renderable(env: Any) -> bool:
    """Duck-typed: a formation env that renders one core row (``core``, ``core_state``, a renderer slot)."""
    return all(hasattr(env, a) for a in ("core", "core_state", "_renderer", "render_mode"))


def _parallel(env: Any) -> Any:
    """The :class:`~formation_env.FormationParallelEnv` inside ``env`` (wrappers, AEC, Gymnasium).

    Found by what it has, not by its class, so this layer imports nothing from the envs above it.
    """
    seen = 0
    cur = env
    while not _is_renderable(cur) and seen < 32:
        nxt = (
            getattr(cur, "parallel_env", None)
            or getattr(cur, "env", None)
            or getattr(cur, "unwrapped", None)
        )
        if nxt is None or nxt is cur:
            break
        cur = nxt
        seen += 1
    if not _is_renderable(cur):
        raise RenderError(
            f"expected a formation_env environment (parallel, AEC or Gymnasium), got {type(env).__name__}"
        )
    return cur
