"""Continuous collision of one step (DESIGN §4 step 9): sweeps, group stops, pushes.

:func:`resolve` takes the positions before and after a law step and returns positions at
which no robot is inside an obstacle or another robot: every robot's circle is swept against
every convex part (moving parts in relative motion) behind an exact broad phase, groups
joined by constraints stop together and are re-projected, robots are solid to each other
(:mod:`formation_env.world.contacts`), and moving obstacles push what they reach. The
``fast`` narrow phase is analytic (:func:`formation_env.world.fast.pair_toi`,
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
from formation_env._records import build
from formation_env.errors import ShapeError
from formation_env.world import _contact_kernels, _kernels, contacts
from formation_env.world.fast import _contiguous, _disp_arg, pair_query, pair_toi, part_distances
from formation_env.world.spaces import STATIC_SWEEP

if TYPE_CHECKING:
    from formation_env.world.world import World

__all__ = ["Resolution", "resolve", "resolve_start", "sweep"]

_ZONE = 1.001  # start clearance below _ZONE·skin counts as "in contact" (see resolve)


@dataclass(frozen=True)
class Resolution:
    """Result of :meth:`World.resolve` (all arrays per batch row b and robot i).

    * ``pos`` (B, N, 2): positions at the end of the step, outside every obstacle.
    * ``collided`` (B, N) bool: the robot's own swept circle reached an obstacle, or a
      moving obstacle reached it (and pushed it).
    * ``fraction`` (B, N): the step time at which the robot stopped, i.e. the fraction of its
      requested displacement it made (1 = unobstructed; a stopped group shares one; a robot
      that slid along another has 1 unless the slide hit something).
    * ``obstacle`` (B, N) int: index (in ``World.obstacles``) of the obstacle the robot
      touched, ``-1`` if none.
    * ``pushed`` (B, N) bool: a moving obstacle moved the robot's group, or a pushed robot
      bulldozed it (rule 4 of resolve).
    * ``crushed`` (B, N) bool: a moving obstacle reached the robot and no push could free
      its group (trapped against another obstacle or robots, held by absolute constraints,
      or run over): it was moved out of the obstacle by the shortest way, breaking its
      constraints if need be, so that it never ends a step inside an obstacle.
    * ``contacts`` (B, N) int: how many other robots the robot met during the step (pairs
      that touched and stopped or slid; 0 with ``robot_contact="off"``).
    """

    pos: np.ndarray
    collided: np.ndarray
    fraction: np.ndarray
    obstacle: np.ndarray
    pushed: np.ndarray
    crushed: np.ndarray
    contacts: np.ndarray | None = None
    #: (B, N) ``World.clearance`` of ``pos`` at ``t_new`` when asked for (``clearance=True``) and
    #: computed on the way (the single-env fast path where nobody stopped or met, so that
    #: ``collided``, ``pushed``, ``crushed`` and ``contacts`` are all zero); else ``None``
    clearance: np.ndarray | None = None

    @property
    def any_collision(self) -> np.ndarray:
        """(B,) some robot of the row collided."""
        return np.any(self.collided, axis=1)


def _group_labels(groups: object, n: int) -> np.ndarray:
    if type(groups) is np.ndarray and groups.shape == (n,):
        # (dtype.num and isnative name the type as dtype.str does, without formatting a string)
        key = (groups.dtype.num, groups.dtype.isnative, groups.tobytes())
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


#: serial batches (a single env) run rule 1 and the robots' broad phase in one launch
#: (``_contact_kernels.resolve_quick_kernel``); tests switch it off to compare with the two-kernel path
_QUICK = True
#: the constrained contact loop's passes in one launch each (``_contact_kernels.contact_pass_kernel``)
#: for teams of at most ``_contact_kernels.SMALL`` robots; False: the separate kernels and their glue
_FUSED_PASS = True
_NO_CLEARANCE = np.empty((0, 1))  # the quick kernel's clearance argument when none is asked for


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
    free: np.ndarray | Sequence[bool] | None = None,
    robot_contact: str | None = None,
    check: bool = True,
    clearance: bool = False,
) -> Resolution:
    """:meth:`World.resolve` (documented there)."""
    if check:
        old = world._pos("old_pos", old_pos)
        new = world._pos("new_pos", new_pos)
        t0, t1 = world._time("t_old", t_old), world._time("t_new", t_new)
    else:
        old, new, t0, t1 = old_pos, new_pos, t_old, t_new
    gl = _group_labels(groups, world.num_robots)
    backend = world._backend(backend or world.backend)
    mode = world._contact_mode(robot_contact)
    b_, n_ = old.shape[:2]
    skin = world.skin
    solid = mode != "off" and n_ > 1
    free_mask = _free_mask(free, gl, n_, project_fn)
    collided = np.zeros((b_, n_), dtype=bool)
    obstacle = np.empty((b_, n_), dtype=np.intp)
    obstacle.fill(-1)  # (np.full costs twice as much on the step's small arrays)
    pushed = np.zeros((b_, n_), dtype=bool)
    crushed = np.zeros((b_, n_), dtype=bool)
    contacts_n = np.zeros((b_, n_), dtype=np.int64)
    if world.num_parts == 0 and not solid:
        return Resolution(
            new.copy(), collided, np.ones((b_, n_)), obstacle, pushed, crushed, contacts_n
        )
    tab = world.table
    disp0, disp1 = world.part_displacement(t0), world.part_displacement(t1)
    meet = None  # rows where two paths may come near each other (rule 3)
    if world.num_parts == 0:
        c0 = np.full((b_, n_), np.inf)
        radius = world.robot_radius[None, :] + np.full((b_, 1), skin)
        alpha, part = np.ones((b_, n_)), np.full((b_, n_), -1, dtype=np.intp)
    elif backend == "fast" and _jit.enabled():
        d0, moving = _disp_arg(disp0)
        d1, _ = _disp_arg(disp1)
        args = (
            *_kernels.pack(tab), world._part_moves, _contiguous(old), _contiguous(new),
            d0, d1, moving, world.robot_radius, skin, _ZONE,
        )  # fmt: skip
        if _QUICK and b_ < _jit.PARALLEL_MIN_ROWS:
            # serial anyway: rule 1 and the robots' broad phase (counts, filled when nobody
            # stopped) in one launch
            counts = np.zeros(b_, dtype=np.int64)
            clear = np.empty((b_, n_)) if clearance else _NO_CLEARANCE
            c0, radius, alpha = np.empty((3, b_, n_))  # views of one block, each C-contiguous
            part = np.empty((b_, n_), dtype=np.int64)
            free_run = _jit.pick(_contact_kernels.resolve_quick_kernel, b_)(
                *args, solid, counts, clear, c0, radius, alpha, part
            )
            if free_run and solid and counts.any():
                meet = counts > 0
        else:
            c0, radius, alpha, part, _, _ = _jit.pick(_kernels.resolve_start_kernel, b_)(*args)
            free_run = alpha.min() >= 1.0 and c0.min() >= 0.0
            if free_run and solid:
                meet = contacts.rows_that_may_meet(old, new, new, world.robot_radius, skin)
        if free_run:
            # nobody stopped: paths end at new (rule 2 changes nothing)
            if meet is None or not meet.any():
                # nobody stopped, met or started overlapping: rules 2 to 4 change nothing
                return build(
                    Resolution, new.copy(), collided, alpha, obstacle, pushed, crushed, contacts_n,
                    clear if clearance and _QUICK and b_ < _jit.PARALLEL_MIN_ROWS else None,
                )  # fmt: skip
            if disp0 is None:
                # only robots meet (nothing moves to push them): rule 3 on the rows concerned
                return _robots_only(
                    world, old, new, meet, gl, free_mask, radius, project_fn, backend,
                    mode == "slide", alpha, collided, obstacle, pushed, crushed, contacts_n,
                )  # fmt: skip
    else:
        c0, radius, alpha, part = resolve_start(world, old, new, disp0, disp1, backend)
    hit = alpha < 1.0

    # rule 2: groups stop together and are re-projected
    ng = int(gl.max()) + 1
    fg = np.minimum(_group_min(alpha, gl, ng), 1.0)
    pos = new.copy()
    if np.any(fg < 1.0):
        pos, fg = _stop_groups(world, old, new, fg, gl, disp0, disp1, radius, project_fn, backend)
    fraction = fg[:, gl]

    # rule 3: robots are solid to each other (world.contacts)
    if not solid:
        meet = np.zeros(b_, dtype=bool)
    elif meet is None or np.any(fg < 1.0):  # paths other than old → new: look again
        meet = contacts.rows_that_may_meet(old, new, pos, world.robot_radius, skin)
    if np.any(meet):
        f_obstacles = fraction
        rows = np.flatnonzero(meet)
        if len(rows) == b_:
            pos, fraction, contacts_n, slide_part = _solid_robots(
                world, old, new, pos, fg, gl, free_mask, disp0, disp1, radius, project_fn,
                backend, mode == "slide",
            )  # fmt: skip
        else:  # only the rows where two paths come near each other (rows are independent)
            sub = lambda a: None if a is None else a[rows]  # noqa: E731
            got = _solid_robots(
                world, old[rows], new[rows], pos[rows], fg[rows], gl, free_mask, sub(disp0),
                sub(disp1), radius[rows], project_fn, backend, mode == "slide",
            )  # fmt: skip
            pos, fraction = pos.copy(), fraction.copy()
            pos[rows], fraction[rows], contacts_n[rows] = got[0], got[1], got[2]
            slide_part = np.full((b_, n_), -1, dtype=np.intp)
            slide_part[rows] = got[3]
        # a robot stopped by another before it reached the obstacle its sweep found did not hit it
        hit &= ~((fraction < f_obstacles) & (alpha > fraction + 1e-12))
        slid_hit = slide_part >= 0
        hit |= slid_hit
        part = np.where(slid_hit, slide_part, part)
    collided |= hit
    obstacle[hit] = world._part_obstacle[part[hit]]
    if world.num_parts == 0 or (disp0 is None and c0.min() >= 0.0):
        # no obstacle moves and nobody started inside one: nothing to push
        return Resolution(pos, collided, fraction, obstacle, pushed, crushed, contacts_n)

    # rule 4: moving obstacles push what they reach. A robot that made its whole relative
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
            world, pos, over, by_mover, gl, disp0, disp1, project_fn, backend, solid
        )
        pos = q
        pushed |= freed
        crushed |= stuck
        touched = hits >= 0
        collided |= touched
        obstacle[touched] = world._part_obstacle[hits[touched]]
    return Resolution(pos, collided, fraction, obstacle, pushed, crushed, contacts_n)


def _robots_only(
    world, old, new, meet, gl, free, radius, project_fn, backend, slide,
    fraction, collided, obstacle, pushed, crushed, met,
):  # fmt: skip
    """:func:`resolve` when no obstacle stopped anyone and none moves: rule 3 alone, on the
    rows where two paths come near each other (the general path gives the same)."""
    rows = np.flatnonzero(meet)
    ng = int(gl.max()) + 1
    pos = new.copy()
    fraction = fraction.copy()
    sub_pos, sub_f, sub_met, slide_part = _solid_robots(
        world, old[rows], new[rows], new[rows], np.ones((len(rows), ng)), gl, free, None,
        None, radius[rows], project_fn, backend, slide,
    )  # fmt: skip
    pos[rows], fraction[rows], met[rows] = sub_pos, sub_f, sub_met
    hb, hi = np.nonzero(slide_part >= 0)
    if len(hb):  # a slide ran into an obstacle
        collided[rows[hb], hi] = True
        obstacle[rows[hb], hi] = world._part_obstacle[slide_part[hb, hi]]
    return Resolution(pos, collided, fraction, obstacle, pushed, crushed, met)


def _work_rows(b: int, n: int) -> int:
    """The row count to pick a contact kernel's build by (:func:`formation_env._jit.pick`):
    B rows of N robots weigh like B·N/32 rows, so small teams stay on the serial build where
    waking the thread pool would cost more than the work (the builds agree bit for bit)."""
    return (b * n) // 32


def _group_min(values: np.ndarray, gl: np.ndarray, ng: int) -> np.ndarray:
    """(B, G) the smallest of ``values`` (B, N) over the members of each group."""
    if ng == gl.shape[0]:  # every robot its own group
        out = np.empty_like(values)
        out[:, gl] = values
        return out
    order = np.argsort(gl, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(gl[order]) != 0])
    return np.minimum.reduceat(values[:, order], starts, axis=1)


def _free_mask(free, gl: np.ndarray, n: int, project_fn) -> np.ndarray:
    """(N,) robots that may slide: ``free`` as given, else the robots alone in their group
    when there is no projection (with one, a lone robot may be held by a pin or a circle)."""
    if free is None:
        if project_fn is not None:
            return np.zeros(n, dtype=bool)
        return np.bincount(gl, minlength=n)[gl] == 1
    f = np.asarray(free)
    if f.shape != (n,) or f.dtype != bool:
        raise ShapeError(f"free: expected a bool per robot, shape ({n},), got {f.shape} {f.dtype}")
    return f


def _solid_robots(
    world: World, old, new, pos, fg, gl, free, disp0, disp1, radius, project_fn, backend, slide
):
    """Rule 3 of :meth:`resolve` (robot–robot contacts, :mod:`formation_env.world.contacts`).

    Starts from the paths rules 1–2 left (robots moving to ``pos`` (B, N, 2), groups stopped
    at ``fg`` (B, G)), applies the contact events, re-projects every constrained group that
    stopped earlier (rule 2 again, which may halve its fraction), and repeats with the new
    paths until nothing changes; after ``max_contact_passes`` the groups still changing stay
    where they were and a last pass stops every constrained group it touches at s = 0.

    Returns the positions (B, N, 2), each robot's fraction (its stop time, B × N), the
    number of robots each one touched (B, N) and the obstacle part that ended a slide (B, N).
    """
    b_, n_ = old.shape[:2]
    ng = fg.shape[1]
    constrained = np.zeros(ng, dtype=bool)
    if project_fn is not None:
        np.logical_or.at(constrained, gl, ~free)
    paths = contacts.Paths.stopped_at(old, pos, fg[:, gl])
    if backend == "fast" and _jit.enabled() and not np.any(constrained):
        # nobody needs re-projecting: one compiled pass does it all
        met = np.zeros((b_, n_), dtype=np.int64)
        slide_part = np.full((b_, n_), -1, dtype=np.int64)
        end = np.empty((b_, n_, 2))
        d0, moving = _disp_arg(disp0)
        d1, _ = _disp_arg(disp1)
        _jit.pick(_contact_kernels.solid_pass_kernel, _work_rows(b_, n_))(
            *_kernels.pack(world.table), world._part_moves, d0, d1, moving,
            paths.o, paths.e1, paths.s1, paths.v2, paths.tau, paths.slid, world.robot_radius,
            gl.astype(np.int64), ng, free, world.skin, _ZONE, bool(slide),
            world.max_contact_rounds, slide_part, met, end,
        )  # fmt: skip
        return end, paths.tau, met, slide_part.astype(np.intp)
    touched = []
    slide_part = np.full((b_, n_), -1, dtype=np.intp)
    # small teams on the fast backend: each pass in one launch, the pairs that met in a matrix
    met_pairs = None
    if _FUSED_PASS and backend == "fast" and _jit.enabled() and n_ <= _contact_kernels.SMALL:
        met_pairs = np.zeros((b_, n_, n_), dtype=bool)
        d0, moving = _disp_arg(disp0)
        d1, _ = _disp_arg(disp1)
        pass_args = (*_kernels.pack(world.table), world._part_moves, d0, d1, moving)
        gl64 = gl.astype(np.int64)

    def events(snap: np.ndarray) -> None:
        if met_pairs is not None:
            _jit.pick(_contact_kernels.contact_pass_kernel, _work_rows(b_, n_))(
                *pass_args, paths.o, paths.e1, paths.s1, paths.v2, paths.tau,
                paths.slid, world.robot_radius, gl64, ng, free, snap, world.skin, _ZONE,
                bool(slide), world.max_contact_rounds, slide_part, met_pairs,
            )  # fmt: skip
            return
        got, sp = _contact_pass(world, paths, gl, free, snap, slide, disp0, disp1, backend)
        touched.append(got)
        np.copyto(slide_part, sp, where=sp >= 0)

    no_snap = np.zeros(ng, dtype=bool)
    for _ in range(world.max_contact_passes):
        events(no_snap)
        if not np.any(constrained):
            break
        changed = constrained[None, :] & (_group_min(paths.tau, gl, ng) < fg)
        if not np.any(changed):
            break
        fg = np.where(changed, _group_min(paths.tau, gl, ng), fg)
        placed, fg = _stop_groups(
            world, old, new, fg, gl, disp0, disp1, radius, project_fn, backend,
            only=changed, base=paths.end(),
        )  # fmt: skip
        mem = changed[:, gl]
        f = fg[:, gl]
        paths.e1[mem] = placed[mem]
        paths.s1[mem] = f[mem]
        paths.tau[mem] = f[mem]
    else:
        # still changing: those groups stay where they were; a last pass stops at s = 0
        # (no re-projection needed there) every constrained group it touches
        mem = changed[:, gl]
        fg = np.where(changed, 0.0, fg)
        paths.e1[mem] = old[mem]
        paths.s1[mem] = 0.0
        paths.tau[mem] = 0.0
        events(constrained)
    if met_pairs is not None:
        if not met_pairs.any():  # nobody met: the paths are those of rules 1–2
            return pos, paths.tau, np.zeros((b_, n_), dtype=np.int64), slide_part
        met = met_pairs.sum(axis=2, dtype=np.int64) + met_pairs.sum(axis=1, dtype=np.int64)
        return paths.end(), paths.tau.copy(), met, slide_part
    pairs = np.concatenate(touched) if len(touched) > 1 else touched[0]
    if len(pairs) == 0:  # nobody met: the paths are those of rules 1–2
        return pos, paths.tau, np.zeros((b_, n_), dtype=np.int64), slide_part
    if len(touched) > 1:  # a pair may have met in several passes
        pairs = np.unique(pairs, axis=0)
    return paths.end(), paths.tau.copy(), contacts.contact_counts(pairs, (b_, n_)), slide_part


def _contact_pass(world: World, paths, gl, free, snap, slide, disp0, disp1, backend):
    """One run of the contact events on ``paths`` (in place): the compiled kernel on the fast
    backend, else the numpy reference (with pymunk's time of impact on the pymunk backend).
    Returns the pairs that touched (K, 3) and the part that ended each slide (B, N)."""
    if backend == "fast" and _jit.enabled():
        return _contact_pass_compiled(world, paths, gl, free, snap, slide, disp0, disp1)

    def sweep_slides(rows, robots, start, end, s_a):
        return piece_sweep(world, rows, robots, start, end, s_a, disp0, disp1, backend)

    return contacts.contact_events(
        paths,
        world.robot_radius,
        gl,
        free,
        snap,
        world.skin,
        slide,
        sweep_slides,
        max_rounds=world.max_contact_rounds,
        toi=contacts.pymunk_toi if backend == "pymunk" else None,
    )


def _contact_pass_compiled(world: World, paths, gl, free, snap, slide, disp0, disp1):
    """:func:`_contact_pass` with the kernels of :mod:`formation_env.world._contact_kernels`."""
    b_, n_ = paths.tau.shape
    may = slide & free[None, :] & ~paths.slid
    ext = contacts.reach(paths, may)
    ext += world.robot_radius[None, :] + world.skin
    counts = np.empty(b_, dtype=np.int64)
    order = np.empty((b_, n_), dtype=np.int64)
    _jit.pick(_contact_kernels.broad_count_kernel, _work_rows(b_, n_))(paths.o, ext, counts, order)
    total = int(counts.sum())
    if total == 0:
        return np.zeros((0, 3), dtype=np.intp), np.full((b_, n_), -1, dtype=np.intp)
    offsets = np.zeros(b_ + 1, dtype=np.int64)
    offsets[1:] = np.cumsum(counts)
    pi = np.empty(total, dtype=np.int64)
    pj = np.empty(total, dtype=np.int64)
    _jit.pick(_contact_kernels.broad_fill_kernel, _work_rows(b_, n_))(
        paths.o, ext, order, offsets, pi, pj
    )
    pb = np.repeat(np.arange(b_), counts)
    big_r, zone = contacts.pair_margins(paths.o, world.robot_radius, world.skin, pb, pi, pj)
    touched = np.zeros(total, dtype=bool)
    slide_part = np.full((b_, n_), -1, dtype=np.int64)
    d0, moving = _disp_arg(disp0)
    d1, _ = _disp_arg(disp1)
    _jit.pick(_contact_kernels.contact_events_kernel, _work_rows(b_, n_))(
        *_kernels.pack(world.table), world._part_moves, d0, d1, moving,
        paths.o, paths.e1, paths.s1, paths.v2, paths.tau, paths.slid, world.robot_radius,
        gl.astype(np.int64), int(gl.max()) + 1, free, snap, world.skin, _ZONE, bool(slide),
        world.max_contact_rounds, offsets, pi, pj, big_r, zone, touched, slide_part,
    )  # fmt: skip
    pairs = np.stack([pb[touched], pi[touched], pj[touched]], axis=1).astype(np.intp)
    return pairs, slide_part.astype(np.intp)


def piece_sweep(world: World, rows, robots, start, end, s_a, disp0, disp1, backend):
    """Rule 1 of :meth:`resolve` for M path pieces (a slide): robots ``robots`` (M,) of rows
    ``rows`` moving from ``start`` at step time ``s_a`` (M,) to ``end`` at s = 1 (M, 2), the
    moving parts travelling linearly from their pose at ``s_a`` to the one at ``t_new``.
    Returns the contact fraction of the piece ``alpha`` (M,) (1 = free) and the ``part`` hit."""
    m_ = len(rows)
    alpha = np.ones(m_)
    part = np.full(m_, -1, dtype=np.intp)
    if m_ == 0 or world.num_parts == 0:
        return alpha, part
    tab = world.table
    skin = world.skin
    rr = world.robot_radius[robots]
    delta = end - start
    own = np.linalg.norm(delta, axis=-1)
    if disp0 is None:
        da = db = None
        length = np.repeat(own[:, None], world.num_parts, axis=1)
        cut = rr + own + 3 * skin
    else:
        da = disp0[rows] + s_a[:, None, None] * (disp1[rows] - disp0[rows])
        db = disp1[rows]
        dd = db - da  # (M, P, 2)
        rel = delta[:, None, :] - dd
        length = np.where(world._part_moves[None, :], np.linalg.norm(rel, axis=-1), own[:, None])
        cut = rr + own + np.sqrt(np.max(np.sum(dd * dd, axis=-1), axis=1)) + 3 * skin
    c0p = part_distances(tab, start[:, None, :], da, cut[:, None])[:, 0, :] - rr[:, None]
    zm, zp = np.nonzero(c0p < _ZONE * skin)
    c0 = np.full(m_, np.inf)
    np.minimum.at(c0, zm, c0p[zm, zp])
    inward = np.zeros(m_, dtype=bool)
    part_in = np.full(m_, -1, dtype=np.intp)
    if len(zm):
        x_rest = start[zm] if da is None else start[zm] - da[zm, zp]
        _, n0, _ = pair_query(tab, zp, x_rest, normals=True)
        rel_z = delta[zm] if da is None else delta[zm] - (db - da)[zm, zp]
        into = np.sum(n0 * rel_z, axis=-1) < -1e-9 * length[zm, zp]
        inward[zm[into]] = True
        part_in[zm[into]] = zp[into]
    close = c0 < _ZONE * skin
    margin = np.full(m_, skin)
    margin[close] = c0[close] - np.maximum(0.5 * np.abs(c0[close]), 1e-12)
    radius = np.maximum(rr + margin, 0.0)
    pm, pp = np.nonzero(~inward[:, None] & (length > 0) & (c0p - length <= margin[:, None] + 1e-12))
    if len(pm):
        end_rest = end[pm] if db is None else end[pm] - db[pm, pp]
        c_end = pair_query(tab, pp, end_rest)[0] - rr[pm]
        keep = 0.5 * (c0p[pm, pp] + c_end - length[pm, pp]) <= margin[pm] + 1e-12
        pm, pp = pm[keep], pp[keep]
    if len(pm):
        step = delta[pm] if da is None else delta[pm] - (db - da)[pm, pp]
        a = _toi(
            world, backend, rows[pm], pp, start[pm], start[pm] + step, radius[pm],
            None if da is None else da[pm, pp],
        )  # fmt: skip
        np.minimum.at(alpha, pm, a)
        win = np.isfinite(a) & (a <= alpha[pm])
        part[pm[win]] = pp[win]
    alpha[inward] = 0.0
    part[inward] = part_in[inward]
    return alpha, part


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


def _stop_groups(
    world: World,
    old,
    new,
    fg,
    gl,
    disp0,
    disp1,
    radius,
    project_fn,
    backend,
    only=None,
    base=None,
):
    """Rule 2 of :meth:`resolve`: stopped groups at their fraction, projected and re-checked.

    With ``only`` (B, G) bool, just those groups are placed (the other robots keep ``base``
    (B, N, 2)); returns positions (B, N, 2) and the fractions (B, G) after any halving."""
    check_radius = None  # the re-check's radius, needed only once a projection moved someone
    pos = new
    sel = None if only is None else only[:, gl]
    for attempt in range(world.max_bisections + 1):
        f = fg[:, gl]
        stopped = f < 1.0
        pos = _stopped_at(old, new, f, stopped)
        if sel is not None:
            pos = np.where(sel[..., None], pos, base)
            stopped = stopped & sel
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
        if check_radius is None:
            rr = world.robot_radius[None, :]
            margin = radius - rr
            check_radius = np.maximum(rr + margin - 0.5 * np.abs(margin), 0.0)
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


def _stopped_at(old, new, f, stopped):
    """Where each robot is when its path old → new (B, N, 2) stops at fraction ``f`` (B, N):
    ``old + f (new − old)`` where ``stopped``, ``old`` where f = 0, ``new`` elsewhere — computed
    for the stopped robots only (the same values as ``np.where`` over the whole batch, which
    costs a few full-batch temporaries when few robots stop)."""
    pos = new.copy()
    bi, ii = np.nonzero(stopped)
    if len(bi):
        fs = f[bi, ii]
        o = old[bi, ii]
        p = o + fs[:, None] * (new[bi, ii] - o)
        zero = fs == 0.0
        p[zero] = o[zero]
        pos[bi, ii] = p
    return pos


_PUSH_DIRS = 6  # along the motion, the contact normal, then ±45° and ±90° from the motion


def _push(world: World, pos, over, by_mover, gl, disp0, disp1, project_fn, backend, solid):
    """Rule 4 of :meth:`resolve` for every group with a member overlapped at ``t_new`` by a
    moving part (``over`` (B, N)) or reached by one during the step (``by_mover`` (B, N), the
    part, −1 if none). Groups of one row are pushed in turn (lowest label first), each seeing
    where the ones before it went; groups of different rows at once.

    Returns new positions (B, N, 2), pushed and crushed flags (B, N) and the part that
    touched each robot (B, N) (−1 if none).
    """
    b_, n_ = over.shape
    ng = int(gl.max()) + 1
    out = pos.copy()
    pushed = np.zeros((b_, n_), dtype=bool)
    crushed = np.zeros((b_, n_), dtype=bool)
    hits = np.full((b_, n_), -1, dtype=np.intp)
    pending = np.zeros((b_, ng), dtype=bool)
    ob, oi = np.nonzero(over | (by_mover >= 0))
    pending[ob, gl[oi]] = True
    first_round = True
    while np.any(pending):
        rows = np.flatnonzero(np.any(pending, axis=1))
        labels = np.argmax(pending[rows], axis=1)
        pending[rows, labels] = False
        sel = np.zeros((b_, n_), dtype=bool)
        sel[rows] = gl[None, :] == labels[:, None]
        now_over = over & sel
        if not first_round:  # an earlier push of the row may have freed (or moved) them
            sb, sn = np.nonzero(now_over)
            c = _clearances(world, out[sb, sn], sb, sn, disp1)
            now_over[sb, sn] = np.any(c < 0.0, axis=1)
        first_round = False
        swept = np.where(sel, by_mover, -1)
        if not (np.any(now_over) or np.any(swept >= 0)):
            continue
        out, freed, stuck, touched = _push_groups(
            world, out, now_over, swept, gl, disp0, disp1, project_fn, backend, solid
        )
        pushed |= freed
        crushed |= stuck
        hits = np.where(touched >= 0, touched, hits)
    return out, pushed, crushed, hits


def _clearances(world: World, x, rows, robots, disp1, cut=None) -> np.ndarray:
    """(M, P) clearance of robots ``robots`` of rows ``rows`` at ``x`` (M, 2) to every part at ``t_new``."""
    rm = world.robot_radius[robots]
    d1 = None if disp1 is None else disp1[rows]
    cutoff = (rm + 2 * world.skin)[:, None] if cut is None else cut
    return part_distances(world.table, x[:, None, :], d1, cutoff)[:, 0, :] - rm[:, None]


def _push_groups(world: World, pos, over, by_mover, gl, disp0, disp1, project_fn, backend, solid):
    """Rule 4 for groups of different rows at once (at most one per row): see :func:`resolve`."""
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
    jb = groups[:, 0]  # each job's row
    rm = world.robot_radius[mi]
    p0 = pos[mb, mi]
    d1 = None if disp1 is None else disp1[mb]  # (M, P, 2)
    c_start = _clearances(world, p0, mb, mi, disp1)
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
    travel = np.zeros(nj)
    if disp0 is not None:
        move = disp1[jb, p_star] - disp0[jb, p_star]
        travel = np.linalg.norm(move, axis=1)
        along_motion = travel > 0
        base = np.where(
            along_motion[:, None], move / np.where(along_motion, travel, 1.0)[:, None], normal
        )
    # a push moves a group at most about twice as far as the obstacle moved (plus how deep
    # it was in), and never against the obstacle's motion: anything else is no push, the
    # robot is crushed
    depth = np.zeros(nj)
    np.maximum.at(depth, mj, np.maximum(-c_start.min(axis=1), 0.0))
    cap = 2.0 * (travel + depth) + 4.0 * skin
    # along the obstacle's motion first, then the shortest way out, then further from the motion
    dirs = [base, normal]
    for k in (1, -1, 2, -2, 3, -3, 4):
        c, s = np.cos(k * np.pi / 4), np.sin(k * np.pi / 4)
        dirs.append(
            np.stack([c * base[:, 0] - s * base[:, 1], s * base[:, 0] + c * base[:, 1]], axis=1)
        )
    done = np.zeros(nj, dtype=bool)
    gmem = gl[None, :] == groups[:, 1][:, None]  # (J, N) the job's own group
    for k_dir, d_j in enumerate(dirs[:_PUSH_DIRS]):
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
                        world, backend, mb[pm], pp, p0[pm], d_m[pm], rm[pm] + skin,
                        d1[pm, pp], disp1,
                    ),
                )  # fmt: skip
        for it in range(world.max_push_iterations + 1):
            q = p0 + shift[mj][:, None] * d_m
            c = _clearances(world, q, mb, mi, disp1)
            need = (c < 0.5 * skin) & live[mj][:, None]
            if not np.any(need) or it == world.max_push_iterations:
                break
            pm, pp = np.nonzero(need)
            grow = np.zeros(nj)
            exits = _exit_along(
                world, backend, mb[pm], pp, q[pm], d_m[pm], rm[pm] + skin,
                None if d1 is None else d1[pm, pp], disp1,
            )  # fmt: skip
            np.maximum.at(grow, mj[pm], exits)
            shift += grow
        # against the obstacle's motion is not a push: the obstacle ran over the robot
        backwards = along_motion & (np.sum(d_j * base, axis=1) < -1e-9)
        cand = live & (shift <= cap) & ~backwards
        cand[np.unique(mj[np.any(need, axis=1)])] = False
        if not np.any(cand):
            continue
        # the job's row after the push: its group shifted, robots in the way bulldozed
        row_pos = pos[jb]  # (J, N, 2)
        shifts = np.where(gmem, shift[:, None], 0.0)
        if solid:
            shifts = _bulldoze(world, row_pos, d_j, shifts, gl, cand)
        moved = (shifts > 0.0) | gmem
        q_row = row_pos + shifts[..., None] * d_j[:, None, :]
        if project_fn is not None:
            jobs = np.flatnonzero(cand)
            proj = np.asarray(project_fn(q_row[jobs]).pos, dtype=np.float64)
            touched_g = np.zeros((len(jobs), ng), dtype=bool)
            jj, kk = np.nonzero(moved[jobs])
            touched_g[jj, gl[kk]] = True
            take = touched_g[:, gl]
            q_row[jobs] = np.where(take[..., None], proj, q_row[jobs])
            moved[jobs] |= take
        bad = ~cand.copy()
        # the group: outside every obstacle, along a path that crosses only its pushers
        q = q_row[mj, mi]
        c = _clearances(world, q, mb, mi, disp1)
        bad_m = np.any(c < 0.0, axis=1) & cand[mj]
        bad_m |= _push_blocked(world, q, p0, rm, mb, pusher, c_start, c, disp1, cand[mj], backend)
        bad[mj[bad_m]] = True
        # the robots it bulldozed (and their groups): outside everything, crossing nothing
        bj, bk = np.nonzero(moved & ~gmem & cand[:, None])
        if len(bj):
            rows_b = jb[bj]
            x0, x1 = row_pos[bj, bk], q_row[bj, bk]
            c0b = _clearances(world, x0, rows_b, bk, disp1)
            c1b = _clearances(world, x1, rows_b, bk, disp1)
            # a bulldozed robot the obstacle reached too may leave through it
            own = c0b < 0.0
            blocked = np.any(c1b < 0.0, axis=1) | _push_blocked(
                world, x1, x0, world.robot_radius[bk], rows_b, own, c0b, c1b, disp1,
                np.ones(len(bj), dtype=bool), backend,
            )  # fmt: skip
            bad[bj[blocked]] = True
        if solid:
            bad |= _robots_overlap(world, q_row, moved) & cand
        ok = cand & ~bad
        for j in np.flatnonzero(ok):
            out[jb[j]] = np.where(moved[j][:, None], q_row[j], out[jb[j]])
            pushed[jb[j]] |= moved[j] & np.any(q_row[j] != row_pos[j], axis=-1)
        done |= ok
    # no push frees the group: crushed. Its overlapped robots leave the obstacles by the
    # shortest way out that stays clear of everything (constraints or not)
    fail = ~done[mj] & ((swept >= 0) | np.any(overlap, axis=1))
    crushed[mb[~done[mj]], mi[~done[mj]]] = True
    if np.any(fail):
        idx = np.flatnonzero(fail)
        out = _relocate(world, out, mb[idx], mi[idx], base[mj[idx]], pusher[idx], disp1, backend)
    return out, pushed, crushed, hits


def _bulldoze(world: World, row_pos, d, shifts, gl, active) -> np.ndarray:
    """(J, N) shifts along unit ``d`` (J, 2) of every robot of each job's row (positions
    ``row_pos`` (J, N, 2)) such that the shifted ones (``shifts`` (J, N) > 0) push the robots
    in their way: a robot k ahead of a robot j moving further must move at least
    shift_j − δ_jk, δ_jk the gap between them along d (∞ if j's path misses k); a constrained
    group moves as one (its largest shift). All motions are along one d, so no path crosses."""
    out = shifts.copy()
    jobs = np.flatnonzero(active & np.any(shifts > 0.0, axis=1))
    if len(jobs) == 0:
        return out
    rad = world.robot_radius
    reach = out[jobs].max(axis=1)
    ext = 0.5 * reach[:, None] + rad[None, :] + world.skin
    pb, pi, pj = contacts.broad_pairs(row_pos[jobs], ext)
    # both directions of each candidate pair: pusher a, pushee k
    a = np.concatenate([pi, pj])
    k = np.concatenate([pj, pi])
    jb = jobs[np.concatenate([pb, pb])]
    y = row_pos[jb, k] - row_pos[jb, a]
    yd = np.sum(y * d[jb], axis=-1)
    yy = np.sum(y * y, axis=-1)
    big_r = rad[a] + rad[k] + world.skin
    disc = yd * yd - yy + big_r * big_r
    gap = np.where((yd > 0.0) & (disc >= 0.0), yd - np.sqrt(np.maximum(disc, 0.0)), np.inf)
    gap = np.maximum(gap, 0.0)
    ng = int(gl.max()) + 1
    for _ in range(out.shape[1] + 1):
        need = out[jb, a] - gap
        before = out.copy()
        np.maximum.at(out, (jb, k), np.where(need > 0.0, need, 0.0))
        gmax = np.zeros((out.shape[0], ng))
        np.maximum.at(gmax, (slice(None), gl), out)
        np.maximum(out, np.where(np.bincount(gl, minlength=ng)[gl] > 1, gmax[:, gl], 0.0), out=out)
        if np.array_equal(out, before):
            break
    return out


def _robots_overlap(world: World, q_row, moved) -> np.ndarray:
    """(J,) some robot of a job's row overlaps a robot the job moved (positions ``q_row`` (J, N, 2))."""
    j_, n_ = moved.shape
    out = np.zeros(j_, dtype=bool)
    rows = np.flatnonzero(np.any(moved, axis=1))
    if len(rows) == 0 or n_ < 2:
        return out
    ext = np.broadcast_to(world.robot_radius, (len(rows), n_))
    pb, pi, pj = contacts.broad_pairs(q_row[rows], ext)
    keep = moved[rows[pb], pi] | moved[rows[pb], pj]
    pb, pi, pj = pb[keep], pi[keep], pj[keep]
    gap = np.linalg.norm(q_row[rows[pb], pi] - q_row[rows[pb], pj], axis=-1)
    bad = gap < world.robot_radius[pi] + world.robot_radius[pj]
    out[rows[pb[bad]]] = True
    return out


def _relocate(world: World, pos, rows, robots, base, pusher, disp1, backend) -> np.ndarray:
    """Move crushed robots (rows, robots (C,)) out of every obstacle and robot by the shortest
    of 16 ways (``base`` (C, 2) turned by k·22.5°), preferring paths that cross no obstacle
    but their pushers (``pusher`` (C, P)); one robot of a row at a time. Constraints are not
    kept: a crushed robot leaves its formation rather than stay inside an obstacle."""
    out = pos.copy()
    skin = world.skin
    rad = world.robot_radius
    rank = np.zeros(len(rows), dtype=np.intp)
    for r in np.unique(rows):
        at = np.flatnonzero(rows == r)
        rank[at] = np.arange(len(at))
    ang = np.arange(16) * (np.pi / 8)
    for turn in range(int(rank.max(initial=-1)) + 1):
        idx = np.flatnonzero(rank == turn)
        c_, k_ = len(idx), 16
        rb = np.repeat(rows[idx], k_)
        ri = np.repeat(robots[idx], k_)
        bx, by = np.repeat(base[idx, 0], k_), np.repeat(base[idx, 1], k_)
        ca, sa = np.tile(np.cos(ang), c_), np.tile(np.sin(ang), c_)
        d = np.stack([ca * bx - sa * by, sa * bx + ca * by], axis=1)
        p0 = out[rb, ri]
        shift = np.zeros(len(rb))
        others = out[rb]  # (C·16, N, 2)
        clear = np.zeros(len(rb), dtype=bool)
        for _ in range(4 * world.max_push_iterations + 1):
            q = p0 + shift[:, None] * d
            c = _clearances(world, q, rb, ri, disp1)
            need = c < 0.5 * skin
            rel = q[:, None, :] - others
            big_r = rad[ri][:, None] + rad[None, :] + skin
            dist2 = np.sum(rel * rel, axis=-1)
            near = dist2 < big_r * big_r
            near[np.arange(len(rb)), ri] = False
            clear = ~np.any(need, axis=1) & ~np.any(near, axis=1)
            if np.all(clear):
                break
            grow = np.zeros(len(rb))
            pm, pp = np.nonzero(need)
            if len(pm):
                exits = _exit_along(
                    world, backend, rb[pm], pp, q[pm], d[pm], rad[ri[pm]] + skin,
                    None if disp1 is None else disp1[rb[pm], pp], disp1,
                )  # fmt: skip
                np.maximum.at(grow, pm, exits)
            nm, nk = np.nonzero(near)
            if len(nm):
                # leave the disc of radius R around robot k along d: the larger root
                y = rel[nm, nk]
                yd = np.sum(y * d[nm], axis=-1)
                disc = yd * yd - dist2[nm, nk] + big_r[nm, nk] ** 2
                np.maximum.at(grow, nm, -yd + np.sqrt(np.maximum(disc, 0.0)) + 0.5 * skin)
            shift += np.where(clear, 0.0, grow)
        c_a = _clearances(world, p0, rb, ri, disp1)
        c_q = _clearances(world, q, rb, ri, disp1)
        crosses = _push_blocked(
            world, q, p0, rad[ri], rb, np.repeat(pusher[idx], k_, axis=0), c_a, c_q, disp1,
            clear, backend,
        )  # fmt: skip
        cost = np.where(clear, shift, np.inf) + np.where(crosses, 1e30, 0.0)
        best = np.argmin(cost.reshape(c_, k_), axis=1)
        pick = np.arange(c_) * k_ + best
        ok = np.isfinite(cost[pick])
        out[rows[idx[ok]], robots[idx[ok]]] = q[pick[ok]]
    return out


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
