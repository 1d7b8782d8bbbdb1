"""Per-row obstacles behind the batched :class:`~formation_env.world.World` interface.

A procedural scenario gives every batch row its own layout, redrawn at each of the row's
resets, while :class:`World` holds one set of obstacles for all its rows. :class:`RowWorlds`
keeps one single-row ``World`` per batch row and answers the batched queries the
environment core makes (``geometry``, ``clearance``, ``lidar``, ``resolve``,
``robot_contacts``, ``check_spawn``) row by row, merging the answers into the batched shapes a
``World`` of B rows returns. :meth:`RowWorlds.set_row` replaces one row's obstacles.

Nothing in the world changes: this is the adapter the core uses when a scenario has a
``layout`` section. Row-agnostic attributes (``table``, ``obstacles``, ``elements``,
``part_element``, ``num_parts``) describe row 0, the row single-env front ends (PettingZoo,
rendering) show. Without the compiled kernels the cost is one Python call per row and query.

With the compiled kernels, static rows and the fast backend, the rows' part tables sit in one
stack (``world._stacked.StackedParts``) and ``geometry``, ``clearance``, ``lidar`` and ``resolve``
are one launch each over all rows: every row runs the serial kernel its own ``World`` would
launch, on its slice of the stack. ``resolve`` does rules 1 to 3 for all rows that start clear
of obstacles (rule 3 in one launch of the solid pass) and hands a row to its ``World.resolve``
only where rule 4 or a re-sweep is needed. The values are the rows' own
(``tests/envs/test_row_worlds_direct.py``); procedural_traps at B = 1024 went from 51 to 7.0 ms
a step with it (``benchmarks/profile_step.py --scenario procedural_traps --batch 1024``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from formation_env import _jit
from formation_env.law._checks import as_float_array
from formation_env.law.fields import ObstacleGeometry
from formation_env.world import ObstacleSpec, Resolution, World, _kernels, _stacked, collision
from formation_env.world import contacts as contacts_mod
from formation_env.world._stacked import StackedParts
from formation_env.world.sensing import finish_rays, ray_fan

__all__ = ["RowWorlds"]


def _pad_k(a: np.ndarray, k: int, fill: Any) -> np.ndarray:
    """``a`` (1, N, K, ...) padded along axis 2 to ``k`` entries with ``fill``."""
    if a.shape[2] == k:
        return a
    pad = np.full((a.shape[0], a.shape[1], k - a.shape[2], *a.shape[3:]), fill, dtype=a.dtype)
    return np.concatenate([a, pad], axis=2)


class RowWorlds:
    """B single-row worlds, one per batch row, queried as one batched world.

    Args:
        base: obstacle specs every row starts with (a row's layout replaces them).
        robot_radius: (N,) robot radii [length].
        num_envs: B.
        skin, backend: passed to every row's :class:`World`.
    """

    def __init__(
        self,
        base: Sequence[ObstacleSpec],
        robot_radius: np.ndarray,
        num_envs: int,
        *,
        skin: float = 1e-5,
        backend: str = "fast",
        robot_contact: str = "slide",
    ) -> None:
        self._kw = {"skin": skin, "backend": backend, "robot_contact": robot_contact}
        self.robot_radius = np.asarray(robot_radius, dtype=np.float64)
        self.num_envs = int(num_envs)
        first = World(tuple(base), self.robot_radius, 1, **self._kw)
        self._rows: list[World] = [first] * self.num_envs  # shared until a row gets its layout
        self._stack: StackedParts | None = None  # the rows' tables stacked for the direct queries
        self._moving_rows = self.num_envs if first._motion.moving else 0  # rows whose obstacles move
        # robot-robot contacts do not depend on obstacles: one batched world answers them
        self._contacts = World((), self.robot_radius, self.num_envs, **self._kw)
        self.skin = first.skin
        self.backend = first.backend
        self.robot_contact = first.robot_contact

    # ------------------------------------------------------------------ rows
    def set_row(self, b: int, specs: Sequence[ObstacleSpec]) -> World:
        """Give row ``b`` the obstacles ``specs``; returns its new single-row world."""
        w = World(tuple(specs), self.robot_radius, 1, **self._kw)
        self._moving_rows += int(w._motion.moving) - int(self._rows[b]._motion.moving)
        self._rows[b] = w
        if self._stack is not None:
            self._stack.set_row(b, w)
        return w

    def row(self, b: int) -> World:
        """Row ``b``'s single-row world."""
        return self._rows[b]

    # ------------------------------------------------------------------ row 0's description
    @property
    def num_robots(self) -> int:
        return int(self.robot_radius.shape[0])

    @property
    def obstacles(self) -> tuple[ObstacleSpec, ...]:
        return self._rows[0].obstacles

    @property
    def elements(self):
        return self._rows[0].elements

    @property
    def table(self):
        return self._rows[0].table

    @property
    def part_element(self) -> np.ndarray:
        return self._rows[0].part_element

    @property
    def num_parts(self) -> int:
        return self._rows[0].num_parts

    @property
    def num_elements(self) -> int:
        return self._rows[0].num_elements

    def part_shapes(self, b: int):
        return self._rows[b].part_shapes(0)

    def space(self, b: int, t: float = 0.0):
        return self._rows[b].space(0, t)

    def part_displacement(self, t: Any) -> None:
        """``None``: procedural layouts are static."""
        return None

    def element_displacement(self, t: Any) -> np.ndarray:
        return np.zeros((self.num_envs, self.num_elements, 2))

    # ------------------------------------------------------------------ batched queries
    def _direct(self, backend: str | None) -> bool:
        """Whether the rows' serial kernels can be called directly: compiled kernels on, the fast
        backend, and no row with moving obstacles (procedural layouts are static)."""
        return self._moving_rows == 0 and (backend or self.backend) == "fast" and _jit.enabled()

    @staticmethod
    def _t(t: Any, b: int) -> Any:
        arr = np.asarray(t, dtype=np.float64)
        return float(arr) if arr.ndim == 0 else arr[b : b + 1]

    def geometry(
        self, pos: np.ndarray, t: Any, influence: float, *, backend: str | None = None, check: bool = True
    ) -> ObstacleGeometry:
        """:meth:`World.geometry` row by row; K is the largest of the rows' (padded with
        ``mask`` False, ``distance`` and ``rho`` inf)."""
        if self._direct(backend) and not check:
            return self._geometry_direct(np.ascontiguousarray(pos, dtype=np.float64), float(influence))
        parts = [
            self._rows[b].geometry(pos[b : b + 1], self._t(t, b), influence, backend=backend, check=check)
            for b in range(self.num_envs)
        ]
        k = max(g.distance.shape[2] for g in parts)
        vel = None
        if any(g.velocity is not None for g in parts):
            vel = np.concatenate(
                [
                    _pad_k(g.velocity if g.velocity is not None else np.zeros((*g.distance.shape, 2)), k, 0.0)
                    for g in parts
                ]
            )
        return ObstacleGeometry(
            np.concatenate([_pad_k(g.distance, k, np.inf) for g in parts]),
            np.concatenate([_pad_k(g.normal, k, 0.0) for g in parts]),
            np.concatenate([_pad_k(g.rho, k, np.inf) for g in parts]),
            np.concatenate([_pad_k(g.mask, k, False) for g in parts]),
            vel,
        )

    def _stacked(self) -> StackedParts:
        """The rows' part tables in one stack (built at the first direct query, kept up to date
        by :meth:`set_row`)."""
        if self._stack is None:
            self._stack = StackedParts(self._rows)
        return self._stack

    def _geometry_direct(self, pos: np.ndarray, influence: float) -> ObstacleGeometry:
        """Every row's ``geometry_kernel`` launch as ``World.geometry`` makes it (static rows), in
        one launch over the stacked tables, laid into the batch's arrays as :meth:`geometry`
        pads them."""
        st = self._stacked()
        dist, normal, rho, mask = _jit.pick(_stacked.rows_geometry_kernel, pos.shape[0])(
            st.pint, st.pflt, st.geo, st.offset, st.count, st.eparts, st.eoffset, st.ecount, pos,
            self.robot_radius, influence, _kernels.NO_DISP,
        )  # fmt: skip
        return ObstacleGeometry(dist, normal, rho, mask, None)

    def geometry_fn(self, influence: float, *, backend: str | None = None, check: bool = True) -> Callable:
        def fn(pos: np.ndarray, t: Any) -> ObstacleGeometry:
            return self.geometry(pos, t, influence, backend=backend, check=check)

        return fn

    def clearance(
        self, pos: np.ndarray, t: Any, *, backend: str | None = None, check: bool = True
    ) -> np.ndarray:
        if self._direct(backend) and not check:
            pos = np.ascontiguousarray(pos, dtype=np.float64)
            out = np.empty(pos.shape[:2])
            st = self._stacked()
            _jit.pick(_stacked.rows_clearance_kernel, pos.shape[0])(
                st.pint, st.pflt, st.geo, st.offset, st.count, pos, self.robot_radius, _kernels.NO_DISP, out
            )
            return out
        return np.concatenate(
            [
                self._rows[b].clearance(pos[b : b + 1], self._t(t, b), backend=backend, check=check)
                for b in range(self.num_envs)
            ]
        )

    def check_spawn(self, pos: np.ndarray, t: Any = 0.0) -> None:
        for b in range(pos.shape[0]):
            self._rows[b].check_spawn(pos[b : b + 1], self._t(t, b))

    def lidar(
        self,
        pos: np.ndarray,
        heading: np.ndarray,
        t: Any,
        num_rays: int,
        max_range: float,
        fov: float = 2 * np.pi,
        include_robots: bool = False,
        *,
        backend: str | None = None,
    ) -> np.ndarray:
        if self._direct(backend):
            return self._lidar_direct(pos, heading, num_rays, max_range, fov, include_robots)
        return np.concatenate(
            [
                self._rows[b].lidar(
                    pos[b : b + 1],
                    heading[b : b + 1],
                    self._t(t, b),
                    num_rays,
                    max_range,
                    fov,
                    include_robots,
                    backend=backend,
                )
                for b in range(self.num_envs)
            ]
        )

    def _lidar_direct(self, pos, heading, num_rays, max_range, fov, include_robots) -> np.ndarray:
        """``World.lidar`` on the fast backend, row by row through each row's ``rays_kernel``
        (``fast.ray_cast``), then the robots' circles and the clip for the whole batch."""
        shape = (self.num_envs, self.num_robots)
        pos = np.ascontiguousarray(as_float_array("pos", pos, (*shape, 2)))
        heading = as_float_array("heading", heading, shape)
        k, first, step = ray_fan(num_rays, max_range, fov)
        angle0 = np.ascontiguousarray(heading + first)
        reading = np.ones((*shape, k))
        st = self._stacked()
        _jit.pick(_stacked.rows_rays_kernel, shape[0])(
            st.pint, st.pflt, st.geo, st.offset, st.count, pos, angle0, float(step if step > 0 else 1.0),
            float(max_range), _kernels.NO_DISP, reading,
        )  # fmt: skip
        return finish_rays(reading, pos, angle0, step, k, float(max_range), self.robot_radius, include_robots)

    def robot_contacts(self, pos: np.ndarray, *, backend: str | None = None) -> np.ndarray:
        return self._contacts.robot_contacts(pos, backend=backend)

    def resolve(
        self,
        old_pos: np.ndarray,
        new_pos: np.ndarray,
        t_old: Any,
        t_new: Any,
        groups: np.ndarray | Sequence[int],
        project_fn: Callable[[np.ndarray], Any] | None = None,
        *,
        backend: str | None = None,
        free: np.ndarray | Sequence[bool] | None = None,
        robot_contact: str | None = None,
        check: bool = True,
        clearance: bool = False,
    ) -> Resolution:
        """:meth:`World.resolve` row by row (``project_fn`` is batched, so it takes one row);
        robot–robot contacts are resolved within each row, as in one batched world. The
        ``clearance`` it returns is ``None`` (the caller asks the rows' worlds for it)."""
        if self._direct(backend) and not check:
            return self._resolve_direct(
                old_pos, new_pos, t_old, t_new, groups, project_fn, backend, free, robot_contact
            )
        res = [
            self._rows[b].resolve(
                old_pos[b : b + 1],
                new_pos[b : b + 1],
                self._t(t_old, b),
                self._t(t_new, b),
                groups,
                project_fn,
                backend=backend,
                free=free,
                robot_contact=robot_contact,
                check=check,
            )
            for b in range(self.num_envs)
        ]
        n = self.num_robots
        return Resolution(
            *(np.concatenate([getattr(r, f) for r in res]) for f in (
                "pos", "collided", "fraction", "obstacle", "pushed", "crushed"
            )),
            np.concatenate([
                r.contacts if r.contacts is not None else np.zeros((1, n), dtype=np.int64)
                for r in res
            ]),
        )  # fmt: skip

    def _resolve_direct(self, old_pos, new_pos, t_old, t_new, groups, project_fn, backend, free, robot_contact):
        """:meth:`resolve` of all rows at once, as each row's ``collision.resolve`` computes it
        on the fast backend: rule 1 in one launch over the stacked tables, and whether two
        robots may meet (``contacts.rows_that_may_meet``, the quick kernel's count) for all rows;
        rule 2 for the rows where someone stopped (their groups at their fraction, projected);
        rule 3 in one launch of the solid pass over the rows where two robots may meet. A row
        goes through its own ``World.resolve`` instead when it has no obstacle, someone starts
        inside one (rule 4), the projection moves a stopped robot (a re-sweep against the row's
        obstacles) or a constrained group may meet another robot (re-projection in the contact
        loop)."""
        b_, n = self.num_envs, self.num_robots
        old = np.ascontiguousarray(old_pos, dtype=np.float64)
        new = np.ascontiguousarray(new_pos, dtype=np.float64)
        mode = self._rows[0]._contact_mode(robot_contact)
        gl = collision._group_labels(groups, n)
        ng = int(gl.max()) + 1
        free_mask = collision._free_mask(free, gl, n, project_fn)
        solid = mode != "off" and n > 1
        st = self._stacked()
        c0, radius, alpha = np.empty((3, b_, n))
        part = np.zeros((b_, n), dtype=np.int64)
        quick = np.zeros(b_, dtype=bool)
        general = np.ones(b_, dtype=bool)
        if collision._QUICK:
            _jit.pick(_stacked.rows_quick_kernel, b_)(
                st.pint, st.pflt, st.geo, st.pmov, st.offset, st.count, st.stride, old, new,
                self.robot_radius, self.skin, collision._ZONE, _kernels.NO_DISP, c0, radius, alpha,
                part, quick,
            )  # fmt: skip
            general = st.count == 0
            general[~general] = c0[~general].min(axis=1) < 0.0  # rule 4 frees robots started inside
        pos = new.copy()
        fraction = np.ones((b_, n))
        collided = np.zeros((b_, n), dtype=bool)
        obstacle = np.full((b_, n), -1, dtype=np.intp)
        pushed = np.zeros((b_, n), dtype=bool)
        crushed = np.zeros((b_, n), dtype=bool)
        contacts = np.zeros((b_, n), dtype=np.int64)
        meet = np.zeros(b_, dtype=bool)
        if solid and quick.any():  # where nobody stopped, two robots may meet on their paths to new
            meet = quick & contacts_mod.rows_that_may_meet(old, new, new, self.robot_radius, self.skin)
        # rule 2: the groups of the rows where someone stopped stop together
        stop = np.flatnonzero(~general & ~quick)
        if len(stop):
            fg = np.minimum(collision._group_min(alpha[stop], gl, ng), 1.0)
            f = fg[:, gl]
            stopped = f < 1.0
            at = collision._stopped_at(old[stop], new[stop], f, stopped)
            rows = np.flatnonzero(np.any(stopped & (f > 0.0), axis=1))
            if project_fn is not None and len(rows):
                interp = at[rows]
                proj = np.asarray(project_fn(interp).pos, dtype=np.float64)
                take = stopped[rows] & (f[rows] > 0.0)
                sub = np.where(take[..., None], proj, interp)
                at[rows] = sub
                moved = np.any(take & np.any(sub != interp, axis=-1), axis=1)
                general[stop[rows[moved]]] = True  # a projected path is swept again: the row's world
            keep = ~general[stop]
            stop, at, f = stop[keep], at[keep], f[keep]
            pos[stop], fraction[stop] = at, f
            if solid:
                meet[stop] = contacts_mod.rows_that_may_meet(old[stop], new[stop], at, self.robot_radius, self.skin)
        hit = (alpha < 1.0) & ~general[:, None]
        # rule 3: robots are solid to each other, all the rows where two may meet in one pass
        if project_fn is not None and not free_mask.all():
            general |= meet  # a constrained group re-projects in the contact loop: the row's world
        rows = np.flatnonzero(meet & ~general)
        if len(rows):
            paths = contacts_mod.Paths.stopped_at(old[rows], pos[rows], fraction[rows])
            met = np.zeros((len(rows), n), dtype=np.int64)
            slide_part = np.full((len(rows), n), -1, dtype=np.int64)
            end = np.empty((len(rows), n, 2))
            _jit.pick(_stacked.rows_solid_pass_kernel, len(rows))(
                st.pint, st.pflt, st.geo, st.pmov, st.offset, st.count, rows.astype(np.int64),
                _kernels.NO_DISP, paths.o, paths.e1, paths.s1, paths.v2, paths.tau, paths.slid,
                self.robot_radius, gl.astype(np.int64), ng, free_mask, self.skin, collision._ZONE,
                mode == "slide", self._rows[0].max_contact_rounds, slide_part, met, end,
            )  # fmt: skip
            f_obstacles = fraction[rows]
            tau = paths.tau
            pos[rows], fraction[rows], contacts[rows] = end, tau, met
            # a robot stopped by another before it reached the obstacle its sweep found did not hit it
            h = hit[rows] & ~((tau < f_obstacles) & (alpha[rows] > tau + 1e-12))
            slid_hit = slide_part >= 0
            hit[rows] = h | slid_hit
            part[rows] = np.where(slid_hit, slide_part, part[rows])
        hb, hi = np.nonzero(hit)
        collided[hb, hi] = True
        obstacle[hb, hi] = st.obstacle[st.offset[hb] + part[hb, hi]]
        for b in np.flatnonzero(general):
            r = self._rows[b].resolve(
                old[b : b + 1], new[b : b + 1], self._t(t_old, b), self._t(t_new, b), groups, project_fn,
                backend=backend, free=free, robot_contact=robot_contact, check=False,
            )  # fmt: skip
            pos[b], collided[b], fraction[b], obstacle[b] = r.pos[0], r.collided[0], r.fraction[0], r.obstacle[0]
            pushed[b], crushed[b] = r.pushed[0], r.crushed[0]
            if r.contacts is not None:
                contacts[b] = r.contacts[0]
        return Resolution(pos, collided, fraction, obstacle, pushed, crushed, contacts)


def warmup(rows: Sequence[int] | None = None) -> None:
    """Compile (or load from the disk cache) the stacked-row kernels for batches of ``rows`` rows
    (default: one and ``PARALLEL_MIN_ROWS``, the serial and parallel builds): every query, a
    head-on pair of robots (rule 3 in one launch) and a robot stopped by a wall, so that no
    rollout of a procedural scenario pauses to compile them."""
    from formation_env.world.shapes import SegmentObstacle

    if not _jit.enabled():
        return
    wall = (SegmentObstacle([0.0, -0.2], [4.0, -0.2], thickness=0.0),)
    for b in rows if rows is not None else (1, _jit.PARALLEL_MIN_ROWS):
        worlds = RowWorlds(wall, np.full(3, 0.1), b)
        old = np.tile([[0.0, 0.0], [1.0, 0.05], [3.0, 1.0]], (b, 1, 1))
        new = np.tile([[3.0, 0.1], [1.0, 0.05], [2.0, -1.0]], (b, 1, 1))
        worlds.resolve(old, new, 0.0, 0.0, [0, 1, 2], check=False)
        worlds.geometry(old, 0.0, 1.0, check=False)
        worlds.clearance(old, 0.0, check=False)
        worlds.lidar(old, np.zeros((b, 3)), 0.0, 4, 2.0)
