"""Distance queries of the world: the obstacle distance field, clearances, spawn checks.

The FIRAS term of the law (DESIGN §3) needs, per robot, every obstacle element within its
influence distance with the distance from the robot centre to the surface, the unit
normal and ρ, the distance to the centre of curvature (:func:`geometry`). The ``fast``
backend computes them analytically (:mod:`formation_env.world.fast`, compiled kernels in
:mod:`formation_env.world._kernels`); the ``pymunk`` backend asks ``Space.point_query``
behind a bounding-circle broad phase. Functions take the :class:`~formation_env.world.World`
whose state they read.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from formation_env import _jit
from formation_env._records import build
from formation_env.errors import GeometryError, ShapeError
from formation_env.law.fields import ObstacleGeometry
from formation_env.world import _kernels
from formation_env.world.fast import (
    CAPSULE,
    CIRCLE,
    POLY,
    _contiguous,
    _disp_arg,
    _part_distances,
    pair_query,
    part_distances,
)
from formation_env.world.spaces import OBSTACLES

if TYPE_CHECKING:
    from formation_env.world.world import World

__all__ = [
    "check_spawn",
    "clearance",
    "element_distances",
    "element_min",
    "geometry",
    "pymunk_distances",
]


def element_min(world: World, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Union of each element's parts (B, N, P) -> distance (B, N, E) and the nearest part (B, N, E)."""
    if world._single_part:  # parts are stored in element order
        return dist, np.broadcast_to(np.arange(world.num_parts), dist.shape)
    first = world._element_parts[:, 0]
    d_e = dist[..., first]
    p_e = np.broadcast_to(first, d_e.shape).copy()
    for e in np.flatnonzero(world._element_parts[:, 1:].max(axis=1) >= 0):
        for p in world._element_parts[e, 1:]:
            if p < 0:
                break
            closer = dist[..., p] < d_e[..., e]
            d_e[..., e] = np.where(closer, dist[..., p], d_e[..., e])
            p_e[..., e] = np.where(closer, p, p_e[..., e])
    return d_e, p_e


def _details(
    world: World,
    pos: np.ndarray,
    disp: np.ndarray | None,
    bi: np.ndarray,
    ni: np.ndarray,
    pi: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Unit normal (M, 2) and ρ (M,) of robots (bi, ni) with respect to parts pi (fast path)."""
    x = pos[bi, ni] if disp is None else pos[bi, ni] - disp[bi, pi]
    _, g, r = pair_query(world.table, pi, x, normals=True)
    return g, r


def pymunk_distances(world: World, pos: np.ndarray, t: np.ndarray, max_dist: np.ndarray) -> tuple:
    """Per element (B, N, E) distance/normal/ρ from ``Space.point_query``; inf where none within max_dist (B, N)."""
    b_, n_ = pos.shape[:2]
    e_ = world.num_elements
    dist = np.full((b_, n_, e_), np.inf)
    normal = np.zeros((b_, n_, e_, 2))
    rho = np.full((b_, n_, e_), np.inf)
    disp = world.part_displacement(t)
    # broad phase: bounding circles, so pymunk is only asked about robots near something
    rel = pos[:, :, None, :] if disp is None else pos[:, :, None, :] - disp[:, None]
    lower = np.linalg.norm(rel - world.table.center, axis=-1) - world.table.bound
    near = np.any(lower < max_dist[..., None], axis=-1)
    tab = world.table
    for b in np.flatnonzero(np.any(near, axis=1)):
        world._pymunk.place(b, disp)
        space = world._pymunk.spaces[b]
        for i in np.flatnonzero(near[b]):
            x = pos[b, i]
            md = float(max_dist[b, i])
            for info in space.point_query(
                (float(x[0]), float(x[1])), md if np.isfinite(md) else float("inf"), OBSTACLES
            ):
                p = world._pymunk.shape_part[info.shape]
                e = int(world._part_element[p])
                if info.distance >= dist[b, i, e]:
                    continue
                g = np.array(tuple(info.gradient))
                r = float(tab.radius[p])
                shift = 0.0 if disp is None else disp[b, p]
                # nearest point of the unrounded shape, to tell corners from faces
                core = np.array(tuple(info.point)) - r * g
                q = tab.slot[p]
                if tab.kind[p] == CIRCLE:
                    rr = float(np.linalg.norm(x - (tab.circ_c[q] + shift)))
                elif info.distance + r < 0:
                    rr = np.inf  # inside a polygon core: the nearest face is flat
                else:
                    if tab.kind[p] == CAPSULE:
                        corners = np.stack([tab.cap_a[q], tab.cap_b[q]]) + shift
                    else:
                        corners = tab.poly_v[q] + shift
                    gap = np.linalg.norm(corners - core, axis=1)
                    scale = 1.0 + float(np.max(np.abs(corners)))
                    rr = (
                        float(np.linalg.norm(x - corners[np.argmin(gap)]))
                        if gap.min() <= 1e-9 * scale
                        else np.inf
                    )
                dist[b, i, e] = info.distance
                normal[b, i, e] = g
                rho[b, i, e] = rr
    return dist, normal, rho


def element_distances(
    world: World,
    pos: np.ndarray,
    t: np.ndarray | float,
    *,
    cutoff: np.ndarray | float | None = None,
    backend: str | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`World.element_distances` (documented there)."""
    pos = world._pos("pos", pos)
    t = world._time("t", t)
    backend = world._backend(backend or world.backend)
    if backend == "pymunk":
        cut = (
            np.full(pos.shape[:2], np.inf)
            if cutoff is None
            else np.broadcast_to(np.asarray(cutoff, dtype=np.float64), pos.shape[:2])
        )
        return pymunk_distances(world, pos, t, cut)
    disp = world.part_displacement(t)
    d_e, p_e = element_min(world, part_distances(world.table, pos, disp, cutoff))
    normal = np.zeros((*d_e.shape, 2))
    rho = np.full(d_e.shape, np.inf)
    sel = (
        np.isfinite(d_e)
        if cutoff is None
        else d_e < np.broadcast_to(np.asarray(cutoff, dtype=np.float64), pos.shape[:2])[..., None]
    )
    bi, ni, ei = np.nonzero(sel)
    normal[bi, ni, ei], rho[bi, ni, ei] = _details(world, pos, disp, bi, ni, p_e[bi, ni, ei])
    return d_e, normal, rho


def geometry(
    world: World,
    pos: np.ndarray,
    t: np.ndarray | float,
    influence: float,
    *,
    backend: str | None = None,
    check: bool = True,
) -> ObstacleGeometry:
    """:meth:`World.geometry` (documented there)."""
    if check:
        if not (
            isinstance(influence, int | float | np.floating)
            and np.isfinite(influence)
            and influence > 0
        ):
            raise ShapeError(f"influence: must be a positive length, got {influence!r}")
        pos = world._pos("pos", pos)
        t = world._time("t", t)
    backend = world._backend(backend or world.backend)
    if backend == "fast" and _jit.enabled():
        moving = world._motion.moving
        d, moving = _disp_arg(world.part_displacement(t)) if moving else (_kernels.NO_DISP, False)
        b_ = pos.shape[0]
        dist, nrm, rho, mask, elem = _jit.pick(_kernels.geometry_kernel, b_)(
            *_kernels.pack(world.table), world._element_parts, _contiguous(pos), d, moving,
            world.robot_radius, float(influence),
        )  # fmt: skip
        vel = _entry_velocity(world, t, elem, mask) if moving else None
        return build(ObstacleGeometry, dist, nrm, rho, mask, vel)
    rr = world.robot_radius[None, :]
    cut = np.broadcast_to(float(influence) + rr, pos.shape[:2])
    if backend == "pymunk":
        dist, normal, rho = pymunk_distances(world, pos, t, cut)
    else:
        disp = world.part_displacement(t)
        d_p, lookup, poly_n, poly_rho = _part_distances(world.table, pos, disp, cut, details=True)
        dist, p_e = element_min(world, d_p)
    mask = dist - rr[..., None] < influence
    # keep the listed elements, in element order, in the first K slots of each robot
    k = int(mask.sum(axis=-1).max(initial=0))
    bi, ni, ei = np.nonzero(mask)
    # np.nonzero lists entries robot by robot: an entry's slot is its rank within its robot
    key = bi * mask.shape[1] + ni
    run = (
        np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if len(key) else np.zeros(0, dtype=np.intp)
    )
    slot = np.arange(len(key)) - np.repeat(run, np.diff(np.r_[run, len(key)]))
    shape = (*mask.shape[:2], k)
    d, r, m = np.full(shape, np.inf), np.full(shape, np.inf), np.zeros(shape, dtype=bool)
    nrm = np.zeros((*shape, 2))
    d[bi, ni, slot] = dist[bi, ni, ei]
    if backend == "pymunk":
        nrm[bi, ni, slot], r[bi, ni, slot] = normal[bi, ni, ei], rho[bi, ni, ei]
    else:
        pi = p_e[bi, ni, ei]
        # polygons: their normals and ρ came with the distances; the rest by pair queries
        is_poly = world.table.kind[pi] == POLY
        rows = lookup[bi[is_poly], ni[is_poly], world.table.slot[pi[is_poly]]]
        g, rr_ = np.zeros((len(pi), 2)), np.zeros(len(pi))
        g[is_poly], rr_[is_poly] = poly_n[rows], poly_rho[rows]
        o = ~is_poly
        g[o], rr_[o] = _details(world, pos, disp, bi[o], ni[o], pi[o])
        nrm[bi, ni, slot], r[bi, ni, slot] = g, rr_
    m[bi, ni, slot] = True
    elem = np.full(shape, -1, dtype=np.intp)
    elem[bi, ni, slot] = ei
    return ObstacleGeometry(d, nrm, r, m, _entry_velocity(world, t, elem, m))


def _entry_velocity(
    world: World, t: np.ndarray, elem: np.ndarray, mask: np.ndarray
) -> np.ndarray | None:
    """(B, N, K, 2) velocity of the element of each listed entry ``elem`` (B, N, K) at ``t``
    (0 on padding and static elements), or ``None`` when no element of the world moves."""
    ev = world._motion.element_velocity(t)
    if ev is None:
        return None
    rows = np.arange(elem.shape[0])[:, None, None]
    return np.where(mask[..., None], ev[rows, np.maximum(elem, 0)], 0.0)


def clearance(
    world: World,
    pos: np.ndarray,
    t: np.ndarray | float,
    *,
    backend: str | None = None,
    check: bool = True,
) -> np.ndarray:
    """:meth:`World.clearance` (documented there)."""
    if world._backend(backend or world.backend) == "pymunk":
        dist = world.element_distances(pos, t, backend="pymunk")[0]
    elif _jit.enabled():
        if check:
            pos, t = world._pos("pos", pos), world._time("t", t)
        d, moving = _disp_arg(world.part_displacement(t))
        out = np.empty(pos.shape[:2])
        _jit.pick(_kernels.clearance_kernel, pos.shape[0])(
            *_kernels.pack(world.table), _contiguous(pos), d, moving, world.robot_radius, out
        )
        return out
    else:
        dist = part_distances(
            world.table, world._pos("pos", pos), world.part_displacement(world._time("t", t))
        )
    return np.min(dist, axis=-1, initial=np.inf) - world.robot_radius[None, :]


def check_spawn(world: World, pos: np.ndarray, t: np.ndarray | float = 0.0) -> None:
    """:meth:`World.check_spawn` (documented there)."""
    pos = world._pos("pos", pos)
    dist = element_min(
        world, part_distances(world.table, pos, world.part_displacement(world._time("t", t)))
    )[0]
    clear = dist - world.robot_radius[None, :, None]
    bad = clear < 0
    if np.any(bad):
        b, i, e = (int(v) for v in np.argwhere(bad)[0])
        raise GeometryError(
            f"robot {i} of env {b} at {pos[b, i].tolist()} overlaps {world.elements[e].label}: clearance "
            f"{clear[b, i, e]:.4g} (robot radius {world.robot_radius[i]:g}); spawn it outside every obstacle"
        )
    for idx, arena in world._arenas:
        x0, y0, x1, y1 = arena.bounds
        out = (pos[..., 0] < x0) | (pos[..., 0] > x1) | (pos[..., 1] < y0) | (pos[..., 1] > y1)
        if np.any(out):
            b, i = (int(v) for v in np.argwhere(out)[0])
            raise GeometryError(
                f"robot {i} of env {b} at {pos[b, i].tolist()} is outside obstacle {idx} (arena) with bounds "
                f"{arena.bounds.tolist()}"
            )
