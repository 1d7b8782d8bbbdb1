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
rendering) show. The cost is one Python call per row and query: about 1 ms per step at
B = 16 against 0.1 ms for one batched World (measured on u_trap's obstacles; see the report of
issue 14), small next to a PPO update.

With the compiled kernels, static rows and the fast backend, ``geometry``, ``clearance``,
``lidar`` call each row's serial kernel directly (the launch ``World`` makes for one row,
without its argument checks and bookkeeping), and ``resolve`` takes each row through
``world.collision.resolve_row_quick`` (the quick kernel, then rule 3 alone where two robots may
meet), else the row's ``World.resolve``: the same values
(``tests/envs/test_row_worlds_direct.py``), about 2.2× the env steps of procedural_traps at
B = 16 and at B = 1024 (``benchmarks/bench_row_worlds.py``). One launch for all rows would need the
world kernels to take stacked per-row part tables.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from formation_env import _jit
from formation_env.law._checks import as_float_array
from formation_env.law.fields import ObstacleGeometry
from formation_env.world import ObstacleSpec, Resolution, World, _kernels, collision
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

    def _geometry_direct(self, pos: np.ndarray, influence: float) -> ObstacleGeometry:
        """Each row's ``geometry_kernel`` launch as ``World.geometry`` makes it (static rows),
        laid into the batch's arrays as :meth:`geometry` pads them."""
        run = _kernels.geometry_kernel[0]
        rr = self.robot_radius
        got = [
            run(*_kernels.pack(w.table), w._element_parts, pos[b : b + 1], _kernels.NO_DISP, False, rr, influence)
            for b, w in enumerate(self._rows)
        ]
        b_, n = pos.shape[:2]
        k = max(g[0].shape[2] for g in got)
        dist, rho = np.full((2, b_, n, k), np.inf)
        normal = np.zeros((b_, n, k, 2))
        mask = np.zeros((b_, n, k), dtype=bool)
        for b, (d, nrm, r, m, _) in enumerate(got):
            kb = d.shape[2]
            if kb:
                dist[b, :, :kb], normal[b, :, :kb], rho[b, :, :kb], mask[b, :, :kb] = d[0], nrm[0], r[0], m[0]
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
            run = _kernels.clearance_kernel[0]
            for b, w in enumerate(self._rows):
                run(*_kernels.pack(w.table), pos[b : b + 1], _kernels.NO_DISP, False, self.robot_radius, out[b : b + 1])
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
        run = _kernels.rays_kernel[0]
        cast_step = float(step if step > 0 else 1.0)
        for b, w in enumerate(self._rows):
            if w.table.num_parts:
                run(
                    *_kernels.pack(w.table), pos[b : b + 1], angle0[b : b + 1], cast_step, float(max_range),
                    _kernels.NO_DISP, False, reading[b : b + 1],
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
        """:meth:`resolve` with each row through ``collision.resolve_row_quick`` (the quick kernel,
        then rule 3 alone where two robots may meet), and a row it leaves (someone stopped or
        started inside an obstacle, or no obstacle) through its ``World.resolve``."""
        b_, n = self.num_envs, self.num_robots
        old = np.ascontiguousarray(old_pos, dtype=np.float64)
        new = np.ascontiguousarray(new_pos, dtype=np.float64)
        mode = self._rows[0]._contact_mode(robot_contact)
        gl = collision._group_labels(groups, n)
        free_mask = collision._free_mask(free, gl, n, project_fn)
        pos = new.copy()
        fraction = np.empty((b_, n))
        collided = np.zeros((b_, n), dtype=bool)
        obstacle = np.full((b_, n), -1, dtype=np.intp)
        pushed = np.zeros((b_, n), dtype=bool)
        crushed = np.zeros((b_, n), dtype=bool)
        contacts = np.zeros((b_, n), dtype=np.int64)
        for b, w in enumerate(self._rows):
            o, e = old[b : b + 1], new[b : b + 1]
            r = collision.resolve_row_quick(w, o, e, gl, free_mask, project_fn, mode)
            if isinstance(r, np.ndarray):  # nobody stopped or met: the row's paths end at new
                fraction[b] = r[0]
                continue
            if r is None:  # someone stopped or started inside an obstacle: the general path
                r = w.resolve(
                    o, e, self._t(t_old, b), self._t(t_new, b), groups, project_fn,
                    backend=backend, free=free, robot_contact=robot_contact, check=False,
                )  # fmt: skip
            pos[b], collided[b], fraction[b], obstacle[b] = r.pos[0], r.collided[0], r.fraction[0], r.obstacle[0]
            pushed[b], crushed[b] = r.pushed[0], r.crushed[0]
            if r.contacts is not None:
                contacts[b] = r.contacts[0]
        return Resolution(pos, collided, fraction, obstacle, pushed, crushed, contacts)
