"""Many one-row static worlds' part tables in one stack, queried in one launch per query.

A procedural scenario gives every batch row its own obstacles (``envs.row_worlds.RowWorlds``).
:class:`StackedParts` lays the rows' packed part tables (:func:`formation_env.world._kernels.pack`)
one after another at a fixed stride, ``S`` parts per row, and their element-to-part maps likewise
(part ids local to the row), so that one kernel launch can answer a query for all rows: each
batch row ``b`` takes the slices ``[b·S, b·S + count[b])`` of the stacked tables and runs the very
serial kernel a one-row :class:`~formation_env.world.World` launches on its own tables, on views of
row ``b``'s inputs and outputs. A row therefore gets exactly the bits its own world gives
(``tests/envs/test_row_worlds_direct.py`` compares them query by query and over rollouts), and the
B Python calls per query (10–50 µs each) become one launch.

Only static rows are stacked (procedural layouts do not move): the kernels pass ``disp`` as
``NO_DISP`` with ``moving`` False, as ``World`` does for a world without moving obstacles.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from formation_env._jit import kernel, prange
from formation_env.world import _contact_kernels, _kernels

__all__ = ["StackedParts"]

_clearance_serial = _kernels.clearance_kernel[0]
_solid_serial = _contact_kernels.solid_pass_kernel[0]


class StackedParts:
    """The packed part tables of B one-row static worlds, stacked at a fixed stride.

    * ``pint`` (B·S, 4), ``pflt`` (B·S, 8), ``geo`` (B·S, V, 7): row b's parts at
      ``[b·S, b·S + count[b])`` (the rest zero, never read);
    * ``pmov`` (B·S,) all False (static rows); ``obstacle`` (B·S,) the obstacle owning each
      part (``World._part_obstacle``);
    * ``eparts`` (B·E, M): row b's element-to-part map (its own part ids, −1 padded) at
      ``[b·E, b·E + ecount[b])``;
    * ``offset`` (B,) = b·S, ``count`` (B,), ``eoffset`` (B,) = b·E, ``ecount`` (B,).

    :meth:`set_row` writes one row's tables in place, and restacks every row at a larger
    stride when a row needs more parts, vertices, elements or parts per element than the stack
    holds.
    """

    def __init__(self, worlds: Sequence) -> None:
        self._worlds = list(worlds)
        self._stack()

    def _stack(self) -> None:
        tabs = [_kernels.pack(w.table) for w in self._worlds]
        b = len(self._worlds)
        self.stride = max([t[0].shape[0] for t in tabs] + [1])
        self.vertices = max([t[2].shape[1] for t in tabs] + [2])
        self.elements = max([w._element_parts.shape[0] for w in self._worlds] + [1])
        self.members = max([w._element_parts.shape[1] for w in self._worlds] + [1])
        s, e = self.stride, self.elements
        self.pint = np.zeros((b * s, 4), dtype=np.int64)
        self.pflt = np.zeros((b * s, 8))
        self.geo = np.zeros((b * s, self.vertices, 7))
        self.pmov = np.zeros(b * s, dtype=bool)
        self.obstacle = np.full(b * s, -1, dtype=np.intp)
        self.eparts = np.full((b * e, self.members), -1, dtype=np.int64)
        self.offset = np.arange(b, dtype=np.int64) * s
        self.eoffset = np.arange(b, dtype=np.int64) * e
        self.count = np.zeros(b, dtype=np.int64)
        self.ecount = np.zeros(b, dtype=np.int64)
        for r in range(b):
            self._write(r)

    def _fits(self, w) -> bool:
        pint, _, geo = _kernels.pack(w.table)
        ep = w._element_parts
        return (
            pint.shape[0] <= self.stride
            and geo.shape[1] <= self.vertices
            and ep.shape[0] <= self.elements
            and ep.shape[1] <= self.members
        )

    def _write(self, r: int) -> None:
        w = self._worlds[r]
        pint, pflt, geo = _kernels.pack(w.table)
        p, v = pint.shape[0], geo.shape[1]
        o = r * self.stride
        self.pint[o : o + self.stride] = 0
        self.pflt[o : o + self.stride] = 0.0
        self.geo[o : o + self.stride] = 0.0
        self.pint[o : o + p] = pint
        self.pflt[o : o + p] = pflt
        self.geo[o : o + p, :v] = geo
        self.obstacle[o : o + self.stride] = -1
        self.obstacle[o : o + p] = w._part_obstacle
        self.count[r] = p
        ep = w._element_parts
        eo = r * self.elements
        self.eparts[eo : eo + self.elements] = -1
        self.eparts[eo : eo + ep.shape[0], : ep.shape[1]] = ep
        self.ecount[r] = ep.shape[0]

    def set_row(self, r: int, world) -> None:
        """Row ``r`` now holds ``world``'s obstacles (a static one-row world)."""
        self._worlds[r] = world
        if self._fits(world):
            self._write(r)
        else:
            self._stack()


# ----------------------------------------------------------------------------- kernels


def _rows_geometry(pint, pflt, geo, off, cnt, eparts, eoff, ecnt, pos, rr, influence, no_disp):
    """``World.geometry`` of every row on its own tables (``_kernels._geometry_point`` per robot,
    as the row kernel computes it): distance, normal, ρ, mask (B, N, K[, 2]) with K the largest
    count over the rows (padding as the row kernel pads)."""
    nb, n = pos.shape[0], pos.shape[1]
    ne = eparts.shape[0] // nb if nb else 0
    sd = np.full((nb, n, ne), np.inf)
    sg = np.zeros((nb, n, ne, 2))
    sr = np.full((nb, n, ne), np.inf)
    se = np.empty((nb, n, ne), dtype=np.int64)
    count = np.zeros((nb, n), dtype=np.int64)
    for b in prange(nb):
        p0 = off[b]
        p1 = p0 + cnt[b]
        e0 = eoff[b]
        tp = pint[p0:p1]
        tf = pflt[p0:p1]
        tg = geo[p0:p1]
        ep = eparts[e0 : e0 + ecnt[b]]
        for i in range(n):
            count[b, i] = _kernels._geometry_point(
                tp, tf, tg, ep, pos, no_disp, False, b, i, rr[i], influence, sd, sg, sr, se
            )
    k = 0
    for b in range(nb):
        for i in range(n):
            k = max(k, count[b, i])
    mask = np.zeros((nb, n, k), dtype=np.bool_)
    for b in range(nb):
        for i in range(n):
            for s in range(count[b, i]):
                mask[b, i, s] = True
    return (
        np.ascontiguousarray(sd[:, :, :k]),
        np.ascontiguousarray(sg[:, :, :k]),
        np.ascontiguousarray(sr[:, :, :k]),
        mask,
    )


rows_geometry_kernel = kernel(_rows_geometry)


def _rows_clearance(pint, pflt, geo, off, cnt, pos, rr, no_disp, out):
    """``World.clearance`` of every row on its own tables, into ``out`` (B, N)."""
    for b in prange(pos.shape[0]):
        p0 = off[b]
        p1 = p0 + cnt[b]
        _clearance_serial(
            pint[p0:p1], pflt[p0:p1], geo[p0:p1], pos[b : b + 1], no_disp, False, rr, out[b : b + 1]
        )


rows_clearance_kernel = kernel(_rows_clearance)


def _rows_rays(pint, pflt, geo, off, cnt, origin, angle0, step, max_range, no_disp, out):
    """``ray_cast`` of every row on its own tables (``_kernels._rays_row``), into ``out``
    (B, N, K) preset to 1."""
    nr = out.shape[2]
    ang = step * np.arange(nr).astype(np.float64)
    cks = np.cos(ang)  # as _kernels._rays computes them
    sks = np.sin(ang)
    for b in prange(origin.shape[0]):
        p0 = off[b]
        p1 = p0 + cnt[b]
        if p1 > p0:
            _kernels._rays_row(
                pint[p0:p1], pflt[p0:p1], geo[p0:p1], origin, angle0, step, max_range, no_disp,
                False, out, b, cks, sks,
            )  # fmt: skip


rows_rays_kernel = kernel(_rows_rays)


def _rows_quick(pint, pflt, geo, pmov, off, cnt, stride, old, new, rr, skin, zone, no_disp, c0, radius, alpha, part, quick):
    """Rule 1 of ``World.resolve`` for every row on its own tables (``_kernels._resolve_start_point``
    per robot, as the row kernel computes it) into ``c0``, ``radius``, ``alpha``, ``part``
    (B, N), and ``quick[b]``: whether nobody in row b stopped or starts inside an obstacle
    (the quick path's test of ``collision.resolve``; False for a row without parts, which the general
    path takes)."""
    nb, n = old.shape[0], old.shape[1]
    c0p = np.empty((nb, n, stride))
    length = np.empty((nb, n, stride))
    lim = zone * skin
    for b in prange(nb):
        p0 = off[b]
        p1 = p0 + cnt[b]
        if p1 == p0:
            quick[b] = False
            continue
        tp = pint[p0:p1]
        tf = pflt[p0:p1]
        tg = geo[p0:p1]
        tm = pmov[p0:p1]
        free_run = True
        for i in range(n):
            c0[b, i] = np.inf
            alpha[b, i] = 1.0
            part[b, i] = -1
            _kernels._resolve_start_point(
                tp, tf, tg, tm, old, new, no_disp, no_disp, False, rr, skin, lim, b, i,
                c0p, length, c0, radius, alpha, part,
            )  # fmt: skip
            if alpha[b, i] < 1.0 or c0[b, i] < 0.0:
                free_run = False
        quick[b] = free_run


rows_quick_kernel = kernel(_rows_quick)


def _rows_solid_pass(
    pint, pflt, geo, pmov, off, cnt, rows, no_disp,
    o, e1, s1, v2, tau, slid, rr, groups, ngroups, free, skin, zone, slide, max_rounds,
    slide_part, met, end,
):  # fmt: skip
    """``_contact_kernels.solid_pass_kernel`` for the paths of rows ``rows`` (R,) (path r
    belongs to batch row ``rows[r]``), each on its row's tables; ``slide_part`` gets part
    ids local to the row."""
    for r in prange(rows.shape[0]):
        b = rows[r]
        p0 = off[b]
        p1 = p0 + cnt[b]
        _solid_serial(
            pint[p0:p1], pflt[p0:p1], geo[p0:p1], pmov[p0:p1], no_disp, no_disp, False,
            o[r : r + 1], e1[r : r + 1], s1[r : r + 1], v2[r : r + 1], tau[r : r + 1],
            slid[r : r + 1], rr, groups, ngroups, free, skin, zone, slide, max_rounds,
            slide_part[r : r + 1], met[r : r + 1], end[r : r + 1],
        )  # fmt: skip


rows_solid_pass_kernel = kernel(_rows_solid_pass)
