"""numba kernels of the environment's per-step bookkeeping (see :mod:`formation_env._jit`).

:func:`reward_kernel` computes success and the six weighted reward terms of DESIGN §7 in one
pass per row, with the formulas of the numpy reference in
:meth:`formation_env.envs.core.FormationCore._rewards_numpy`; :func:`team_kernel` the distances
and formation errors, :func:`observe_kernel` the observation. :func:`bookkeeping_kernel` runs
the three (and the glue between them) in one pass per row for ``FormationCore.step``, with the
same per-row functions, so its results are theirs bit for bit.
"""

from __future__ import annotations

import numpy as np

from formation_env._jit import chunk, inline, kernel, prange
from formation_env.law._constrained import _hol_eval, _maxabs
from formation_env.law._kernels import _block_curvature_row


@inline
def _rewards_row(  # one row of :func:`_rewards`
    b,
    dist,
    pdist,
    prev,
    gmask,
    ferr,
    coll,
    hol_vel,
    actions,
    before,
    tol,
    ftol,
    has_form,
    w,
    shared,
    n_goal,
    ret_prev,
    terms,
    reward,
    success,
    first,
    ret,
    hit,
):
    n = dist.shape[1]
    na = actions.shape[2]
    far = 0.0
    worst = 0.0
    for i in range(n):
        if gmask[i] and dist[b, i] > far:
            far = dist[b, i]
        if ferr[b, i] > worst:
            worst = ferr[b, i]
    ok = far < tol and (worst < ftol or not has_form)
    success[b] = ok
    first[b] = ok and not before[b]
    res = -w[3] * hol_vel[b]
    bonus = w[5] * (1.0 if first[b] else 0.0)
    for i in range(n):
        prog = prev[b, i] - pdist[b, i] if gmask[i] else 0.0
        en = 0.0
        for k in range(na):
            a = min(max(actions[b, i, k], -1.0), 1.0)
            en += a * a
        terms[0, b, i] = w[0] * prog
        terms[1, b, i] = -w[1] * ferr[b, i]
        terms[2, b, i] = -w[2] * coll[b, i]
        terms[3, b, i] = res
        terms[4, b, i] = -w[4] * en
        terms[5, b, i] = bonus
    if shared:
        for k in (0, 1, 2, 4):
            acc = 0.0
            for i in range(n):
                acc += terms[k, b, i]
            acc = acc / n_goal if k == 0 else acc / n
            for i in range(n):
                terms[k, b, i] = acc
    total = 0.0
    any_hit = False
    for i in range(n):
        r = 0.0
        for k in range(6):
            r += terms[k, b, i]
        reward[b, i] = r
        total += r
        any_hit = any_hit or coll[b, i] > 0
    ret[b] = ret_prev[b] + total / n
    hit[b] = any_hit


def _rewards(
    dist,
    pdist,
    prev,
    gmask,
    ferr,
    coll,
    hol_vel,
    actions,
    before,
    tol,
    ftol,
    has_form,
    w,
    shared,
    n_goal,
    ret_prev,
    terms,
    reward,
    success,
    first,
    ret,
    hit,
):
    """Success and the six weighted reward terms of DESIGN §7, every row."""
    for b in prange(dist.shape[0]):
        _rewards_row(
            b, dist, pdist, prev, gmask, ferr, coll, hol_vel, actions, before, tol, ftol, has_form, w, shared,
            n_goal, ret_prev, terms, reward, success, first, ret, hit,
        )  # fmt: skip


reward_kernel = kernel(_rewards)


@inline
def _team_row(b, pos, goal, slots, shift, centroid, wgt, dist, ferr, ferr_norm):
    """One row of :func:`_team`."""
    n = pos.shape[1]
    mx = 0.0
    my = 0.0
    sx = 0.0
    sy = 0.0
    for i in range(n):
        mx += pos[b, i, 0]
        my += pos[b, i, 1]
        sx += slots[i, 0] + shift[b, i, 0]
        sy += slots[i, 1] + shift[b, i, 1]
    mx /= n
    my /= n
    sx /= n
    sy /= n
    if centroid:
        cx = 0.0
        cy = 0.0
        for i in range(n):
            cx += wgt[i] * pos[b, i, 0]
            cy += wgt[i] * pos[b, i, 1]
        d = np.sqrt((cx - goal[b, 0]) ** 2 + (cy - goal[b, 1]) ** 2)
    for i in range(n):
        if centroid:
            dist[b, i] = d
        else:
            ex = pos[b, i, 0] - (goal[b, 0] + slots[i, 0] + shift[b, i, 0])
            ey = pos[b, i, 1] - (goal[b, 1] + slots[i, 1] + shift[b, i, 1])
            dist[b, i] = np.sqrt(ex * ex + ey * ey)
        fx = (pos[b, i, 0] - mx) - (slots[i, 0] + shift[b, i, 0] - sx)
        fy = (pos[b, i, 1] - my) - (slots[i, 1] + shift[b, i, 1] - sy)
        ferr[b, i, 0] = fx
        ferr[b, i, 1] = fy
        ferr_norm[b, i] = np.sqrt(fx * fx + fy * fy)


def _team(pos, goal, slots, shift, centroid, wgt, dist, ferr, ferr_norm):
    """Distance to the goal (B, N) and formation error (B, N, 2) and its norm (B, N): the numpy
    reference is ``FormationCore._distance`` and ``FormationCore.formation_error``."""
    for b in prange(pos.shape[0]):
        _team_row(b, pos, goal, slots, shift, centroid, wgt, dist, ferr, ferr_norm)


team_kernel = kernel(_team)


@inline
def _slog(x):
    return np.sign(x) * np.log1p(abs(x))


@inline
def _obs_own(b, i, pos, goal, slots, shift, vel, heading, ferr, row):
    """Columns 0–9 of robot i's observation (DESIGN §6): its offset from its slot and from the
    goal, its velocity, its heading's cos and sin, the team's formation error."""
    row[0] = pos[b, i, 0] - (goal[b, 0] + slots[i, 0] + shift[b, i, 0])
    row[1] = pos[b, i, 1] - (goal[b, 1] + slots[i, 1] + shift[b, i, 1])
    row[2] = pos[b, i, 0] - goal[b, 0]
    row[3] = pos[b, i, 1] - goal[b, 1]
    row[4] = vel[b, i, 0]
    row[5] = vel[b, i, 1]
    row[6] = np.cos(heading[b, i])
    row[7] = np.sin(heading[b, i])
    row[8] = ferr[b, i, 0]
    row[9] = ferr[b, i, 1]


@inline
def _obs_rest(b, i, col, lidar, nrays, h, curv, mu_min, spectrum, clip, row, out):
    """The columns after the neighbours (lidar from ``col``, then the spectrum), and the clipped
    row written to ``out[b, i]``."""
    for r in range(nrays):
        row[col + r] = lidar[b, i, r]
    col += nrays
    if spectrum:
        row[col] = h[b, i, 0]
        row[col + 1] = h[b, i, 1]
        row[col + 2] = _slog(curv[b, i, 0])
        row[col + 3] = _slog(curv[b, i, 1])
        row[col + 4] = _slog(mu_min[b])
    for c in range(out.shape[2]):
        out[b, i, c] = min(max(row[c], -clip), clip)


@inline
def _observe_row(b, pos, goal, slots, shift, vel, heading, ferr, k, nearest, lidar, nrays, h, curv,
                 mu_min, spectrum, clip, out, row, rel, dist, order):
    """One row of :func:`_observe` (``row``, ``rel``, ``dist``, ``order``: scratch)."""
    n = pos.shape[1]
    for i in range(n):
        _obs_own(b, i, pos, goal, slots, shift, vel, heading, ferr, row)
        col = 10
        if k > 0:
            m = 0
            for j in range(n):
                if j != i:
                    rel[m, 0] = pos[b, j, 0] - pos[b, i, 0]
                    rel[m, 1] = pos[b, j, 1] - pos[b, i, 1]
                    dist[m] = np.sqrt(rel[m, 0] * rel[m, 0] + rel[m, 1] * rel[m, 1])
                    order[m] = m
                    m += 1
            if nearest:  # stable insertion sort by distance
                for a in range(1, m):
                    c = order[a]
                    z = a
                    while z > 0 and dist[order[z - 1]] > dist[c]:
                        order[z] = order[z - 1]
                        z -= 1
                    order[z] = c
            for a in range(k):
                row[col + 2 * a] = rel[order[a], 0]
                row[col + 2 * a + 1] = rel[order[a], 1]
            col += 2 * k
        _obs_rest(b, i, col, lidar, nrays, h, curv, mu_min, spectrum, clip, row, out)


def _observe(
    pos,
    goal,
    slots,
    shift,
    vel,
    heading,
    ferr,
    k,
    nearest,
    lidar,
    nrays,
    h,
    curv,
    mu_min,
    spectrum,
    clip,
    out,
    nchunk,
):
    """The observation blocks of ``observation_layout`` into ``out`` (B, N, D) float32, clipped
    to ±clip, rows in ``nchunk`` chunks (:func:`formation_env._jit.nchunk`). The numpy reference
    is ``FormationCore._observe_numpy``."""
    nb, n = pos.shape[0], pos.shape[1]
    dim = out.shape[2]
    for ch in prange(nchunk):
        r0, r1 = chunk(ch, nchunk, nb)
        row = np.empty(dim)
        rel = np.empty((max(n - 1, 1), 2))
        dist = np.empty(max(n - 1, 1))
        order = np.empty(max(n - 1, 1), dtype=np.int64)
        for b in range(r0, r1):
            _observe_row(b, pos, goal, slots, shift, vel, heading, ferr, k, nearest, lidar, nrays, h, curv,
                         mu_min, spectrum, clip, out, row, rel, dist, order)


observe_kernel = kernel(_observe)


@inline
def _nan_to_num(x):
    """``np.nan_to_num`` of one float: NaN → 0, ±inf → ±the largest float."""
    if x != x:
        return 0.0
    if x == np.inf:
        return 1.7976931348623157e308
    if x == -np.inf:
        return -1.7976931348623157e308
    return x


def _bookkeeping(
    pos, goal, slots, shift, centroid, wgt, pdist_in, has_pdist,
    prev, gmask, coll_i, hit_b, contacts, hol_kernel, hk, hi, hp, hol_res, vel_res, actions, before, tol, ftol,
    has_form, w, shared, n_goal, ret_prev,
    vel, heading, k, nearest, lidar, nrays, h, hess, mass, mu, spectrum, clip,
    steps_prev, max_cycles, term_success, term_collision,
    dist, ferr, ferr_norm, pdist, coll, hol_vel, terms, reward, success, first, ret, hit, curv, out,
    steps, terminated, truncated, reached, nchunk,
):
    """One pass per row of the env step's bookkeeping, fused: team errors (:func:`_team`), the
    collision count, rewards (:func:`_rewards`) and the observation (:func:`_observe`) of the new
    state, with the same per-row code (bit for bit the three kernels and their glue), and the
    robots' own curvature ``curv`` (B, N, 2) from the Hessian ``hess`` (as
    ``law._kernels.block_curvature_kernel``). ``pdist_in`` is the progress distance where it is not
    the straight one (``has_pdist``); ``mu`` (B, m) the modal spectrum, whose first entry the
    observation reads (as ``np.nan_to_num``). With ``hol_kernel`` the holonomic residual
    max |c(X)| is computed here into ``hol_res`` from the compiled law's tables (``hk``, ``hi``,
    ``hp``); the episode ends (steps, terminated, truncated, reached) as ``FormationCore.step``.
    Rows in ``nchunk`` chunks (:func:`formation_env._jit.nchunk`), one set of scratch each."""
    nb, n = pos.shape[0], pos.shape[1]
    dim = out.shape[2]
    mu_min = np.empty(nb)
    for ch in prange(nchunk):
        r0, r1 = chunk(ch, nchunk, nb)
        c = np.empty(hk.shape[0])
        row = np.empty(dim)
        rel = np.empty((max(n - 1, 1), 2))
        dst = np.empty(max(n - 1, 1))
        order = np.empty(max(n - 1, 1), dtype=np.int64)
        for b in range(r0, r1):
            if hol_kernel:
                _hol_eval(pos[b], hk, hi, hp, c, c[:0].reshape((0, 0)), True, False)
                hol_res[b] = _maxabs(c)
            _team_row(b, pos, goal, slots, shift, centroid, wgt, dist, ferr, ferr_norm)
            _block_curvature_row(b, hess, mass, curv)
            for i in range(n):
                pdist[b, i] = pdist_in[b, i] if has_pdist else dist[b, i]
                coll[b, i] = np.float64((1 if hit_b[b, i] else 0) + contacts[b, i])
                coll_i[b, i] = (1 if hit_b[b, i] else 0) + contacts[b, i]
            hol_vel[b] = hol_res[b] + vel_res[b]
            _rewards_row(
                b, dist, pdist, prev, gmask, ferr_norm, coll, hol_vel, actions, before, tol, ftol, has_form, w,
                shared, n_goal, ret_prev, terms, reward, success, first, ret, hit,
            )  # fmt: skip
            mu_min[b] = _nan_to_num(mu[b, 0]) if mu.shape[1] > 0 else 0.0
            _observe_row(b, pos, goal, slots, shift, vel, heading, ferr, k, nearest, lidar, nrays, h, curv,
                         mu_min, spectrum, clip, out, row, rel, dst, order)
            steps[b] = steps_prev[b] + 1
            terminated[b] = (success[b] and term_success) or (hit[b] and term_collision)
            truncated[b] = steps[b] >= max_cycles and not terminated[b]
            reached[b] = before[b] or success[b]


bookkeeping_kernel = kernel(_bookkeeping)
