"""Robot–robot contacts within one step (DESIGN §4 step 9): robots are solid to each other.

**Paths.** Within a step every robot follows a path that is piecewise linear in the step
time s ∈ [0, 1] (:class:`Paths`): piece 1 runs from its start ``o`` to ``e1``, reached at
``s1``; a robot that slid continues from ``e1`` with velocity ``v2`` (per unit s); it stops
at ``tau`` and rests there:

    x(s) = X(min(s, tau)),   X(s) = o + (s / s1)(e1 − o) for s < s1,  else e1 + (s − s1) v2.

A robot that nothing stops has s1 = tau = 1 and e1 = its target; a group stopped by an
obstacle has s1 = tau = its fraction and e1 = its re-projected position.

**Broad phase** (:func:`broad_pairs`): each robot's path lies in a disc around its start
of radius ``reach``; sort-and-sweep of those discs (grown by the radius and the skin) along
the axis of larger spread lists the candidate pairs, O(N log N + pairs).

**Narrow phase** (:func:`pair_hits`): between the breakpoints of two paths (their s1 and
tau) the relative motion d(s) = x_i − x_j is linear, so the first s with |d(s)| = R_ij,
approaching, is the smaller root of a quadratic (closed-form time of impact, in the stable
form s = C / (−b + √(b² − a C))). R_ij = r_i + r_j + m_ij keeps the ``skin`` m = skin
between robots; a pair that starts closer than ``ZONE·skin`` (resting in contact) touches at
once if it approaches, and otherwise keeps its current gap as m, so it may part but never
closes in: gaps never creep (the distance between two linear motions is convex in s).

**Events** (:func:`contact_events`): rounds; in each, every candidate pair's first contact
is found and the contacts that are the earliest of both robots' groups are applied. A robot
*moving into* its partner at contact (velocity along the normal towards it) reacts: it
slides along the contact tangent (``mode="slide"``; free robots only, once per step, with a
single contact at that instant, the slide swept against the obstacles too), else its whole
group stops at the contact time. Stops only shorten paths and a robot slides at most once,
so the rounds end; after ``max_rounds`` the robots that still collide stop at s = 0 (their
start, which is feasible), which ends them for certain. At the end no pair is closer than
R_ij − round-off at any s.

The numpy code here is the reference; :mod:`formation_env.world._contact_kernels` runs the
same rounds per batch row (compiled), and the ``pymunk`` backend answers the time of impact
with ``Circle.segment_query`` in the pair's relative frame.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pymunk

__all__ = [
    "ZONE",
    "Paths",
    "broad_pairs",
    "candidate_pairs",
    "contact_events",
    "pair_hits",
    "pair_margins",
    "rows_that_may_meet",
]

ZONE = 1.001  # a start gap below ZONE·skin counts as "in contact" (as for obstacles)
APPROACH_TOL = 1e-9  # relative approach speed below this (of |d||w|) is tangential motion
# a contact within END_TOL (step time) of the end of an interval belongs to the next one: a
# pair stopped exactly at contact must not find that contact again through round-off
END_TOL = 1e-12
# a path that would come closer than R by less than GRAZE·R only grazes: no contact (two robots
# sliding along one tangent meet exactly at R, where round-off would decide either way)
GRAZE = 1e-9
SLIDE_MIN = 1e-9  # a slide whose tangent speed is below this fraction of the speed is a stop


@dataclass
class Paths:
    """The paths of B × N robots within one step (see the module docstring); updated in place.

    ``o``, ``e1``, ``v2`` (B, N, 2) [length, length per step]; ``s1``, ``tau`` (B, N) in
    [0, 1]; ``slid`` (B, N) bool.
    """

    o: np.ndarray
    e1: np.ndarray
    s1: np.ndarray
    v2: np.ndarray
    tau: np.ndarray
    slid: np.ndarray

    @staticmethod
    def stopped_at(old: np.ndarray, end: np.ndarray, f: np.ndarray) -> Paths:
        """Straight paths from ``old`` reaching ``end`` at ``f`` (B, N) and resting there."""
        f = np.array(f, dtype=np.float64)
        return Paths(
            np.array(old, dtype=np.float64),
            np.array(end, dtype=np.float64),
            f,
            np.zeros_like(old, dtype=np.float64),
            f.copy(),
            np.zeros(f.shape, dtype=bool),
        )

    def position(self, s: np.ndarray | float, rows=slice(None), robots=slice(None)) -> np.ndarray:
        """x(s) of the selected robots (``s`` broadcast against the selection)."""
        return path_position(
            self.o[rows, robots], self.e1[rows, robots], self.s1[rows, robots],
            self.v2[rows, robots], self.tau[rows, robots], s,
        )  # fmt: skip

    def end(self) -> np.ndarray:
        """(B, N, 2) where every robot ends the step, x(1)."""
        return self.position(1.0)


def path_position(o, e1, s1, v2, tau, s) -> np.ndarray:
    """x(s) = X(min(s, tau)) for arrays of paths (any matching leading shape)."""
    s = np.minimum(s, tau)
    first = s < s1
    frac = np.where(first, s / np.where(first, s1, 1.0), 0.0)
    on1 = o + frac[..., None] * (e1 - o)
    on2 = e1 + (s - s1)[..., None] * v2
    return np.where(first[..., None], on1, on2)


def path_velocity(o, e1, s1, v2, tau, m) -> np.ndarray:
    """Velocity (per unit s) on the open interval around ``m`` that holds no breakpoint."""
    first = m < s1
    v1 = (e1 - o) / np.where(first, s1, 1.0)[..., None]
    v = np.where(first[..., None], v1, v2)
    return np.where((m >= tau)[..., None], 0.0, v)


def reach(paths: Paths, may_slide: np.ndarray) -> np.ndarray:
    """(B, N) radius around ``o`` that holds the whole path, now and after any later slide.

    A slide from s* keeps the remaining length, so a robot that may still slide stays within
    |e1 − o| / s1 (its full speed over the step) of its start."""
    d = paths.e1 - paths.o
    d1 = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
    v = paths.v2
    r = d1 + (1.0 - paths.s1) * np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1])
    if not np.any(may_slide):
        return r
    full = np.where(paths.s1 > 0, d1 / np.where(paths.s1 > 0, paths.s1, 1.0), 0.0)
    return np.where(may_slide, np.maximum(r, full), r)


def broad_pairs(o: np.ndarray, ext: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate pairs (rows b, robots i < j) whose discs (centre ``o`` (B, N, 2), radius
    ``ext`` (B, N)) overlap: sort-and-sweep along the axis of larger spread of each row."""
    b_, n_ = ext.shape
    if n_ < 2:
        z = np.zeros(0, dtype=np.intp)
        return z, z, z
    spread = o.max(axis=1) - o.min(axis=1)  # (B, 2)
    axis = (spread[:, 1] > spread[:, 0]).astype(np.intp)
    c = np.take_along_axis(o, axis[:, None, None], axis=2)[..., 0]  # (B, N)
    lo, hi = c - ext, c + ext
    order = np.argsort(lo, axis=1, kind="stable")
    lo_s = np.take_along_axis(lo, order, axis=1)
    hi_s = np.take_along_axis(hi, order, axis=1)
    # rows stacked on one sorted axis: row b shifted by b·width, wider than any row's extent
    base = float(lo.min())
    width = float(hi.max()) - base + 1.0
    shift = width * np.arange(b_)[:, None]
    keys = (lo_s - base + shift).reshape(-1)
    slack = 1e-9 * width * b_
    end = np.searchsorted(keys, (hi_s - base + shift + slack).reshape(-1), side="right")
    end = end.reshape(b_, n_) - n_ * np.arange(b_)[:, None]
    first = np.arange(n_)[None, :] + 1
    cnt = np.maximum(end - first, 0)
    rows = np.repeat(np.arange(b_), cnt.sum(axis=1))
    k = np.repeat(np.tile(np.arange(n_), b_), cnt.reshape(-1))
    start = np.repeat((np.cumsum(cnt.reshape(-1)) - cnt.reshape(-1)), cnt.reshape(-1))
    k2 = k + 1 + (np.arange(len(k)) - start)
    i, j = order[rows, k], order[rows, k2]
    gap = np.linalg.norm(o[rows, i] - o[rows, j], axis=-1)
    keep = gap <= ext[rows, i] + ext[rows, j]
    rows, i, j = rows[keep], i[keep], j[keep]
    return rows, np.minimum(i, j), np.maximum(i, j)


def candidate_pairs(o: np.ndarray, ext: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`broad_pairs` on the compiled kernels where they are on (same pairs; rows
    ascending, within a row in sweep order). For any neighbour search over discs, e.g. a
    local law's repulsion and contact graph: ``o`` (B, N, 2) centres, ``ext`` (B, N) radii."""
    from formation_env import _jit
    from formation_env.world import _contact_kernels as ck

    if not _jit.enabled():
        return broad_pairs(o, ext)
    o = np.ascontiguousarray(o, dtype=np.float64)
    ext = np.ascontiguousarray(np.broadcast_to(ext, o.shape[:2]), dtype=np.float64)
    b_ = o.shape[0]
    counts = np.empty(b_, dtype=np.int64)
    order = np.empty(o.shape[:2], dtype=np.int64)
    rows = (b_ * o.shape[1]) // 32  # by work: see collision._work_rows
    _jit.pick(ck.broad_count_kernel, rows)(o, ext, counts, order)
    offsets = np.zeros(b_ + 1, dtype=np.int64)
    offsets[1:] = np.cumsum(counts)
    pi = np.empty(int(offsets[-1]), dtype=np.int64)
    pj = np.empty(int(offsets[-1]), dtype=np.int64)
    _jit.pick(ck.broad_fill_kernel, rows)(o, ext, order, offsets, pi, pj)
    return np.repeat(np.arange(b_), counts), pi.astype(np.intp), pj.astype(np.intp)


def rows_that_may_meet(
    old: np.ndarray, new: np.ndarray, pos: np.ndarray, radius: np.ndarray, skin: float
) -> np.ndarray:
    """(B,) rows in which two robots could meet at all this step: a path from ``old`` never
    leaves the disc of radius max(|new − old|, |pos − old|) (its target, its re-projected
    stop, or a slide, which keeps at most the full step). Rows without a candidate pair skip
    the contact pass, which is then a no-op."""
    from formation_env import _jit
    from formation_env.world import _contact_kernels as ck

    b_ = old.shape[0]
    if old.shape[1] < 2:
        return np.zeros(b_, dtype=bool)
    if _jit.enabled():
        counts = np.empty(b_, dtype=np.int64)
        rows = (b_ * old.shape[1]) // 32  # by work: see collision._work_rows
        _jit.pick(ck.quick_count_kernel, rows)(old, new, pos, radius, float(skin), counts)
        return counts > 0
    d1 = np.linalg.norm(new - old, axis=-1)
    d2 = np.linalg.norm(pos - old, axis=-1)
    ext = np.maximum(d1, d2) + radius[None, :] + skin
    pb = broad_pairs(old, ext)[0]
    out = np.zeros(b_, dtype=bool)
    out[pb] = True
    return out


def pair_margins(
    o: np.ndarray, radius: np.ndarray, skin: float, b: np.ndarray, i: np.ndarray, j: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Contact distance R (M,) of each pair and whether it starts in the contact zone (M,).

    R = r_i + r_j + skin; a pair that starts closer (in the zone, gap g0 < ZONE·skin) keeps
    R = r_i + r_j + min(skin, g0): it may part, but it stops the moment it would close in, so
    gaps never creep below where they were (and round-off cannot make them shrink step by step)."""
    r = radius[i] + radius[j]
    g0 = np.linalg.norm(o[b, i] - o[b, j], axis=-1) - r
    zone = g0 < ZONE * skin
    m = np.where(zone, np.minimum(skin, g0), skin)
    return r + m, zone


def _interval_hits(d, w, length, big_r, zone0, toi=None):
    """First s ∈ [0, length) (inf if none) with |d + s w| = R reached while approaching.

    A contact at the end of an interval (to ``END_TOL``) belongs to the next one, where the
    velocities that meet it are known. ``toi`` (the pymunk narrow phase) answers for the
    pairs that approach from apart."""
    a = np.sum(w * w, axis=-1)
    bq = np.sum(d * w, axis=-1)
    dd = np.sum(d * d, axis=-1)
    c = dd - big_r * big_r
    approach = (length > 0.0) & (bq < -APPROACH_TOL * np.sqrt(a * dd))
    at_once = approach & ((c <= 0.0) | zone0)
    disc = bq * bq - a * c  # = a (R² − closest²) on the line of motion
    query = approach & ~at_once & (disc > 2.0 * GRAZE * a * big_r * big_r)
    if toi is not None:
        s = np.full(length.shape, np.inf)
        if np.any(query):
            s[query] = toi(d[query], w[query], length[query], big_r[query])
    else:
        s = c / np.where(query, -bq + np.sqrt(np.where(query, disc, 0.0)), 1.0)
        s = np.where(query, s, np.inf)
    hit = np.where(query & (s < length - END_TOL), s, np.inf)
    return np.where(at_once, 0.0, hit)


def pair_hits(
    paths: Paths,
    b: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    big_r: np.ndarray,
    zone: np.ndarray,
    toi: Callable | None = None,
):
    """First contact of each pair (rows ``b``, robots ``i``, ``j`` (M,)) along their paths.

    Returns ``t`` (M,) the step time of contact (inf if none), ``n`` (M, 2) the unit normal
    from i to j there, and the velocities ``vi``, ``vj`` (M, 2) just after it. ``toi``
    (optional, the pymunk narrow phase) replaces the closed-form root for the intervals that
    approach from apart: ``toi(d, w, length, R) -> s`` (inf if none).
    """
    m_ = len(b)
    pi = (paths.o[b, i], paths.e1[b, i], paths.s1[b, i], paths.v2[b, i], paths.tau[b, i])
    pj = (paths.o[b, j], paths.e1[b, j], paths.s1[b, j], paths.v2[b, j], paths.tau[b, j])
    knots = np.stack([np.zeros(m_), np.ones(m_), pi[2], pi[4], pj[2], pj[4]], axis=1).clip(0.0, 1.0)
    knots.sort(axis=1)
    lo, hi = knots[:, :-1], knots[:, 1:]  # (M, 5) intervals between breakpoints
    mid = 0.5 * (lo + hi)
    xi = path_position(*(p[:, None] for p in pi), lo)
    xj = path_position(*(p[:, None] for p in pj), lo)
    vi = path_velocity(*(p[:, None] for p in pi), mid)
    vj = path_velocity(*(p[:, None] for p in pj), mid)
    d, w = xi - xj, vi - vj
    length = hi - lo
    rr = np.broadcast_to(big_r[:, None], lo.shape)
    s = _interval_hits(d, w, length, rr, zone[:, None] & (lo == 0.0), toi)
    # intervals are in time order and a hit lies within its interval: the first finite one
    k = np.argmax(np.isfinite(s), axis=1)
    ar = np.arange(m_)
    s_k = s[ar, k]
    t = np.where(np.isfinite(s_k), lo[ar, k] + s_k, np.inf)
    dh = d[ar, k] + np.where(np.isfinite(s_k), s_k, 0.0)[:, None] * w[ar, k]
    nd = np.linalg.norm(dh, axis=-1)
    nw = np.linalg.norm(w[ar, k], axis=-1)
    n = np.where(
        (nd > 0.0)[:, None],
        -dh / np.where(nd > 0.0, nd, 1.0)[:, None],
        w[ar, k] / np.where(nw > 0.0, nw, 1.0)[:, None],
    )
    return t, n, vi[ar, k], vj[ar, k]


def pymunk_toi(d: np.ndarray, w: np.ndarray, length: np.ndarray, big_r: np.ndarray) -> np.ndarray:
    """Time of impact by pymunk: a circle of radius R swept from d to d + length·w against a
    point at the origin (``Circle.segment_query`` of a zero-radius circle), inf if none."""
    body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
    point = pymunk.Circle(body, 0.0)
    point.cache_bb()
    out = np.full(len(length), np.inf)
    ends = d + length[:, None] * w
    for m, (a, e, r) in enumerate(zip(d.tolist(), ends.tolist(), big_r.tolist())):
        info = point.segment_query(tuple(a), tuple(e), r)
        if info is not None:
            out[m] = info.alpha * length[m]
    return out


def contact_events(
    paths: Paths,
    radius: np.ndarray,
    groups: np.ndarray,
    free: np.ndarray,
    snap: np.ndarray,
    skin: float,
    slide: bool,
    sweep_slides: Callable,
    *,
    max_rounds: int,
    margins: tuple | None = None,
    toi: Callable | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Apply robot–robot contacts to ``paths`` (in place) until no pair collides (numpy reference).

    Args:
        paths: the robots' paths (B, N).
        radius: (N,) robot radii; groups: (N,) labels 0..G−1 (robots that stop together).
        free: (N,) robots that may slide (no constraint, holonomic vehicle).
        snap: (G,) groups that stop at s = 0 instead of at contact (their stop would need a
            re-projection nobody will make: the last pass of :func:`resolve`).
        skin: the gap kept between robots [length]; slide: slide instead of stopping.
        sweep_slides: ``(rows, robots, start, end, s_a) -> (alpha, part)``, rule 1 of resolve
            for slide pieces from ``start`` at step time ``s_a`` to ``end`` at s = 1.
        max_rounds: rounds before the robots still colliding stop at s = 0.
        margins: (b, i, j, R, zone) of the candidate pairs, if known (else computed here).
        toi: optional narrow phase (:func:`pymunk_toi`).

    Returns:
        ``touched`` (K, 3) the distinct pairs (row, i, j) that met this step and
        ``slide_part`` (B, N) the obstacle part that stopped a slide (−1 if none).
    """
    b_, n_ = paths.tau.shape
    slide_part = np.full((b_, n_), -1, dtype=np.intp)
    ng = int(groups.max()) + 1 if n_ else 0
    touched = np.zeros((0, 3), dtype=np.intp)
    if margins is None:
        may = slide & free[None, :] & ~paths.slid
        ext = reach(paths, may) + radius[None, :] + skin
        pb, pi_, pj = broad_pairs(paths.o, ext)
        big_r, zone = pair_margins(paths.o, radius, skin, pb, pi_, pj)
    else:
        pb, pi_, pj, big_r, zone = margins
    rounds = 0
    m_ = len(pb)
    t, n = np.full(m_, np.inf), np.zeros((m_, 2))
    vi, vj = np.zeros((m_, 2)), np.zeros((m_, 2))
    stale = np.ones(m_, dtype=bool)  # pairs whose paths changed since their hit was found
    while m_:
        k = np.flatnonzero(stale)
        if len(k):
            t[k], n[k], vi[k], vj[k] = pair_hits(
                paths, pb[k], pi_[k], pj[k], big_r[k], zone[k], toi
            )
        before = (paths.tau.copy(), paths.slid.copy())
        live = np.isfinite(t)
        if not np.any(live):
            break
        rounds += 1
        fallback = rounds > max_rounds
        first = np.full((b_, n_), np.inf)
        np.minimum.at(first, (pb, pi_), t)
        np.minimum.at(first, (pb, pj), t)
        gfirst = np.full((b_, ng), np.inf)
        np.minimum.at(gfirst, (slice(None), groups), first)
        app = live & (t <= gfirst[pb, groups[pi_]]) & (t <= gfirst[pb, groups[pj]])
        touched = np.concatenate([touched, np.stack([pb[app], pi_[app], pj[app]], axis=1)])
        into_i = np.sum(vi * n, axis=-1) > 0.0
        into_j = np.sum(vj * n, axis=-1) < 0.0
        neither = ~into_i & ~into_j
        ri, rj = app & (into_i | neither), app & (into_j | neither)
        # the reacting robots: (row, robot, normal towards the partner, time)
        rb = np.concatenate([pb[ri], pb[rj]])
        rk = np.concatenate([pi_[ri], pj[rj]])
        rn = np.concatenate([n[ri], -n[rj]])
        rt = np.concatenate([t[ri], t[rj]])
        count = np.zeros((b_, n_), dtype=np.intp)
        np.add.at(count, (rb, rk), 1)
        can = (
            (slide and not fallback)
            & free[rk]
            & ~paths.slid[rb, rk]
            & (rt < paths.s1[rb, rk])
            & (count[rb, rk] == 1)
        )
        v1 = (paths.e1[rb, rk] - paths.o[rb, rk]) / np.where(can, paths.s1[rb, rk], 1.0)[:, None]
        vt = v1 - np.sum(v1 * rn, axis=-1)[:, None] * rn
        can &= np.linalg.norm(vt, axis=-1) > SLIDE_MIN * np.linalg.norm(v1, axis=-1)
        stop_b, stop_k, stop_t = rb[~can], rk[~can], rt[~can]
        stop_t = np.where(fallback | snap[groups[stop_k]], 0.0, stop_t)
        gstop = np.full((b_, ng), np.inf)
        np.minimum.at(gstop, (stop_b, groups[stop_k]), stop_t)
        np.minimum(paths.tau, gstop[:, groups], out=paths.tau)
        sb, sk, st, sv = rb[can], rk[can], rt[can], vt[can]
        if len(sb):
            x = paths.position(st, sb, sk)
            paths.e1[sb, sk] = x
            paths.s1[sb, sk] = st
            paths.v2[sb, sk] = sv
            paths.slid[sb, sk] = True
            alpha, part = sweep_slides(sb, sk, x, x + (1.0 - st)[:, None] * sv, st)
            paths.tau[sb, sk] = np.where(alpha < 1.0, st + alpha * (1.0 - st), 1.0)
            slide_part[sb, sk] = np.where(alpha < 1.0, part, -1)
        changed = (paths.tau != before[0]) | (paths.slid != before[1])
        stale = changed[pb, pi_] | changed[pb, pj]
    if len(touched):
        touched = np.unique(touched, axis=0)
    return touched, slide_part


def contact_counts(touched: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(B, N) int: how many distinct partners each robot met (pairs of ``touched`` (K, 3))."""
    if len(touched) == 0:
        return np.zeros(shape, dtype=np.int64)
    rows = np.concatenate([touched[:, 0], touched[:, 0]])
    robots = np.concatenate([touched[:, 1], touched[:, 2]])
    flat = np.bincount(rows * shape[1] + robots, minlength=shape[0] * shape[1])
    return flat.reshape(shape).astype(np.int64)


class _Unmoved:
    """A projection that leaves the positions as they are (``project_fn`` of the warm-up)."""

    def __init__(self, pos: np.ndarray) -> None:
        self.pos = pos


def warmup(rows: Sequence[int] | None = None) -> None:
    """Compile (or load from numba's cache) the contact kernels for batches of ``rows`` rows
    (default: one and ``PARALLEL_MIN_ROWS``, the serial and parallel builds): a tiny head-on pair
    and a slide next to a wall, so that no rollout pauses to compile them."""
    from formation_env import _jit
    from formation_env.world.shapes import SegmentObstacle
    from formation_env.world.world import World

    if not _jit.enabled():
        return
    for b in rows if rows is not None else (1, _jit.PARALLEL_MIN_ROWS):
        world = World([SegmentObstacle([0.0, -0.2], [4.0, -0.2], thickness=0.0)], [0.1] * 3, b)
        old = np.tile([[0.0, 0.0], [1.0, 0.05], [3.0, 1.0]], (b, 1, 1))
        new = np.tile([[3.0, 0.1], [1.0, 0.05], [2.0, 1.0]], (b, 1, 1))
        world.resolve(old, new, 0.0, 0.0, [0, 1, 2])
        # robots 0 and 1 one constrained group (re-projected when it stops): the contact pass
        # of the constrained loop
        world.resolve(old, new, 0.0, 0.0, [0, 0, 1], project_fn=_Unmoved)
