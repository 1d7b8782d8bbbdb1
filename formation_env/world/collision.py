"""Continuous collision of one step (DESIGN §4 step 9): sweeps, group stops, pushes.

:func:`resolve` takes the positions before and after a law step and returns positions at
which no robot is inside an obstacle: every robot's circle is swept against every convex
part (moving parts in relative motion) behind an exact broad phase, groups joined by
constraints stop together and are re-projected, and moving obstacles push what they
reach. The ``fast`` narrow phase is analytic (:func:`formation_env.world.fast.pair_toi`,
compiled in :mod:`formation_env.world._kernels`), the ``pymunk`` one calls
``Space.segment_query_first`` / ``Shape.segment_query``. Functions take the
:class:`~formation_env.world.World` whose state they read.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from formation_env import _jit
from formation_env.errors import ShapeError
from formation_env.world import _kernels
from formation_env.world.fast import _contiguous, _disp_arg, pair_query, pair_toi, part_distances
from formation_env.world.spaces import STATIC_SWEEP

if TYPE_CHECKING:
    from formation_env.world.world import World

__all__ = ["Resolution", "resolve", "resolve_start", "sweep"]

_ZONE = 1.001  # start clearance below _ZONE·skin counts as "in contact" (see resolve)


_BACKENDS = ("fast", "pymunk")
_ZONE = 1.001  # start clearance below _ZONE·skin counts as "in contact" (see resolve)


@dataclass(frozen=True)
class Resolution:
    """Result of :meth:`World.resolve` (all arrays per batch row b and robot i).

    * ``pos`` (B, N, 2): positions at the end of the step, outside every obstacle.
    * ``collided`` (B, N) bool: the robot's own swept circle reached an obstacle, or a
      moving obstacle reached it (and pushed it).
    * ``fraction`` (B, N): fraction of its requested displacement the robot's group made
      (1 = unobstructed; a stopped group shares one fraction).
    * ``obstacle`` (B, N) int: index (in ``World.obstacles``) of the obstacle the robot
      touched, ``-1`` if none.
    * ``pushed`` (B, N) bool: a moving obstacle moved the robot's group (rule 3 of resolve).
    * ``crushed`` (B, N) bool: a moving obstacle overlaps the robot and no push could free
      its group (trapped against another obstacle, or held by absolute constraints). This
      is the only case in which a robot ends a step overlapping an obstacle.
    """

    pos: np.ndarray
    collided: np.ndarray
    fraction: np.ndarray
    obstacle: np.ndarray
    pushed: np.ndarray
    crushed: np.ndarray

    @property
    def any_collision(self) -> np.ndarray:
        """(B,) some robot of the row collided."""
        return np.any(self.collided, axis=1)


def _group_labels(groups: object, n: int) -> np.ndarray:
    if type(groups) is np.ndarray and groups.shape == (n,):
        key = (groups.dtype.str, groups.tobytes())
        got = _LABELS.get(key)
        if got is None:
            got = _group_labels_checked(groups, n)
            if len(_LABELS) > 64:
                _LABELS.clear()
            _LABELS[key] = got
        return got.copy()
    return _group_labels_checked(groups, n)


_LABELS: dict = {}  # labels of recently seen (valid) group arrays


def _group_labels_checked(groups: object, n: int) -> np.ndarray:
    g = np.asarray(groups)
    if g.shape != (n,) or not np.issubdtype(g.dtype, np.integer):
        raise ShapeError(
            f"groups: expected an integer label per robot, shape ({n},), got {g.shape} {g.dtype}"
        )
    return np.unique(g, return_inverse=True)[1].reshape(n)


def _toi(
    world: World,
    backend: str,
    rows: np.ndarray,
    parts: np.ndarray,
    start: np.ndarray,
    end: np.ndarray,
    radius: np.ndarray,
    disp: np.ndarray | None,
) -> np.ndarray:
    """Fractions (M,) at which circles of ``radius`` (M,) moving from ``start`` to ``end`` (M, 2)
    first touch part ``parts`` (M,) of row ``rows`` (M,), the parts held at ``disp`` —
    (B, P, 2) per row and part, or (M, 2) per pair; inf if never."""
    if len(rows) == 0:
        return np.zeros(0)
    per_pair = disp is not None and disp.ndim == 2  # (M, 2): each pair's own part pose
    if backend == "fast":
        if disp is None:
            origin = start
        else:
            origin = start - (disp if per_pair else disp[rows, parts])
        return pair_toi(world.table, parts, origin, end - start, radius)
    out = np.full(len(rows), np.inf)
    a_list, e_list, r_list = start.tolist(), end.tolist(), radius.tolist()
    placed = -1
    for m in np.argsort(rows, kind="stable"):
        b = int(rows[m])
        if per_pair:
            world._pymunk.place_part(b, int(parts[m]), disp[m])
        elif b != placed:
            world._pymunk.place(b, disp)
            placed = b
        a, e = tuple(a_list[m]), tuple(e_list[m])
        for shape in world._pymunk.sweep_shapes[b][int(parts[m])]:  # a segment and its end caps
            info = shape.segment_query(a, e, r_list[m])
            if info is not None and info.alpha < out[m]:
                out[m] = info.alpha
    return out


def _path_lengths(world: World, delta: np.ndarray, dd: np.ndarray | None) -> np.ndarray:
    """(B, N, P) length of each robot's path relative to each part (moving parts move too)."""
    own = np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)[..., None]
    length = np.repeat(own, world.num_parts, axis=-1)
    if dd is not None:
        mov = np.flatnonzero(world._part_mover >= 0)
        rx = delta[..., 0, None] - dd[:, None, mov, 0]
        ry = delta[..., 1, None] - dd[:, None, mov, 1]
        length[..., mov] = np.sqrt(rx * rx + ry * ry)
    return length


def _max_path(world: World, delta: np.ndarray, dd: np.ndarray | None) -> np.ndarray:
    """(B, N) an upper bound of the relative path lengths (triangle inequality)."""
    own = np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)
    if dd is None:
        return own
    return own + np.sqrt(np.max(dd[..., 0] ** 2 + dd[..., 1] ** 2, axis=-1))[:, None]


def sweep(
    world: World,
    start: np.ndarray,
    end: np.ndarray,
    disp0: np.ndarray | None,
    disp1: np.ndarray | None,
    radius: np.ndarray,
    active: np.ndarray,
    backend: str,
    c_start: np.ndarray | None = None,
    length: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """First contact of circles of ``radius`` (B, N) swept from ``start`` to ``end`` (B, N, 2).

    Moving parts are swept in their own frame (relative motion, linear within the step).
    An exact numpy broad phase — distances are 1-Lipschitz, so a path of length L whose
    ends have clearances c_a, c_b never comes closer than (c_a + c_b − L)/2 — leaves the
    narrow phase (numpy or pymunk) only the robot–part pairs that could touch. Returns
    ``alpha`` (B, N) (1 = no hit) and the hit ``part`` (B, N).
    """
    tab = world.table
    b_, n_ = start.shape[:2]
    if backend == "fast" and c_start is None and length is None and _jit.enabled():
        d0, moving = _disp_arg(disp0)
        d1, _ = _disp_arg(disp1)
        alpha, part = _jit.pick(_kernels.sweep_kernel, b_)(
            *_kernels.pack(tab), world._part_moves, _contiguous(start), _contiguous(end),
            d0, d1, moving, world.robot_radius, world.skin, _contiguous(radius),
            np.ascontiguousarray(active, dtype=bool),
        )  # fmt: skip
        return alpha, part
    rr = world.robot_radius[None, :]
    dd = None if disp0 is None else disp1 - disp0
    if length is None:
        length = _path_lengths(world, end - start, dd)
    if c_start is None:
        cut = rr + _max_path(world, end - start, dd) + 3 * world.skin
        c_start = part_distances(tab, start, disp0, cut) - rr[..., None]
    margin = radius - rr
    alpha = np.ones((b_, n_))
    part = np.full((b_, n_), -1, dtype=np.intp)
    # cheap test first (the start alone), then both ends for the pairs that remain
    bi, ni, pi = np.nonzero(
        active[..., None] & (length > 0) & (c_start - length <= margin[..., None] + 1e-12)
    )
    if len(bi) == 0:
        return alpha, part
    end_rest = end[bi, ni] if disp1 is None else end[bi, ni] - disp1[bi, pi]
    c_end = pair_query(tab, pi, end_rest)[0] - world.robot_radius[ni]
    keep = 0.5 * (c_start[bi, ni, pi] + c_end - length[bi, ni, pi]) <= margin[bi, ni] + 1e-12
    bi, ni, pi = bi[keep], ni[keep], pi[keep]
    if backend == "pymunk" and len(bi):
        # static parts: one Space.segment_query_first per robot; moving ones pair by pair below
        moving = world._part_mover[pi] >= 0
        stat = np.zeros((b_, n_), dtype=bool)
        stat[bi[~moving], ni[~moving]] = True
        for b, i in zip(*np.nonzero(stat)):
            info = world._pymunk.spaces[b].segment_query_first(
                (float(start[b, i, 0]), float(start[b, i, 1])),
                (float(end[b, i, 0]), float(end[b, i, 1])),
                float(radius[b, i]),
                STATIC_SWEEP,
            )
            if info is not None:
                alpha[b, i] = info.alpha
                part[b, i] = world._pymunk.shape_part[info.shape]
        bi, ni, pi = bi[moving], ni[moving], pi[moving]
    if len(bi):
        rel_end = (
            end[bi, ni] if dd is None else end[bi, ni] - dd[bi, pi]
        )  # the part held at its t_old pose
        a = _toi(world, backend, bi, pi, start[bi, ni], rel_end, radius[bi, ni], disp0)
        key = bi * n_ + ni
        flat = alpha.reshape(-1)
        np.minimum.at(flat, key, a)
        win = np.isfinite(a) & (a <= flat[key])
        part.reshape(-1)[key[win]] = pi[win]
    return alpha, part


def resolve(
    world: World,
    old_pos: np.ndarray,
    new_pos: np.ndarray,
    t_old: np.ndarray | float,
    t_new: np.ndarray | float,
    groups: np.ndarray | Sequence[int],
    project_fn: Callable[[np.ndarray], Any] | None = None,
    *,
    backend: str | None = None,
) -> Resolution:
    """:meth:`World.resolve` (documented there)."""
    old = world._pos("old_pos", old_pos)
    new = world._pos("new_pos", new_pos)
    t0, t1 = world._time("t_old", t_old), world._time("t_new", t_new)
    gl = _group_labels(groups, world.num_robots)
    backend = world._backend(backend or world.backend)
    b_, n_ = old.shape[:2]
    ng = int(gl.max()) + 1
    skin = world.skin
    collided = np.zeros((b_, n_), dtype=bool)
    obstacle = np.full((b_, n_), -1, dtype=np.intp)
    pushed = np.zeros((b_, n_), dtype=bool)
    crushed = np.zeros((b_, n_), dtype=bool)
    if world.num_parts == 0:
        return Resolution(new.copy(), collided, np.ones((b_, n_)), obstacle, pushed, crushed)
    tab = world.table
    disp0, disp1 = world.part_displacement(t0), world.part_displacement(t1)
    if backend == "fast" and _jit.enabled():
        d0, moving = _disp_arg(disp0)
        d1, _ = _disp_arg(disp1)
        c0, radius, alpha, part, _, _ = _jit.pick(_kernels.resolve_start_kernel, b_)(
            *_kernels.pack(tab), world._part_moves, _contiguous(old), _contiguous(new),
            d0, d1, moving, world.robot_radius, skin, _ZONE,
        )  # fmt: skip
        if alpha.min() >= 1.0 and c0.min() >= 0.0:
            # nobody stopped and nobody started overlapping: rules 2 and 3 change nothing
            return Resolution(new.copy(), collided, alpha, obstacle, pushed, crushed)
    else:
        c0, radius, alpha, part = resolve_start(world, old, new, disp0, disp1, backend)
    hit = alpha < 1.0
    collided |= hit
    obstacle[hit] = world._part_obstacle[part[hit]]

    # rule 2: groups stop together and are re-projected
    fg = np.ones((b_, ng))
    np.minimum.at(fg, (slice(None), gl), alpha)
    pos = new.copy()
    if np.any(fg < 1.0):
        pos, fg = _stop_groups(world, old, new, fg, gl, disp0, disp1, radius, project_fn, backend)
    fraction = fg[:, gl]

    # rule 3: moving obstacles push what they reach. A robot that made its whole relative
    # sweep ends outside every part. A moving part reached the robot within the step if
    # the robot's own sweep hit it first, or if the robot stopped (at fraction f) and the
    # part, moving on from its pose at f, sweeps over the robot's final position.
    by_mover = np.where(hit & (world._part_mover[np.maximum(part, 0)] >= 0), part, -1)
    mov = np.flatnonzero(world._part_mover >= 0)
    sb, sn = np.nonzero((fraction < 1.0) & (c0 >= 0.0) & (by_mover < 0))
    if len(mov) and len(sb):
        mb, mn, mp = np.repeat(sb, len(mov)), np.repeat(sn, len(mov)), np.tile(mov, len(sb))
        f = fraction[mb, mn, None]
        at_f = disp0[mb, mp] + f * (disp1[mb, mp] - disp0[mb, mp])
        x = pos[mb, mn]
        a = _toi(
            world, backend, mb, mp, x, x - (disp1[mb, mp] - at_f), world.robot_radius[mn], at_f
        )
        first = np.full((b_, n_), np.inf)
        np.minimum.at(first, (mb, mn), a)
        win = np.isfinite(a) & (a <= first[mb, mn])
        by_mover[mb[win], mn[win]] = mp[win]
    # robots that started overlapping something (crushed before) are freed if possible
    over = np.zeros((b_, n_), dtype=bool)
    ib, in_ = np.nonzero(c0 < 0.0)
    if len(ib):
        cb, cn = np.repeat(ib, tab.num_parts), np.repeat(in_, tab.num_parts)
        cp = np.tile(np.arange(tab.num_parts), len(ib))
        x_rest = pos[cb, cn] if disp1 is None else pos[cb, cn] - disp1[cb, cp]
        c_fin = pair_query(tab, cp, x_rest)[0] - world.robot_radius[cn]
        over[cb[c_fin < 0.0], cn[c_fin < 0.0]] = True
    if np.any(over) or np.any(by_mover >= 0):
        q, freed, stuck, hits = _push(
            world, pos, over, by_mover, gl, disp0, disp1, project_fn, backend
        )
        pos = q
        pushed |= freed
        crushed |= stuck
        touched = hits >= 0
        collided |= touched
        obstacle[touched] = world._part_obstacle[hits[touched]]
    return Resolution(pos, collided, fraction, obstacle, pushed, crushed)


def resolve_start(world: World, old, new, disp0, disp1, backend):
    """Rule 1 of :meth:`resolve` (numpy; the reference of ``_kernels.resolve_start_kernel``):
    the smallest start clearance below the contact zone ``c0`` (B, N) (inf elsewhere), the
    swept radius (B, N), and the sweep's ``alpha``, ``part`` (B, N)."""
    tab = world.table
    skin = world.skin
    b_, n_ = old.shape[:2]
    rr = world.robot_radius[None, :]
    delta = new - old
    dd = None if disp0 is None else disp1 - disp0
    length = _path_lengths(world, delta, dd)
    cut = rr + _max_path(world, delta, dd) + 3 * skin
    c0p = part_distances(tab, old, disp0, cut) - rr[..., None]
    # rule 1, contact zone: the distance to a convex part is convex along a line, so a
    # robot touching a part and not moving into it can only gain clearance from it.
    # Only the (few) pairs in the zone are looked at: everywhere else the margin is the skin.
    zb, zn, zp = np.nonzero(c0p < _ZONE * skin)
    c0 = np.full((b_, n_), np.inf)  # the smallest clearance, where it is below the zone
    np.minimum.at(c0, (zb, zn), c0p[zb, zn, zp])
    inward = np.zeros((b_, n_), dtype=bool)
    part_in = np.full((b_, n_), -1, dtype=np.intp)
    if len(zb):
        x_rest = old[zb, zn] if disp0 is None else old[zb, zn] - disp0[zb, zp]
        _, n0, _ = pair_query(tab, zp, x_rest, normals=True)
        rel_z = delta[zb, zn] if dd is None else delta[zb, zn] - dd[zb, zp]
        into = np.sum(n0 * rel_z, axis=-1) < -1e-9 * length[zb, zn, zp]
        inward[zb[into], zn[into]] = True
        part_in[zb[into], zn[into]] = zp[into]
    margin = np.full((b_, n_), skin)
    close = c0 < _ZONE * skin
    margin[close] = c0[close] - np.maximum(0.5 * np.abs(c0[close]), 1e-12)
    radius = np.maximum(rr + margin, 0.0)
    alpha, part = sweep(world, old, new, disp0, disp1, radius, ~inward, backend, c0p, length)
    alpha[inward] = 0.0
    part[inward] = part_in[inward]
    return c0, radius, alpha, part


def _stop_groups(world: World, old, new, fg, gl, disp0, disp1, radius, project_fn, backend):
    """Rule 2 of :meth:`resolve`: stopped groups at their fraction, projected and re-checked."""
    rr = world.robot_radius[None, :]
    margin = radius - rr
    check_radius = np.maximum(rr + margin - 0.5 * np.abs(margin), 0.0)
    delta = new - old
    pos = new
    for attempt in range(world.max_bisections + 1):
        f = fg[:, gl]
        stopped = f < 1.0
        pos = np.where(stopped[..., None], old + f[..., None] * delta, new)
        pos = np.where((f == 0.0)[..., None], old, pos)
        rows = np.flatnonzero(np.any(stopped & (f > 0.0), axis=1))
        if project_fn is None or len(rows) == 0:
            return pos, fg
        interp = pos[rows]
        proj = np.asarray(project_fn(interp).pos, dtype=np.float64)
        take = stopped[rows] & (f[rows] > 0.0)
        sub = np.where(take[..., None], proj, interp)
        pos[rows] = sub
        moved = np.zeros(stopped.shape, dtype=bool)
        moved[rows] = take & np.any(sub != interp, axis=-1)
        if not np.any(moved):
            return pos, fg
        # a projected path is no longer part of the swept one: sweep it again
        a, _ = sweep(world, old, pos, disp0, disp1, check_radius, moved, backend)
        bad = moved & (a < 1.0)
        if not np.any(bad):
            return pos, fg
        bad_g = np.zeros(fg.shape, dtype=bool)
        bad_b, bad_i = np.nonzero(bad)
        bad_g[bad_b, gl[bad_i]] = True
        fg = np.where(bad_g, 0.5 * fg if attempt < world.max_bisections - 1 else 0.0, fg)
    f = fg[:, gl]
    return np.where((f == 0.0)[..., None], old, pos), fg


def _push(world: World, pos, over, by_mover, gl, disp0, disp1, project_fn, backend):
    """Rule 3 of :meth:`resolve`, for every group at once whose member is overlapped at
    ``t_new`` (``over`` (B, N)) or was reached during the step by moving part ``by_mover``
    (B, N), −1 if none.

    Returns new positions (B, N, 2), pushed and crushed flags (B, N) and the part that
    touched each robot (B, N) (−1 if none).
    """
    tab = world.table
    skin = world.skin
    b_, n_ = over.shape
    out = pos.copy()
    pushed = np.zeros((b_, n_), dtype=bool)
    crushed = np.zeros((b_, n_), dtype=bool)
    hits = np.full((b_, n_), -1, dtype=np.intp)
    ob, oi = np.nonzero(over | (by_mover >= 0))
    ng = int(gl.max()) + 1
    key = np.unique(ob * ng + gl[oi])
    groups = np.stack([key // ng, key % ng], axis=1)  # (J, 2): row, group label
    order = np.argsort(gl, kind="stable")  # robots grouped by label, in index order
    start = np.searchsorted(gl[order], np.arange(ng + 1))
    size = np.diff(start)[groups[:, 1]]
    mj = np.repeat(np.arange(len(groups)), size)
    mi = order[
        np.repeat(start[groups[:, 1]], size)
        + np.arange(len(mj))
        - np.repeat(np.cumsum(size) - size, size)
    ]
    mb = groups[mj, 0]
    nj = len(groups)
    rm = world.robot_radius[mi]
    p0 = pos[mb, mi]
    d1 = None if disp1 is None else disp1[mb]  # (M, P, 2)
    c_start = (
        part_distances(tab, p0[:, None, :], d1, (rm + 2 * skin)[:, None])[:, 0, :] - rm[:, None]
    )
    overlap = c_start < 0.0
    swept = by_mover[mb, mi]  # (M,)
    hit_m = np.where(
        swept >= 0, swept, np.where(np.any(overlap, axis=1), np.argmin(c_start, axis=1), -1)
    )
    hits[mb, mi] = hit_m
    pushing = overlap.copy()
    pushing[np.flatnonzero(swept >= 0), swept[swept >= 0]] = True
    # a member may pass through the obstacles that push it, never through another
    same = world._part_element[:, None] == world._part_element[None, :]
    pusher = (pushing.astype(np.int64) @ same.astype(np.int64)) > 0  # (M, P)
    # the leading contact of each group (reached by a mover first, else the deepest) and its normal
    cmin = c_start.min(axis=1)
    order = np.lexsort((cmin, swept < 0, mj))
    first = order[np.r_[True, mj[order][1:] != mj[order][:-1]]]  # one member per group
    p_star = np.where(swept[first] >= 0, swept[first], np.argmin(c_start[first], axis=1))
    x_star = p0[first] if d1 is None else p0[first] - d1[first, p_star]
    normal = pair_query(tab, p_star, x_star, normals=True)[1]
    base = normal.copy()
    along_motion = np.zeros(nj, dtype=bool)
    if disp0 is not None:
        move = disp1[mb[first], p_star] - disp0[mb[first], p_star]
        norm = np.linalg.norm(move, axis=1)
        along_motion = norm > 0
        base = np.where(
            along_motion[:, None], move / np.where(along_motion, norm, 1.0)[:, None], normal
        )
    # along the obstacle's motion first, then the shortest way out, then ever further from the motion
    dirs = [base, normal]
    for k in (1, -1, 2, -2, 3, -3, 4):
        c, s = np.cos(k * np.pi / 4), np.sin(k * np.pi / 4)
        dirs.append(
            np.stack([c * base[:, 0] - s * base[:, 1], s * base[:, 0] + c * base[:, 1]], axis=1)
        )
    done = np.zeros(nj, dtype=bool)
    result = p0.copy()
    moved = np.zeros(nj, dtype=bool)
    for k_dir, d_j in enumerate(dirs):
        live = ~done
        if not np.any(live):
            break
        d_m = d_j[mj]
        shift = np.zeros(nj)
        if k_dir == 0:
            # carried by the obstacle: in front of where its motion takes it, even if it
            # already passed over the robot by t_new
            pm, pp = np.nonzero(
                pushing & (world._part_mover >= 0) & (live & along_motion)[mj][:, None]
            )
            if len(pm):
                np.maximum.at(
                    shift,
                    mj[pm],
                    _exit_along(
                        world,
                        backend,
                        mb[pm],
                        pp,
                        p0[pm],
                        d_m[pm],
                        rm[pm] + skin,
                        d1[pm, pp],
                        disp1,
                    ),
                )
        for it in range(world.max_push_iterations + 1):
            q = p0 + shift[mj][:, None] * d_m
            c = part_distances(tab, q[:, None, :], d1, (rm + 2 * skin)[:, None])[:, 0, :]
            c -= rm[:, None]
            need = (c < 0.5 * skin) & live[mj][:, None]
            if not np.any(need) or it == world.max_push_iterations:
                break
            pm, pp = np.nonzero(need)
            grow = np.zeros(nj)
            exits = _exit_along(
                world,
                backend,
                mb[pm],
                pp,
                q[pm],
                d_m[pm],
                rm[pm] + skin,
                None if d1 is None else d1[pm, pp],
                disp1,
            )
            np.maximum.at(grow, mj[pm], exits)
            shift += grow
        cand = live.copy()
        cand[np.unique(mj[np.any(need, axis=1)])] = False
        if not np.any(cand):
            continue
        q = p0 + shift[mj][:, None] * d_m
        if project_fn is not None:
            sel = np.flatnonzero(cand[mj])
            rows, inv = np.unique(mb[sel], return_inverse=True)
            full = pos[rows].copy()
            full[inv, mi[sel]] = q[sel]
            proj = np.asarray(project_fn(full).pos, dtype=np.float64)
            q[sel] = proj[inv, mi[sel]]
            c = (
                part_distances(tab, q[:, None, :], d1, (rm + 2 * skin)[:, None])[:, 0, :]
                - rm[:, None]
            )
        # clearances beyond the cutoff are lower bounds: exact in sign, conservative below
        bad = np.any(c < 0.0, axis=1) & cand[mj]
        bad |= _push_blocked(world, q, p0, rm, mb, pusher, c_start, c, disp1, cand[mj], backend)
        cand[np.unique(mj[bad])] = False
        ok_m = cand[mj]
        result[ok_m] = q[ok_m]
        moved |= cand & (shift > 0)
        done |= cand
    out[mb, mi] = result
    pushed[mb, mi] = moved[mj]
    crushed[mb, mi] = ~done[mj]
    return out, pushed, crushed, hits


def _exit_along(world: World, backend, rows, parts, q, d, radius, shift_rest, disp1) -> np.ndarray:
    """How far points ``q`` (M, 2) must move along unit ``d`` (M, 2) to leave parts ``parts``
    grown by ``radius`` (M,) at their ``t_new`` pose (0 if the forward ray misses them)."""
    centre = world.table.center[parts] + (0.0 if shift_rest is None else shift_rest)
    far_len = np.linalg.norm(q - centre, axis=1) + world.table.bound[parts] + radius + 1.0
    far = q + far_len[:, None] * d
    # cast back from beyond the part: the first hit is where the forward ray leaves the grown part
    a = _toi(world, backend, rows, parts, far, q, radius, disp1)
    return np.where(np.isfinite(a), far_len * (1.0 - a), 0.0)


def _push_blocked(
    world: World, q, p0, rm, mb, pusher, c_a, c_q, disp1, active, backend
) -> np.ndarray:
    """(M,) a pushed member's straight path p0 → q would cross a part of an obstacle not pushing it."""
    length = np.linalg.norm(q - p0, axis=1)
    near = active[:, None] & ~pusher & (length > 0)[:, None]
    near &= 0.5 * (c_a + c_q - length[:, None]) <= 1e-12
    pm, pp = np.nonzero(near)
    blocked = np.zeros(len(q), dtype=bool)
    if len(pm):
        a = _toi(world, backend, mb[pm], pp, p0[pm], q[pm], rm[pm], disp1)
        blocked[pm[np.isfinite(a)]] = True
    return blocked
