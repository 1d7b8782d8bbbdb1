"""Procedural obstacle layouts: a new set of obstacles for every episode, drawn from its seed.

A scenario with ``layout: {kind: procedural, ...}`` (:class:`~formation_env.config.LayoutConfig`)
gets, at every reset of a batch row, a *layout seed* drawn from that episode's generator and
the obstacles :meth:`LayoutGenerator.generate` makes from it. The scenario's fixed
``obstacles`` and the arena's walls are part of every layout.

Layout seeds and the held-out split. ``split: heldout`` draws odd layout seeds, ``split:
train`` even ones (:func:`draw_layout_seed`), so no layout a training run can meet is ever one
an evaluation meets. ``formation_env.agents.train`` trains on ``split: train`` and evaluates
(and saves the model's config) with ``split: heldout``, the schema's default.

The generator works in the frame of the line from the spawn centre S to the goal G (length
D, unit direction u, normal n = u turned by +90°). Obstacle families, each with a count drawn
uniformly from ``count: [min, max]`` and multiplied by ``density`` (rounded stochastically):

* **traps** (``traps``): U (a back wall and two arms), L (a back wall and one arm, on a random
  side) or V (two arms meeting at the back). The back wall's centre sits on the line at
  ``along`` · D (a fraction drawn in that range) shifted by ``across`` metres along n; the
  opening faces the spawn, turned by up to ±``orientation`` rad; ``width`` is the opening's
  width, ``depth`` the arms' length, ``thickness`` the walls' thickness. The pure law walks
  into the pocket and stalls there (goal attraction and wall repulsion balance).
* **pillars** (``pillars``): circles of radius in ``radius``, centres uniform over the arena
  between ``along`` · D (measured along u) and at least their radius + 0.1 m inside it.
* **walls** (``walls``): a wall across the whole arena at ``along`` · D, tilted by up to
  ±``angle`` rad from perpendicular to u, with one gap of width in ``gap`` at a uniform place.

Guarantees, for every layout: no obstacle comes within ``keepout`` (plus the robot radius) of
any position a robot can spawn at (the spawn's slots, centre jitter and per-robot jitter) or
of any goal slot (plus the goal tolerance); and a free path leads from S to G. The path is
checked on a grid of ``check_resolution`` cells, free where the distance to every obstacle
(the world's own distance field, :func:`formation_env.world.fast.part_distances`) exceeds
``path_clearance`` + half a cell diagonal, so a path through free cell centres keeps a robot
of radius ``path_clearance`` clear of every obstacle. A candidate that fails is redrawn from
the same generator, up to ``max_attempts`` times; after that its obstacles are removed, last
drawn first, until the path is free (``Layout.dropped`` counts them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from formation_env import _jit
from formation_env.config import LayoutConfig, ScenarioConfig
from formation_env.envs.geodesic import block_capsules, grid_reachable
from formation_env.errors import ConfigError
from formation_env.world import ArenaWalls, CircleObstacle, ObstacleSpec, SegmentObstacle

__all__ = [
    "HELDOUT",
    "TRAIN",
    "Layout",
    "LayoutGenerator",
    "draw_layout_seed",
    "layout_split",
]

HELDOUT, TRAIN = "heldout", "train"
_SEED_HALF = 2**62  # layout seeds are 2·u + parity with u < 2^62, so they fit in an int64


def draw_layout_seed(rng: np.random.Generator, split: str) -> int:
    """A layout seed from ``rng``: odd for ``"heldout"``, even for ``"train"``."""
    if split not in (HELDOUT, TRAIN):
        raise ConfigError(f"layout.split: expected 'heldout' or 'train', got {split!r}")
    return 2 * int(rng.integers(0, _SEED_HALF)) + (1 if split == HELDOUT else 0)


def layout_split(seed: int) -> str:
    """Which split a layout seed belongs to (odd: held out)."""
    return HELDOUT if int(seed) % 2 else TRAIN


@dataclass(frozen=True)
class Layout:
    """One episode's procedural obstacles.

    ``specs`` are the drawn obstacles only (the fixed ones and the arena come on top);
    ``labels`` name each (``"trap_u"``, ``"pillar"``, ``"wall"``...; a trap or a wall of
    several segments repeats its label); ``attempts`` is how many candidates were drawn and
    ``dropped`` how many obstacles the fallback removed.
    """

    seed: int
    specs: tuple[ObstacleSpec, ...]
    labels: tuple[str, ...]
    attempts: int
    dropped: int


def _rot(v: np.ndarray, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _point_capsule(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from point p to the segment a–b (all (2,))."""
    ex, ey = float(b[0] - a[0]), float(b[1] - a[1])
    wx, wy = float(p[0] - a[0]), float(p[1] - a[1])
    len2 = ex * ex + ey * ey
    t = min(1.0, max(0.0, (wx * ex + wy * ey) / len2)) if len2 > 0 else 0.0
    return math.hypot(wx - t * ex, wy - t * ey)


def _capsule_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Distance (G, P) from points (G, 2) to capsules with axes a→b (P, 2) and radii r (P,)."""
    e = b - a
    len2 = np.sum(e * e, axis=-1)
    w = points[:, None, :] - a[None]
    t = np.clip(np.sum(w * e[None], axis=-1) / np.where(len2 > 0, len2, 1.0), 0.0, 1.0)
    q = w - t[..., None] * e[None]
    return np.sqrt(np.sum(q * q, axis=-1)) - r[None]


class LayoutGenerator:
    """Draws a scenario's procedural layouts (see the module docstring).

    Args:
        config: a scenario config with a ``layout`` section.
        slots: (N, 2) formation slots around the goal; spawn: (N, 2) nominal spawn positions;
        radius: (N,) robot radii (all from :class:`~formation_env.scenario.Scenario`).
        base: the fixed obstacle specs (the config's ``obstacles``), without the arena.
    """

    def __init__(
        self,
        config: ScenarioConfig,
        slots: np.ndarray,
        spawn: np.ndarray,
        radius: np.ndarray,
        base: Sequence[ObstacleSpec] = (),
    ) -> None:
        from formation_env.world.fast import PartTable, part_distances

        lay = config.layout
        if lay is None:
            raise ConfigError("layout: the scenario has no procedural layout")
        self.config: LayoutConfig = lay
        self.start = np.asarray(config.robots.spawn.center, dtype=np.float64)
        self.goal = np.asarray(config.goal.point, dtype=np.float64)
        d = self.goal - self.start
        self.length = float(np.hypot(*d))
        self.u = d / self.length
        self.n = np.array([-self.u[1], self.u[0]])
        rmax = float(np.max(radius))
        sp = config.robots.spawn
        # every spawn position lies within this distance of S: slots, centre and robot jitter
        reach = float(np.max(np.linalg.norm(spawn - self.start, axis=-1)))
        reach += math.hypot(*sp.center_jitter) + math.sqrt(2.0) * sp.jitter
        self.spawn_keepout = reach + rmax + lay.keepout
        goal_reach = float(np.max(np.linalg.norm(slots, axis=-1))) + config.goal.tolerance
        self.goal_keepout = goal_reach + rmax + lay.keepout
        self.arena = ArenaWalls(np.asarray(lay.arena, dtype=np.float64), lay.arena_thickness)
        self.base: tuple[ObstacleSpec, ...] = (*tuple(base), self.arena)
        self.clearance = lay.path_clearance if lay.path_clearance is not None else rmax + 0.05
        # the check grid: cell centres inside the arena
        res = lay.check_resolution
        x0, y0, x1, y1 = lay.arena
        self._res = res
        self._origin = np.array([x0 + 0.5 * res, y0 + 0.5 * res])
        w = max(1, int((x1 - x0) / res))
        h = max(1, int((y1 - y0) / res))
        if w * h > 1_000_000:
            raise ConfigError(
                f"layout.check_resolution: a {w}×{h} grid over the arena is too fine; use a coarser one"
            )
        xs = self._origin[0] + res * np.arange(w)
        ys = self._origin[1] + res * np.arange(h)
        self._shape = (h, w)
        self._points = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
        # free cells are this far from every obstacle: a path between cell centres then keeps
        # ``clearance`` (distance is 1-Lipschitz; a move is at most one cell diagonal long)
        self._threshold = self.clearance + 0.5 * math.sqrt(2.0) * res
        parts = [p for s in self.base for p in s.parts()]
        kinds = {"circle": 0, "segment": 1, "poly": 2}
        table = PartTable.build(
            [kinds[p.kind] for p in parts],
            [np.asarray(p.vertices, dtype=np.float64) for p in parts],
            [float(p.radius) for p in parts],
            list(range(len(parts))),
        )
        self._base_distance = (
            part_distances(table, self._points[None])[0].min(axis=-1, initial=np.inf)
        )
        self._start_cell = self._cell(self.start)
        self._goal_cell = self._cell(self.goal)
        base_free = (self._base_distance > self._threshold).reshape(1, h, w)
        if not grid_reachable(base_free, self._start_cell[None], self._goal_cell[None])[0]:
            raise ConfigError(
                "layout: no free path from the spawn to the goal even without procedural obstacles "
                f"(path clearance {self.clearance:g} m on a {res:g} m grid); move the spawn, the goal, "
                "the fixed obstacles or the arena walls apart"
            )

    # ------------------------------------------------------------------ grid helpers
    def _cell(self, p: np.ndarray) -> np.ndarray:
        h, w = self._shape
        j = int(np.clip(round((p[0] - self._origin[0]) / self._res), 0, w - 1))
        i = int(np.clip(round((p[1] - self._origin[1]) / self._res), 0, h - 1))
        return np.array([i, j], dtype=np.int64)

    def _flat(self, p: np.ndarray) -> int:
        i, j = self._cell(p)
        return int(i * self._shape[1] + j)

    def _frame(self, along: float, across: float) -> np.ndarray:
        return self.start + along * self.u + across * self.n

    # ------------------------------------------------------------------ drawing
    def _count(self, rng: np.random.Generator, count: list[int]) -> int:
        k = self.config.density * int(rng.integers(count[0], count[1] + 1))
        base = math.floor(k)
        return base + int(rng.random() < k - base)

    def _clear_of_keepouts(self, a: np.ndarray, b: np.ndarray, r: float) -> bool:
        return (
            _point_capsule(self.start, a, b) - r >= self.spawn_keepout
            and _point_capsule(self.goal, a, b) - r >= self.goal_keepout
        )

    def _inside_arena(self, p: np.ndarray, margin: float) -> bool:
        x0, y0, x1, y1 = self.config.arena
        return bool(x0 + margin <= p[0] <= x1 - margin and y0 + margin <= p[1] <= y1 - margin)

    def _trap(self, rng: np.random.Generator) -> tuple[str, list[tuple[np.ndarray, np.ndarray]]] | None:
        tc = self.config.traps
        kind = tc.kinds[int(rng.integers(len(tc.kinds)))]
        width = rng.uniform(*tc.width)
        depth = rng.uniform(*tc.depth)
        along = rng.uniform(*tc.along) * self.length
        across = rng.uniform(*tc.across)
        turn = rng.uniform(-tc.orientation, tc.orientation)
        side = 1.0 if rng.random() < 0.5 else -1.0
        back = self._frame(along, across)
        ax = _rot(self.u, turn)  # from the opening to the back
        nx = np.array([-ax[1], ax[0]])
        mouth = back - depth * ax
        half = 0.5 * width
        if kind == "u":
            segs = [
                (back - half * nx, back + half * nx),
                (mouth + half * nx, back + half * nx),
                (mouth - half * nx, back - half * nx),
            ]
        elif kind == "l":
            segs = [(back - half * nx, back + half * nx), (mouth + side * half * nx, back + side * half * nx)]
        else:  # v: two arms meeting at the back
            segs = [(mouth + half * nx, back), (mouth - half * nx, back)]
        r = 0.5 * tc.thickness
        for a, b in segs:
            if not (self._clear_of_keepouts(a, b, r) and self._inside_arena(a, 0.0) and self._inside_arena(b, 0.0)):
                return None
        return kind, segs

    def _pillar(self, rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
        pc = self.config.pillars
        radius = rng.uniform(*pc.radius)
        along = rng.uniform(*pc.along) * self.length
        x0, y0, x1, y1 = self.config.arena
        # across: uniform over the arena's extent along n (rejected outside the arena below)
        corners = np.array([[x0, y0], [x0, y1], [x1, y0], [x1, y1]]) - self.start
        span = corners @ self.n
        across = rng.uniform(span.min(), span.max())
        c = self._frame(along, across)
        if not self._inside_arena(c, radius + 0.1) or not self._clear_of_keepouts(c, c, radius):
            return None
        return c, radius

    def _wall(self, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]] | None:
        wc = self.config.walls
        along = rng.uniform(*wc.along) * self.length
        tilt = rng.uniform(-wc.angle, wc.angle)
        gap = rng.uniform(*wc.gap)
        p = self._frame(along, 0.0)
        d = _rot(self.n, tilt)
        # the line p + t d clipped to the arena, ends pushed into the arena walls
        x0, y0, x1, y1 = self.config.arena
        h = 0.5 * self.config.arena_thickness
        lo, hi = -math.inf, math.inf
        for k, (a, b) in enumerate(((x0 - h, x1 + h), (y0 - h, y1 + h))):
            if abs(d[k]) < 1e-12:
                continue
            t0, t1 = (a - p[k]) / d[k], (b - p[k]) / d[k]
            lo, hi = max(lo, min(t0, t1)), min(hi, max(t0, t1))
        margin = 0.5 * wc.thickness + self.clearance
        if not (math.isfinite(lo) and math.isfinite(hi)) or hi - lo < gap + 2 * margin:
            return None
        centre = rng.uniform(lo + margin + 0.5 * gap, hi - margin - 0.5 * gap)
        segs = []
        for a_t, b_t in ((lo, centre - 0.5 * gap), (centre + 0.5 * gap, hi)):
            if b_t - a_t > 1e-3:
                segs.append((p + a_t * d, p + b_t * d))
        r = 0.5 * wc.thickness
        for a, b in segs:
            if not self._clear_of_keepouts(a, b, r):
                return None
        return segs

    def _candidate(self, rng: np.random.Generator) -> tuple[list[ObstacleSpec], list[str]]:
        """One draw of every family (walls, traps, pillars); each obstacle retried up to 10
        times to clear the keep-out zones and the arena, then left out."""
        specs: list[ObstacleSpec] = []
        labels: list[str] = []
        c = self.config
        for _ in range(self._count(rng, c.walls.count)):
            for _try in range(10):
                segs = self._wall(rng)
                if segs is not None:
                    specs += [SegmentObstacle(a, b, c.walls.thickness) for a, b in segs]
                    labels += ["wall"] * len(segs)
                    break
        for _ in range(self._count(rng, c.traps.count)):
            for _try in range(10):
                got = self._trap(rng)
                if got is not None:
                    kind, segs = got
                    specs += [SegmentObstacle(a, b, c.traps.thickness) for a, b in segs]
                    labels += [f"trap_{kind}"] * len(segs)
                    break
        for _ in range(self._count(rng, c.pillars.count)):
            for _try in range(10):
                got = self._pillar(rng)
                if got is not None:
                    specs.append(CircleObstacle(got[0], got[1]))
                    labels.append("pillar")
                    break
        return specs, labels

    # ------------------------------------------------------------------ checking
    def free_grid(self, specs_list: Sequence[Sequence[ObstacleSpec]]) -> np.ndarray:
        """(L, H, W) bool: the check grid's free cells for each list of drawn obstacles (the
        fixed obstacles and the arena included).

        Each drawn part (a capsule; a circle is one of zero length) blocks the cells within
        the threshold of it, evaluated only on the cells of its bounding box.
        """
        h, w = self._shape
        out = np.empty((len(specs_list), h, w), dtype=bool)
        base = (self._base_distance > self._threshold).reshape(h, w)
        res, ox, oy = self._res, self._origin[0], self._origin[1]
        xs, ys = self._points[:w, 0], self._points[::w, 1]
        compiled = _jit.enabled()
        if compiled:
            xs, ys = np.ascontiguousarray(xs), np.ascontiguousarray(ys)
        for k, specs in enumerate(specs_list):
            free = base.copy()
            rows, boxes = [], []
            for s in specs:
                for p in s.parts():
                    a = np.asarray(p.vertices[0], dtype=np.float64)
                    b = np.asarray(p.vertices[-1], dtype=np.float64)
                    reach = p.radius + self._threshold
                    j0 = max(0, int(math.floor((min(a[0], b[0]) - reach - ox) / res)))
                    j1 = min(w, int(math.ceil((max(a[0], b[0]) + reach - ox) / res)) + 1)
                    i0 = max(0, int(math.floor((min(a[1], b[1]) - reach - oy) / res)))
                    i1 = min(h, int(math.ceil((max(a[1], b[1]) + reach - oy) / res)) + 1)
                    if j0 >= j1 or i0 >= i1:
                        continue
                    lim = (p.radius + self._threshold) ** 2
                    if compiled:  # the same arithmetic, cell by cell, in one launch per layout
                        rows.append((a[0], a[1], b[0], b[1], lim))
                        boxes.append((i0, i1, j0, j1))
                        continue
                    # the capsule's distance on the sub-grid, by broadcasting rows against columns
                    ex, ey = b[0] - a[0], b[1] - a[1]
                    len2 = ex * ex + ey * ey
                    wx = (xs[j0:j1] - a[0])[None, :]
                    wy = (ys[i0:i1] - a[1])[:, None]
                    t = np.clip((wx * ex + wy * ey) / (len2 if len2 > 0 else 1.0), 0.0, 1.0)
                    qx, qy = wx - t * ex, wy - t * ey
                    free[i0:i1, j0:j1] &= qx * qx + qy * qy > lim
            if rows:
                block_capsules(free, xs, ys, np.array(rows, dtype=np.float64), np.array(boxes, dtype=np.int64))
            out[k] = free
        return out

    def has_free_path(self, specs_list: Sequence[Sequence[ObstacleSpec]]) -> np.ndarray:
        """(L,) whether each list of drawn obstacles leaves a free path from S to G."""
        n = len(specs_list)
        if n == 0:
            return np.zeros(0, dtype=bool)
        return grid_reachable(
            self.free_grid(specs_list),
            np.repeat(self._start_cell[None], n, axis=0),
            np.repeat(self._goal_cell[None], n, axis=0),
        )

    # ------------------------------------------------------------------ generation
    def rng(self, seed: int) -> np.random.Generator:
        """The generator of layout ``seed`` (with the config's ``seed_offset`` mixed in)."""
        return np.random.default_rng([int(seed), int(self.config.seed_offset)])

    def generate(self, seed: int) -> Layout:
        """The layout of ``seed`` (a pure function of the seed and the config)."""
        return self.generate_many([seed])[0]

    def generate_many(self, seeds: Sequence[int]) -> list[Layout]:
        """The layouts of ``seeds``, each the same as :meth:`generate` gives; the free-path
        checks of each round of candidates run as one batch."""
        seeds = [int(s) for s in seeds]
        rngs = [self.rng(s) for s in seeds]
        result: list[Layout | None] = [None] * len(seeds)
        last: list[tuple[list[ObstacleSpec], list[str]]] = [([], [])] * len(seeds)
        todo = list(range(len(seeds)))
        attempts = 0
        while todo and attempts < self.config.max_attempts:
            attempts += 1
            cands = [self._candidate(rngs[k]) for k in todo]
            ok = self.has_free_path([c[0] for c in cands])
            rest = []
            for k, cand, good in zip(todo, cands, ok):
                if good:
                    result[k] = Layout(seeds[k], tuple(cand[0]), tuple(cand[1]), attempts, 0)
                else:
                    last[k] = cand
                    rest.append(k)
            todo = rest
        for k in todo:  # fallback: remove obstacles, last drawn first, until the path is free
            specs, labels = list(last[k][0]), list(last[k][1])
            dropped = 0
            while specs and not self.has_free_path([specs])[0]:
                specs.pop()
                labels.pop()
                dropped += 1
            result[k] = Layout(seeds[k], tuple(specs), tuple(labels), attempts, dropped)
        return [r for r in result if r is not None]
