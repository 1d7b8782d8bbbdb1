"""Compiled kernels of the constrained law (DESIGN §4 steps 2–8 with constraints), row by row.

The numpy code is the definition and stays the reference:

* :func:`span_kernel` — :func:`formation_env.law.span._span_modes` with holonomic constraints
  (steps 2–3): one SVD of Δ M^(−1/2) per row gives the M-orthonormal tangent basis and the field
  multipliers ν; the reduced pencil of J − Σ ν_k ∇²c_k, its modes, and h;
* :func:`step_kernel` — :func:`formation_env.law.step._stage` (steps 4–7: λ, the least change in
  the step's metric with linear velocity rows, turn-then-move for vehicles including a car's
  (v, ω) fixed point, group saturation that keeps descent) and, for an Euler step, the move and
  :func:`formation_env.law.projection.project_positions` (step 8, M-weighted Newton);
* :func:`reproject_kernel` — RK4's averaged velocity re-projected (``step._reproject``);
* :func:`hol_multipliers_kernel` — the holonomic rows' share of step 5's multipliers, which
  ``step_kernel`` leaves to it so that they are computed only when a caller reads them;
* :func:`project_kernel`, :func:`residual_kernel` — the position projection and max |c(X)| alone.

Rank decisions use singular values, as the reference does (relative tolerances ``rank_tol`` and
``rcond``): a one-sided (Hestenes) Jacobi SVD of the small row stacks, accurate at singular
configurations, and a Householder complement of the row space for the tangent basis. Any basis
of the same subspace gives the same h, μ and projections (the reference's own tests check it), so
results equal the reference to rounding. Nonlinear (quadratic) velocity rows and constraint
classes this module does not know keep the numpy path (:func:`pack` returns ``None``).

Constraint tables (built once per model by :func:`pack`): holonomic rows ``hk`` (K,) kind,
``hi`` (K, 3) robots, ``hp`` (K, 5) parameters; linear formation velocity rows ``vk`` (F,),
``vi`` (F, 2); the vehicles' no-slip robots ``sr`` (S,); vehicles ``vkind`` (N,) and ``vpar``
(N, 5) = v_max, ω_max, wheel speed max, track width, max turn curvature (tan δ_max / L).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from formation_env import _jit
from formation_env._jit import inline, kernel, prange
from formation_env.law._kernels import _sym_eig_t

#: Whether the constrained law runs compiled (with ``formation_env._jit.enabled()``). On by
#: default: the kernels equal the numpy path to rounding (``tests/law/test_constrained_kernels.py``);
#: closed-loop rollouts amplify rounding, so recorded evaluations were regenerated with it on.
#: ``FORMATION_ENV_CONSTRAINED_JIT=0`` (or :func:`set_enabled`) keeps the numpy constrained law
#: while the rest stays compiled.
_enabled = os.environ.get("FORMATION_ENV_CONSTRAINED_JIT", "1") not in ("", "0")


def enabled() -> bool:
    """True when the constrained law runs its compiled kernels (needs the kernels on as well)."""
    return _enabled and _jit.enabled()


def set_enabled(flag: bool) -> bool:
    """Switch the compiled constrained law on or off; returns the previous setting."""
    global _enabled
    previous, _enabled = _enabled, bool(flag)
    return previous

# holonomic row kinds
H_CIRCLE, H_DIST, H_RELX, H_RELY, H_PINX, H_PINY, H_LINE, H_COLLINEAR = range(8)
# linear velocity row kinds
V_PURSUIT, V_NOSLIP = 0, 1

_HOLONOMIC, _UNICYCLE, _DIFF, _CAR = 0, 1, 2, 3  # vehicles.HOLONOMIC … CAR


# ----------------------------------------------------------------------------- packing


@dataclass(frozen=True)
class Tables:
    """The constraint and vehicle tables of one model (see the module docstring)."""

    hk: np.ndarray
    hi: np.ndarray
    hp: np.ndarray
    vk: np.ndarray
    vi: np.ndarray
    sr: np.ndarray
    vkind: np.ndarray
    vpar: np.ndarray
    groups: np.ndarray
    num_groups: int
    singletons: bool
    has_car: bool
    needs_modes: bool
    wsize: int  # scratch floats per chunk of rows (:func:`workspace_size`)
    #: whether the solves try the full-rank QR first: False where the holonomic rows are redundant
    #: at every configuration (:func:`_redundant`), so the attempt would always fail
    qr_first: bool
    num_velocity: int  # linear velocity rows: formation rows and no-slip rows
    span_args: tuple  # the model's constant arguments of span_kernel
    stage_args: tuple  # the model's constant arguments of step_kernel

    @property
    def num_holonomic(self) -> int:
        return int(self.hk.shape[0])


def _redundant(model) -> bool:
    """Whether the holonomic rows of ``model`` are dependent at generic configurations (two random
    ones, both rank deficient: say a rigid set of more than 2N − 3 distances, such as
    rigid_transport's six distances of four robots). Their solves then never take the full-rank
    QR; a table that is only singular at special configurations still tries it first."""
    from formation_env.law.constraints import stack_holonomic

    if not model.holonomic:
        return False
    rng = np.random.default_rng(0)
    for _ in range(2):
        pos = rng.normal(0.0, 1.0, (1, model.num_robots, 2))
        jac = stack_holonomic(model.holonomic, pos)[1][0]
        if np.linalg.matrix_rank(jac) == jac.shape[0]:
            return False
    return True


def pack(model) -> Tables | None:
    """The tables of ``model`` (a :class:`~formation_env.law.step.FormationModel`), or ``None``
    when some constraint has no compiled form (nonlinear velocity rows, user classes)."""
    from formation_env.law import constraints as C

    hk, hi, hp = [], [], []

    def row(kind, robots, params):
        hk.append(kind)
        hi.append((list(robots) + [0, 0, 0])[:3])
        hp.append((list(params) + [0.0] * 5)[:5])

    for con in model.holonomic:
        t = type(con)
        if t is C.CircleConstraint:
            r = float(con.radius)
            row(H_CIRCLE, [con.robot], [con.center[0], con.center[1], r, r**2, 2 * r])
        elif t is C.DistanceConstraint:
            ln = float(con.length)
            row(H_DIST, [con.i, con.j], [ln, ln**2, 2 * ln])
        elif t is C.RigidConstraint:
            for (i, j), ln in zip(con.pairs, con.lengths):
                ln = float(ln)
                row(H_DIST, [int(i), int(j)], [ln, ln**2, 2 * ln])
        elif t is C.RelativePositionConstraint:
            row(H_RELX, [con.i, con.j], [con.offset[0]])
            row(H_RELY, [con.i, con.j], [con.offset[1]])
        elif t is C.PinConstraint:
            row(H_PINX, [con.robot], [con.point[0]])
            row(H_PINY, [con.robot], [con.point[1]])
        elif t is C.LineConstraint:
            nrm = con.normal
            row(H_LINE, [con.robot], [con.point[0], con.point[1], nrm[0], nrm[1]])
        elif t is C.CollinearConstraint:
            row(H_COLLINEAR, [con.a, con.m, con.b], [])
        else:
            return None
    vk, vi = [], []
    for con in model.velocity:
        t = type(con)
        if t in (C.PursuitConstraint, C.TowingConstraint):
            vk.append(V_PURSUIT)
            vi.append((con.follower, con.target))
        elif t is C.NoSlipConstraint:
            vk.append(V_NOSLIP)
            vi.append((con.robot, 0))
        else:  # nonlinear rows and linear classes without a compiled form: the numpy path
            return None
    veh = model.vehicles
    sr = np.array([c.robot for c in veh.no_slip_constraints()], dtype=np.int64)
    vpar = np.stack(
        [veh.v_max, veh.omega_max, veh.wheel_speed_max, veh.track_width, veh.turn_curvature_max], 1
    ).astype(np.float64)
    groups = np.asarray(model.groups, dtype=np.int64)
    ng = int(groups.max()) + 1
    k = len(hk)
    p = model.params
    out = Tables(
        np.array(hk, dtype=np.int64),
        np.array(hi, dtype=np.int64).reshape(k, 3),
        np.array(hp, dtype=np.float64).reshape(k, 5),
        np.array(vk, dtype=np.int64),
        np.array(vi, dtype=np.int64).reshape(len(vk), 2),
        sr,
        np.ascontiguousarray(veh.kind, dtype=np.int64),
        np.ascontiguousarray(vpar),
        groups,
        ng,
        ng == model.num_robots,
        bool(veh.has_car),
        bool(vk or sr.size),
        workspace_size(2 * model.num_robots, k, len(vk) + int(sr.size)),
        not _redundant(model),
        len(vk) + int(sr.size),
        (),
        (),
    )
    for a in (out.hk, out.hi, out.hp, out.vk, out.vi, out.sr, out.vkind, out.vpar, out.groups):
        a.setflags(write=False)
    mc = model.mass_coord[None]
    span_args = (
        mc, out.hk, out.hi, out.hp, True, float(p.mu_floor), float(p.tau), float(p.rank_tol), out.qr_first
    )
    stage_args = (
        float(p.tau), mc, float(p.mu_floor), out.hk, out.hi, out.hp, out.vk, out.vi, out.sr, out.vkind,
        out.vpar, out.groups, out.num_groups, out.singletons, out.has_car, int(p.car_iterations),
        float(p.projection_tol), int(p.projection_max_iter), out.qr_first,
    )
    object.__setattr__(out, "span_args", span_args)
    object.__setattr__(out, "stage_args", stage_args)
    return out


# ----------------------------------------------------------------------------- constraint rows


@inline
def _hol_eval(p, hk, hi, hp, c, jac, want_c, want_jac):
    """Residuals c (K,) and Jacobian rows jac (K, 2N) of the holonomic table at ``p`` (N, 2), with
    the formulas of the numpy constraints (``_CircleRun``, ``_DistanceRun``, …)."""
    kk = hk.shape[0]
    if want_jac:
        for r in range(kk):
            for a in range(jac.shape[1]):
                jac[r, a] = 0.0
    for r in range(kk):
        kind = hk[r]
        if kind == H_CIRCLE:
            a = hi[r, 0]
            ex = p[a, 0] - hp[r, 0]
            ey = p[a, 1] - hp[r, 1]
            if want_c:
                c[r] = (ex * ex + ey * ey - hp[r, 3]) / hp[r, 4]
            if want_jac:
                jac[r, 2 * a] += ex / hp[r, 2]
                jac[r, 2 * a + 1] += ey / hp[r, 2]
        elif kind == H_DIST:
            i = hi[r, 0]
            j = hi[r, 1]
            ex = p[j, 0] - p[i, 0]
            ey = p[j, 1] - p[i, 1]
            if want_c:
                c[r] = (ex * ex + ey * ey - hp[r, 1]) / hp[r, 2]
            if want_jac:
                ux = ex / hp[r, 0]
                uy = ey / hp[r, 0]
                jac[r, 2 * j] += ux
                jac[r, 2 * j + 1] += uy
                jac[r, 2 * i] += -ux
                jac[r, 2 * i + 1] += -uy
        elif kind == H_RELX or kind == H_RELY:
            d = 0 if kind == H_RELX else 1
            i = hi[r, 0]
            j = hi[r, 1]
            if want_c:
                c[r] = p[j, d] - p[i, d] - hp[r, 0]
            if want_jac:
                jac[r, 2 * j + d] = 1.0
                jac[r, 2 * i + d] = -1.0
        elif kind == H_PINX or kind == H_PINY:
            d = 0 if kind == H_PINX else 1
            a = hi[r, 0]
            if want_c:
                c[r] = p[a, d] - hp[r, 0]
            if want_jac:
                jac[r, 2 * a + d] = 1.0
        elif kind == H_LINE:
            a = hi[r, 0]
            if want_c:
                c[r] = (p[a, 0] - hp[r, 0]) * hp[r, 2] + (p[a, 1] - hp[r, 1]) * hp[r, 3]
            if want_jac:
                jac[r, 2 * a] += hp[r, 2]
                jac[r, 2 * a + 1] += hp[r, 3]
        else:  # H_COLLINEAR: c = (u × w)/|w|, u = x_m − x_a, w = x_b − x_a
            a = hi[r, 0]
            m = hi[r, 1]
            bb = hi[r, 2]
            ux = p[m, 0] - p[a, 0]
            uy = p[m, 1] - p[a, 1]
            wx = p[bb, 0] - p[a, 0]
            wy = p[bb, 1] - p[a, 1]
            nw = np.sqrt(wx * wx + wy * wy)
            f = ux * wy - uy * wx
            if want_c:
                c[r] = f / nw
            if want_jac:
                dux = wy / nw
                duy = -wx / nw
                nw3 = nw**3
                dwx = -uy / nw - f * wx / nw3
                dwy = ux / nw - f * wy / nw3
                jac[r, 2 * m] += dux
                jac[r, 2 * m + 1] += duy
                jac[r, 2 * bb] += dwx
                jac[r, 2 * bb + 1] += dwy
                jac[r, 2 * a] += -dux - dwx
                jac[r, 2 * a + 1] += -duy - dwy


@inline
def _hol_weighted_hessian(p, hk, hi, hp, w, out):
    """out (2N, 2N) += Σ_k w_k ∇²c_k (the manifold's curvature; linear rows add nothing)."""
    kk = hk.shape[0]
    for r in range(kk):
        kind = hk[r]
        if kind == H_CIRCLE:
            a = hi[r, 0]
            cf = w[r] / hp[r, 2]
            out[2 * a, 2 * a] += cf
            out[2 * a + 1, 2 * a + 1] += cf
        elif kind == H_DIST:
            i = hi[r, 0]
            j = hi[r, 1]
            cf = w[r] / hp[r, 0]
            for d in range(2):
                out[2 * i + d, 2 * i + d] += cf
                out[2 * j + d, 2 * j + d] += cf
                out[2 * i + d, 2 * j + d] -= cf
                out[2 * j + d, 2 * i + d] -= cf
        elif kind == H_COLLINEAR:
            a = hi[r, 0]
            m = hi[r, 1]
            bb = hi[r, 2]
            u0 = p[m, 0] - p[a, 0]
            u1 = p[m, 1] - p[a, 1]
            w0 = p[bb, 0] - p[a, 0]
            w1 = p[bb, 1] - p[a, 1]
            nw = np.sqrt(w0 * w0 + w1 * w1)
            f = u0 * w1 - u1 * w0
            nw3 = nw**3
            nw5 = nw**5
            pw = (w1, -w0)
            dfw = (-u1, u0)
            ww = (w0, w1)
            huw = np.empty((2, 2))
            hww = np.empty((2, 2))
            rot = ((0.0, 1.0), (-1.0, 0.0))
            for s in range(2):
                for t in range(2):
                    huw[s, t] = rot[s][t] / nw - pw[s] * ww[t] / nw3
                    hww[s, t] = (
                        -(dfw[s] * ww[t] + ww[s] * dfw[t]) / nw3
                        - f * (1.0 if s == t else 0.0) / nw3
                        + 3.0 * f * (ww[s] * ww[t]) / nw5
                    )
            rob = (a, m, bb)
            cu = (-1.0, 1.0, 0.0)
            cw = (-1.0, 0.0, 1.0)
            for x in range(3):
                for y in range(3):
                    pr = rob[x]
                    qr = rob[y]
                    for s in range(2):
                        for t in range(2):
                            blk = (
                                cu[x] * cw[y] * huw[s, t]
                                + cw[x] * cu[y] * huw[t, s]
                                + cw[x] * cw[y] * hww[s, t]
                            )
                            out[2 * pr + s, 2 * qr + t] += w[r] * blk


@inline
def _velocity_rows(p, th, mh, vk, vi, sr, rows, with_slip):
    """The linear formation rows (F, from ``vk``/``vi``, at headings ``th``) and, when
    ``with_slip``, the vehicles' no-slip rows of the robots ``sr`` at headings ``mh`` into
    ``rows`` (F + S, 2N)."""
    nf = vk.shape[0]
    tot = nf + (sr.shape[0] if with_slip else 0)
    for r in range(tot):
        for a in range(rows.shape[1]):
            rows[r, a] = 0.0
    for r in range(nf):
        f = vi[r, 0]
        if vk[r] == V_PURSUIT:
            ex = p[vi[r, 1], 0] - p[f, 0]
            ey = p[vi[r, 1], 1] - p[f, 1]
            nrm = np.sqrt(ex * ex + ey * ey)
            if not nrm > 0:
                nrm = 1.0
            rows[r, 2 * f] += -(ey / nrm)
            rows[r, 2 * f + 1] += ex / nrm
        else:  # V_NOSLIP
            rows[r, 2 * f] += -np.sin(th[f])
            rows[r, 2 * f + 1] += np.cos(th[f])
    if with_slip:
        for s in range(sr.shape[0]):
            a = sr[s]
            rows[nf + s, 2 * a] += -np.sin(mh[a])
            rows[nf + s, 2 * a + 1] += np.cos(mh[a])
    return tot


# ----------------------------------------------------------------------------- workspace

# Every kernel takes its temporaries from one scratch buffer per chunk of rows (``ws``), carved
# into views: numba's heap allocations (~30 ns each, dozens per row) cost as much as the
# arithmetic of these small problems. A function uses ``ws`` from its start and hands the rest,
# ``ws[off:]``, to the functions it calls. Rows are split into ``nchunk`` contiguous chunks
# (one in the serial build); a row's result does not depend on the chunking.


@inline
def _vec(ws, off, r):
    return ws[off : off + r], off + r


@inline
def _mat(ws, off, r, c):
    return ws[off : off + r * c].reshape((r, c)), off + r * c


def workspace_size(n: int, k: int, kv: int) -> int:
    """Scratch floats one row needs: n = 2N coordinates, k holonomic rows, kv velocity rows."""
    km = max(k, kv, 1)
    return 12 * n * n + 6 * n * km + 4 * km * km + 44 * n + 24 * km + 64


nchunk = _jit.nchunk
_chunk = _jit.chunk


# ----------------------------------------------------------------------------- small linear algebra


@inline
def _jacobi_svd(w, v, m, k):
    """One-sided (Hestenes) Jacobi: rotate the k columns of ``w`` (m, k) until they are mutually
    orthogonal, accumulating the rotations in ``v`` (k, k, set to I here). Then w₀ V = w with w₀
    the input: for w₀ = Aᵀ (A k×m), column j of ``w`` is σ_j v_j (v_j a right singular vector of A)
    and column j of ``v`` the left singular vector u_j; |w_j| = σ_j (unsorted)."""
    for i in range(k):
        for j in range(k):
            v[i, j] = 1.0 if i == j else 0.0
    tol = max(1e-15, 2.3e-16 * m)
    for _ in range(60):
        rotated = False
        for p in range(k - 1):
            for q in range(p + 1, k):
                al = 0.0
                be = 0.0
                ga = 0.0
                for i in range(m):
                    wp = w[i, p]
                    wq = w[i, q]
                    al += wp * wp
                    be += wq * wq
                    ga += wp * wq
                if ga == 0.0 or abs(ga) <= tol * np.sqrt(al * be):
                    continue
                rotated = True
                zeta = (be - al) / (2.0 * ga)
                if abs(zeta) > 1e150:
                    t = 0.5 / zeta
                else:
                    t = (1.0 if zeta >= 0 else -1.0) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
                cs = 1.0 / np.sqrt(1.0 + t * t)
                sn = cs * t
                for i in range(m):
                    wp = w[i, p]
                    wq = w[i, q]
                    w[i, p] = cs * wp - sn * wq
                    w[i, q] = sn * wp + cs * wq
                for i in range(k):
                    vp = v[i, p]
                    vq = v[i, q]
                    v[i, p] = cs * vp - sn * vq
                    v[i, q] = sn * vp + cs * vq
        if not rotated:
            break


@inline
def _col_norms(w, m, k, sig):
    top = 0.0
    for j in range(k):
        acc = 0.0
        for i in range(m):
            acc += w[i, j] * w[i, j]
        sig[j] = np.sqrt(acc)
        if sig[j] > top:
            top = sig[j]
    return top


@inline
def _house(w, m, ncol, j, nrm, tau):
    """Householder step j of a QR of ``w`` (m × ncol) in place: the reflector H_j = I − tau_j v vᵀ
    that maps column j (rows j…m−1, of norm ``nrm`` > 0) onto −sign·nrm e_j, its v stored there
    and tau_j in ``tau[j]``, applied to columns j+1…ncol−1. Returns R's diagonal entry."""
    alpha = -nrm if w[j, j] >= 0 else nrm
    w[j, j] -= alpha
    vv = 0.0
    for i in range(j, m):
        vv += w[i, j] * w[i, j]
    tau[j] = 2.0 / vv
    for c in range(j + 1, ncol):
        dot = 0.0
        for i in range(j, m):
            dot += w[i, j] * w[i, c]
        dot *= tau[j]
        for i in range(j, m):
            w[i, c] -= dot * w[i, j]
    return alpha


@inline
def _householder_r(w, m, k, tau, rd, ri):
    """Householder QR of ``w`` (m × k, k ≤ m) in place: the reflectors v_j in column j from the
    diagonal down (H_j = I − tau_j v_j v_jᵀ), R's diagonal in ``rd`` and its strict upper part in
    ``w``; R⁻¹ into ``ri`` (k × k). Returns ‖R‖_F ‖R⁻¹‖_F, an upper bound of the condition number
    cond₂ of ``w`` (inf where a column is zero)."""
    fro_r = 0.0
    for j in range(k):
        nrm = 0.0
        for i in range(j, m):
            nrm += w[i, j] * w[i, j]
        nrm = np.sqrt(nrm)
        if not nrm > 0.0:
            return np.inf
        alpha = _house(w, m, k, j, nrm, tau)
        rd[j] = alpha
        fro_r += alpha * alpha
        for c in range(j + 1, k):
            fro_r += w[j, c] * w[j, c]  # R[j, c]
    fro_i = 0.0
    for c in range(k):
        for r in range(c, -1, -1):
            acc = 1.0 if r == c else 0.0
            for l in range(r + 1, c + 1):
                acc -= w[r, l] * ri[l, c]
            ri[r, c] = acc / rd[r]
            fro_i += ri[r, c] * ri[r, c]
        for r in range(c + 1, k):
            ri[r, c] = 0.0
    return np.sqrt(fro_r * fro_i)


@inline
def _reflect(w, tau, m, k, x, transpose):
    """x (m,) ← Qᵀ x (``transpose``: H₀ first) or Q x (H_{k−1} first), Q = H₀ ⋯ H_{k−1} the
    reflectors :func:`_householder_r` left in ``w``."""
    for jj in range(k):
        j = jj if transpose else k - 1 - jj
        dot = 0.0
        for i in range(j, m):
            dot += w[i, j] * x[i]
        dot *= tau[j]
        for i in range(j, m):
            x[i] -= dot * w[i, j]


#: the QR routes (``_min_norm_qr``, ``_qr_tangent``) are taken only while ‖R‖_F ‖R⁻¹‖_F (≥ cond₂ C)
#: stays below this: far below 1/rcond (no singular value would be dropped) and where their
#: rounding matches the SVD's
_QR_COND_MAX = 1e6


@inline
def _min_norm_qr(a, k, m, rhs, winv, want_dx, dx, nu, ws, want_nu=True):
    """``_min_norm`` by a Householder QR of Cᵀ = Q R (C = a diag(winv), k ≤ m): y = Q R⁻ᵀ rhs is
    the least-norm solution of C y = rhs and ν = −R⁻¹R⁻ᵀ rhs = −(C Cᵀ)⁻¹ rhs, the SVD's results
    when C has full rank (both backward stable). Returns False, touching neither ``dx`` nor
    ``nu``, when C may be rank deficient or ill conditioned (‖R‖_F‖R⁻¹‖_F ≥ ``_QR_COND_MAX``):
    the caller then takes the SVD, which drops small singular values. ``want_nu`` False leaves
    ``nu`` unwritten (the position projection discards it)."""
    w, off = _mat(ws, 0, m, k)
    tau, off = _vec(ws, off, k)
    rd, off = _vec(ws, off, k)
    ri, off = _mat(ws, off, k, k)
    sv, off = _vec(ws, off, k)
    y, off = _vec(ws, off, m)
    for i in range(m):
        for j in range(k):
            w[i, j] = a[j, i] * winv[i]
    if not _householder_r(w, m, k, tau, rd, ri) < _QR_COND_MAX:
        return False
    # s = R⁻ᵀ rhs, ν = −R⁻¹ s
    for i in range(k):
        acc = rhs[i]
        for l in range(i):
            acc -= w[l, i] * sv[l]
        sv[i] = acc / rd[i]
    if want_nu:
        for i in range(k):
            acc = 0.0
            for l in range(i, k):
                acc += ri[i, l] * sv[l]
            nu[i] = -acc
    if want_dx:  # y = Q [s; 0]
        for i in range(m):
            y[i] = sv[i] if i < k else 0.0
        _reflect(w, tau, m, k, y, False)
        for i in range(m):
            dx[i] = y[i] * winv[i]
    return True


@inline
def _cod(w, m, k, rtol, tau, rd, perm, cn, s2, tau2, ld, e):
    """A complete orthogonal decomposition of ``w`` (m × k, overwritten) where its rank is
    clear-cut. A Householder QR with column pivoting, A P = Q [R11 R12; 0 R22], stops where the
    trailing block is negligible (‖R22‖_F ≤ 10⁻³ ``rtol`` |R_00|, so every singular value it holds
    lies far below the SVD's cut ``rtol`` σ_max); then [R11 R12]ᵀ = Z L by a second QR (``s2``
    (k × r) holds its reflectors and L's strict upper part, ``ld`` L's diagonal, ``tau2``). So
    A = Q₁ Lᵀ Wᵀ with W = P Z (``perm`` holds P as floats) and C = Aᵀ = W L Q₁ᵀ: C⁺ = Q₁ L⁻¹ Wᵀ,
    the pseudo-inverse the SVD gives when it keeps the same r singular values. Returns r, or −1
    where the rank is not clear-cut (R11 ill conditioned, ‖R11‖_F‖R11⁻¹‖_F ≥ ``_QR_COND_MAX``, or
    its smallest singular value within 10³ of the cut) or where A has full column rank (the
    unpivoted QR's case): the caller then takes the SVD."""
    lim = min(m, k)
    fro2 = 0.0
    for c in range(k):
        perm[c] = c
        for i in range(m):
            fro2 += w[i, c] * w[i, c]
    if not fro2 < np.inf:
        return -1  # NaN or inf: the SVD's answer, whatever it is
    if fro2 == 0.0:
        return 0  # C = 0: nothing is kept, as the SVD keeps nothing
    top = 0.0
    r = lim
    for j in range(lim):
        best = -1.0
        bc = j
        for c in range(j, k):
            acc = 0.0
            for i in range(j, m):
                acc += w[i, c] * w[i, c]
            cn[c] = acc
            if acc > best:
                best = acc
                bc = c
        if j == 0:
            top = np.sqrt(best)
        if np.sqrt(best * (k - j)) <= 1e-3 * rtol * top:
            r = j
            break
        if bc != j:
            for i in range(m):
                t = w[i, j]
                w[i, j] = w[i, bc]
                w[i, bc] = t
            t = perm[j]
            perm[j] = perm[bc]
            perm[bc] = t
        rd[j] = _house(w, m, k, j, np.sqrt(best), tau)
    if r == k:
        return -1
    # R11's conditioning: ‖R11‖_F and ‖R11⁻¹‖_F column by column (R11 x = e_c)
    fro_r = 0.0
    fro_i = 0.0
    for c in range(r):
        fro_r += rd[c] * rd[c]
        for l in range(c):
            fro_r += w[l, c] * w[l, c]
        for i in range(r - 1, -1, -1):
            acc = 1.0 if i == c else 0.0
            for l in range(i + 1, r):
                acc -= w[i, l] * e[l]
            e[i] = acc / rd[i]
            fro_i += e[i] * e[i]
    if r > 0:
        bound = np.sqrt(fro_r * fro_i)
        if not (bound < _QR_COND_MAX and 1.0 > 1e3 * rtol * np.sqrt(fro2 * fro_i)):
            return -1
    # [R11 R12]ᵀ (k × r) = Z L
    for c in range(k):
        for j in range(r):
            s2[c, j] = rd[j] if c == j else (w[j, c] if c > j else 0.0)
    for j in range(r):
        nrm = 0.0
        for i in range(j, k):
            nrm += s2[i, j] * s2[i, j]
        ld[j] = _house(s2, k, r, j, np.sqrt(nrm), tau2)
    return r


@inline
def _cod_multipliers(s2, tau2, ld, perm, k, r, q, x, out, sign):
    """``out`` (k,) ← sign · W L⁻ᵀ q (q (r,) in ``x[:r]`` on entry is overwritten; ``x`` (k,)),
    with W = P Z and L from :func:`_cod`."""
    for i in range(r):  # u = L⁻ᵀ q (Lᵀ lower triangular)
        acc = q[i]
        for l in range(i):
            acc -= s2[l, i] * x[l]
        x[i] = acc / ld[i]
    for i in range(r, k):
        x[i] = 0.0
    _reflect(s2, tau2, k, r, x, False)  # Z [u; 0]
    for c in range(k):
        out[int(perm[c])] = sign * x[c]


@inline
def _min_norm_cod(a, k, m, rhs, winv, rcond, want_dx, dx, nu, ws, want_nu=True):
    """``_min_norm`` by :func:`_cod` where C = a diag(winv) has a clear-cut lower rank r
    (redundant rows, such as the six distances of a rigid square of four robots, rank 5):
    y = C⁺ rhs = Q₁ L⁻¹ Wᵀ rhs and ν = −(C Cᵀ)⁺ rhs = −W L⁻ᵀ L⁻¹ Wᵀ rhs, the SVD's truncated least
    squares. Returns False, touching neither ``dx`` nor ``nu``, where the rank is not clear-cut."""
    w, off = _mat(ws, 0, m, k)
    s2, off = _mat(ws, off, k, k)
    tau, off = _vec(ws, off, k)
    rd, off = _vec(ws, off, k)
    perm, off = _vec(ws, off, k)
    cn, off = _vec(ws, off, k)
    tau2, off = _vec(ws, off, k)
    ld, off = _vec(ws, off, k)
    e, off = _vec(ws, off, k)
    x, off = _vec(ws, off, k)
    s, off = _vec(ws, off, k)
    y, off = _vec(ws, off, m)
    for i in range(m):
        for j in range(k):
            w[i, j] = a[j, i] * winv[i]
    r = _cod(w, m, k, rcond, tau, rd, perm, cn, s2, tau2, ld, e)
    if r < 0:
        return False
    for c in range(k):  # Wᵀ rhs = Zᵀ Pᵀ rhs
        x[c] = rhs[int(perm[c])]
    _reflect(s2, tau2, k, r, x, True)
    for i in range(r - 1, -1, -1):  # s = L⁻¹ Wᵀ rhs
        acc = x[i]
        for l in range(i + 1, r):
            acc -= s2[i, l] * s[l]
        s[i] = acc / ld[i]
    if want_dx:  # y = Q₁ s
        for i in range(m):
            y[i] = s[i] if i < r else 0.0
        _reflect(w, tau, m, r, y, False)
        for i in range(m):
            dx[i] = y[i] * winv[i]
    if want_nu:
        _cod_multipliers(s2, tau2, ld, perm, k, r, s, x, nu, -1.0)
    return True


@inline
def _cod_tangent(w, n, kk, g, inv, rank_tol, nu, zb, ws):
    """The tangent basis and ν of ``_span_row`` by :func:`_cod` of Cᵀ = W (n × kk, overwritten)
    where C has a clear-cut lower rank r: ker C is spanned by Q's last n − r columns (into ``z``
    (n·n,), as an (n, n − r) matrix in its first n(n − r) entries) and ν = (C⁺)ᵀ M^(−1/2) g = W L⁻ᵀ Q₁ᵀ M^(−1/2) g, the SVD's least-squares
    multipliers. Returns n − r, or −1 (``nu`` and ``z`` untouched) where the rank is not clear-cut."""
    s2, off = _mat(ws, 0, kk, kk)
    tau, off = _vec(ws, off, kk)
    rd, off = _vec(ws, off, kk)
    perm, off = _vec(ws, off, kk)
    cn, off = _vec(ws, off, kk)
    tau2, off = _vec(ws, off, kk)
    ld, off = _vec(ws, off, kk)
    e, off = _vec(ws, off, kk)
    xk, off = _vec(ws, off, kk)
    x, off = _vec(ws, off, n)
    r = _cod(w, n, kk, rank_tol, tau, rd, perm, cn, s2, tau2, ld, e)
    if r < 0:
        return -1
    for i in range(n):
        x[i] = g[i] * inv[i]
    _reflect(w, tau, n, r, x, True)
    _cod_multipliers(s2, tau2, ld, perm, kk, r, x, xk, nu, 1.0)
    z = zb[: n * (n - r)].reshape((n, n - r))
    for c in range(n - r):  # ker C: the columns Q e_{r+c}
        for i in range(n):
            x[i] = 0.0
        x[r + c] = 1.0
        _reflect(w, tau, n, r, x, False)
        for i in range(n):
            z[i, c] = x[i]
    return n - r


@inline
def _min_norm(a, k, m, rhs, winv, rcond, want_dx, dx, nu, ws, qr_first=True, want_nu=True):
    """Least W⁻²-norm dx (m,) with a·dx = rhs (least squares where inconsistent) and
    ν = −(C Cᵀ)⁺ rhs (k,), C = a diag(winv): ``projection._min_norm_correction`` for one row
    (singular values under ``rcond`` times the largest dropped). Well-conditioned C of full row
    rank by a QR (``_min_norm_qr``), a clear-cut lower rank (redundant rows) by a complete
    orthogonal decomposition (``_min_norm_cod``), the rest by a Jacobi SVD. ``qr_first`` False
    skips the QR attempt for rows known to be redundant (it would fail: ``Tables.qr_first``);
    ``want_nu`` False leaves ``nu`` unwritten (the same ``dx``, bit for bit)."""
    if qr_first and k <= m and _min_norm_qr(a, k, m, rhs, winv, want_dx, dx, nu, ws, want_nu):
        return
    if _min_norm_cod(a, k, m, rhs, winv, rcond, want_dx, dx, nu, ws, want_nu):
        return
    w, off = _mat(ws, 0, m, k)
    v, off = _mat(ws, off, k, k)
    sig, off = _vec(ws, off, k)
    for i in range(m):
        for j in range(k):
            w[i, j] = a[j, i] * winv[i]
    _jacobi_svd(w, v, m, k)
    top = _col_norms(w, m, k, sig)
    thr = rcond * max(top, 1e-300)
    if want_dx:
        for i in range(m):
            dx[i] = 0.0
    if want_nu:
        for j in range(k):
            nu[j] = 0.0
    for j in range(k):
        if not sig[j] > thr:
            continue
        ur = 0.0
        for i in range(k):
            ur += v[i, j] * rhs[i]
        si = 1.0 / sig[j]
        if want_dx:
            cf = si * ur
            for i in range(m):
                dx[i] += (w[i, j] * si) * cf
        if want_nu:
            cn = si * si * ur
            for i in range(k):
                nu[i] -= v[i, j] * cn
    if want_dx:
        for i in range(m):
            dx[i] *= winv[i]


@inline
def _complement(vr, n, r, out, ws):
    """An orthonormal basis ``out`` (n, n − r) of the orthogonal complement of the r orthonormal
    columns of ``vr`` (n, r): the last n − r columns of Q in a Householder QR of ``vr``."""
    a, off = _mat(ws, 0, n, r)
    tau, off = _vec(ws, off, r)
    x, off = _vec(ws, off, n)
    for i in range(n):
        for j in range(r):
            a[i, j] = vr[i, j]
    for j in range(r):
        tau[j] = 0.0
        nrm = 0.0
        for i in range(j, n):
            nrm += a[i, j] * a[i, j]
        nrm = np.sqrt(nrm)
        if nrm == 0.0:
            continue
        _house(a, n, r, j, nrm, tau)
    for c in range(n - r):
        for i in range(n):
            x[i] = 0.0
        x[r + c] = 1.0
        _reflect(a, tau, n, r, x, False)  # (a zero column's tau 0 leaves x as it is)
        for i in range(n):
            out[i, c] = x[i]


# ----------------------------------------------------------------------------- steps 2–3


@inline
def _span_row(p, g, hs, gt, has_gt, mrow, hk, hi, hp, curved_term, mu_floor, tau, rank_tol,
              h, mu, modes, nu, jac, ws, qr_first=True):
    """Steps 2–3 for one row (``span._span_modes`` with holonomic constraints); returns dim.
    ``qr_first`` False skips the full-rank QR attempt (rows known to be redundant)."""
    n = g.shape[0]
    kk = hk.shape[0]
    inv, off = _vec(ws, 0, n)
    for a in range(n):
        inv[a] = 1.0 / np.sqrt(mrow[a])
    _hol_eval(p, hk, hi, hp, inv, jac, False, True)
    w, off = _mat(ws, off, n, kk)
    for a in range(n):
        for j in range(kk):
            w[a, j] = jac[j, a] * inv[a]
    # a well-conditioned C = Δ M^(−1/2) (full row rank): the tangent basis and ν by one QR of Cᵀ
    if qr_first and kk <= n:
        z, off_z = _mat(ws, off, n, n - kk)
        if _qr_tangent(w, n, kk, g, inv, rank_tol, nu, z, ws[off_z:]):
            return _span_rest(p, g, hs, gt, has_gt, hk, hi, hp, curved_term, mu_floor, tau, inv, nu, z,
                              n - kk, h, mu, modes, ws[off_z:])  # fmt: skip
        for a in range(n):
            for j in range(kk):
                w[a, j] = jac[j, a] * inv[a]
    # a clear-cut lower rank (redundant rows): the same by a complete orthogonal decomposition
    zb, off_z = _vec(ws, off, n * n)
    d = _cod_tangent(w, n, kk, g, inv, rank_tol, nu, zb, ws[off_z:])
    if d >= 0:
        z = zb[: n * d].reshape((n, d))
        return _span_rest(p, g, hs, gt, has_gt, hk, hi, hp, curved_term, mu_floor, tau, inv, nu, z, d, h,
                          mu, modes, ws[off_z:])  # fmt: skip
    # else one SVD of C: Cᵀ V = W (rank decided by the singular values, as the reference)
    for a in range(n):
        for j in range(kk):
            w[a, j] = jac[j, a] * inv[a]
    v, off = _mat(ws, off, kk, kk)
    sig, off = _vec(ws, off, kk)
    _jacobi_svd(w, v, n, kk)
    top = _col_norms(w, n, kk, sig)
    thr = rank_tol * (top if top > 0 else 1.0)
    r = 0
    for j in range(kk):
        if sig[j] > thr:
            r += 1
    d = n - r
    # ν = Σ_j u_j (v_jᵀ M^(−1/2) g)/σ_j over the kept singular values; the row space v_j = w_j/σ_j
    vr, off = _mat(ws, off, n, r)
    for j in range(kk):
        nu[j] = 0.0
    c = 0
    for j in range(kk):
        if not sig[j] > thr:
            continue
        si = 1.0 / sig[j]
        dot = 0.0
        for a in range(n):
            vr[a, c] = w[a, j] * si
            dot += vr[a, c] * (g[a] * inv[a])
        cf = dot * si
        for i in range(kk):
            nu[i] += v[i, j] * cf
        c += 1
    z, off = _mat(ws, off, n, d)
    _complement(vr, n, r, z, ws[off:])
    return _span_rest(p, g, hs, gt, has_gt, hk, hi, hp, curved_term, mu_floor, tau, inv, nu, z, d, h, mu,
                      modes, ws[off:])  # fmt: skip


@inline
def _qr_tangent(w, n, kk, g, inv, rank_tol, nu, z, ws):
    """The tangent basis and ν of ``_span_row`` by a Householder QR of Cᵀ = W = Q R (n × kk,
    overwritten): Q's last n − kk columns into ``z`` (an orthonormal basis of ker C, as
    ``_complement`` gives it from the SVD's row space) and ν = R⁻¹ Q₁ᵀ M^(−1/2) g, the least-squares
    multipliers. Returns False, with ``nu`` and ``z`` left to the caller, where C may have lower
    rank or be ill conditioned (‖R‖_F ‖R⁻¹‖_F, a bound of cond₂ C, ≥ ``_QR_COND_MAX`` or
    ≥ 0.1/rank_tol): there the SVD decides the rank as the reference does."""
    tau, off = _vec(ws, 0, kk)
    rd, off = _vec(ws, off, kk)
    ri, off = _mat(ws, off, kk, kk)
    x, off = _vec(ws, off, n)
    bound = _householder_r(w, n, kk, tau, rd, ri)
    if not (bound < _QR_COND_MAX and bound * rank_tol < 0.1):
        return False
    # ν = R⁻¹ (the first kk entries of Qᵀ M^(−1/2) g)
    for i in range(n):
        x[i] = g[i] * inv[i]
    _reflect(w, tau, n, kk, x, True)
    for i in range(kk):
        acc = 0.0
        for l in range(i, kk):
            acc += ri[i, l] * x[l]
        nu[i] = acc
    # ker C: the columns Q e_{kk+c}
    for c in range(n - kk):
        for i in range(n):
            x[i] = 0.0
        x[kk + c] = 1.0
        _reflect(w, tau, n, kk, x, False)
        for i in range(n):
            z[i, c] = x[i]
    return True


@inline
def _span_rest(p, g, hs, gt, has_gt, hk, hi, hp, curved_term, mu_floor, tau, inv, nu, z, d, h, mu, modes, ws):
    """``_span_row`` from an orthonormal basis ``z`` (n × d) of ker Δ M^(−1/2) and ν on: Z = M^(−1/2) z,
    the reduced pencil, its eigenpairs, the modes and h; returns d."""
    n = g.shape[0]
    off = 0
    for a in range(n):
        for j in range(d):
            z[a, j] *= inv[a]
    # the reduced pencil (Zᵀ (J − Σ ν_k ∇²c_k) Z, I)
    cur, off = _mat(ws, off, n, n)
    for a in range(n):
        for e in range(n):
            cur[a, e] = 0.0
    if curved_term:
        _hol_weighted_hessian(p, hk, hi, hp, nu, cur)
    for a in range(n):
        for e in range(n):
            cur[a, e] = hs[a, e] - cur[a, e]
    t1, off = _mat(ws, off, n, d)
    for a in range(n):
        for j in range(d):
            acc = 0.0
            for e in range(n):
                acc += cur[a, e] * z[e, j]
            t1[a, j] = acc
    sym, off = _mat(ws, off, d, d)
    for i in range(d):
        for j in range(i, d):
            acc = 0.0
            for a in range(n):
                acc += z[a, i] * t1[a, j]
            sym[i, j] = acc
    for i in range(d):
        for j in range(i + 1, d):
            acc = 0.0
            for a in range(n):
                acc += z[a, j] * t1[a, i]
            sym[i, j] = 0.5 * (sym[i, j] + acc)
            sym[j, i] = sym[i, j]
    lam, off = _vec(ws, off, d)
    wt, off = _mat(ws, off, d, d)  # eigenvectors as rows
    ework, off = _vec(ws, off, d)
    if d > 0:
        _sym_eig_t(sym, lam, wt, ework)
    for a in range(n):
        for j in range(modes.shape[1]):
            if j < d:
                acc = 0.0
                for i in range(d):
                    acc += z[a, i] * wt[j, i]
                modes[a, j] = acc
            else:
                modes[a, j] = 0.0
    for j in range(mu.shape[0]):
        mu[j] = lam[j] if j < d else np.nan
    coef, off = _vec(ws, off, d)
    for j in range(d):
        acc = 0.0
        for a in range(n):
            q = g[a] / tau
            if has_gt:
                q += gt[a]
            acc += modes[a, j] * q
        am = abs(lam[j])
        coef[j] = acc / (am if am > mu_floor else mu_floor)
    for a in range(n):
        acc = 0.0
        for j in range(d):
            acc += modes[a, j] * coef[j]
        h[a] = -acc
    return d


def _span(pos, grad, hess, grad_t, has_gt, mc, hk, hi, hp, curved_term, mu_floor, tau, rank_tol,
          qr_first, nchunk, wsize, h, mu, modes, dim, nu, jac):
    """Steps 2–3 with holonomic constraints for every row: h (B, n), μ (B, n) NaN beyond the
    row's dim, modes (B, n, n) zero beyond it, dim (B,), ν (B, K), Δ (B, K, n)."""
    nb = pos.shape[0]
    for c in prange(nchunk):
        ws = np.empty(wsize)
        lo, hi_ = _chunk(c, nchunk, nb)
        for b in range(lo, hi_):
            mrow = mc[b] if mc.shape[0] > 1 else mc[0]
            gtr = grad_t[b] if has_gt else grad[b]
            dim[b] = _span_row(pos[b], grad[b], hess[b], gtr, has_gt, mrow, hk, hi, hp, curved_term,
                               mu_floor, tau, rank_tol, h[b], mu[b], modes[b], nu[b], jac[b], ws, qr_first)


span_kernel = kernel(_span)


# ----------------------------------------------------------------------------- steps 4–7


@inline
def _modal_project(vd, mc, u, d, dcurv, rows, k, vel, nu, ws):
    """Step 5 in the step's metric for one row (``project_velocity``, linear rows): Ẋ = U y with
    y the least Σ_j D_j (y_j − y_d,j)² change of y_d = UᵀM Ẋ_des meeting rows·Ẋ = 0."""
    n = vd.shape[0]
    y, off = _vec(ws, 0, d)
    for j in range(d):
        acc = 0.0
        for a in range(n):
            acc += u[a, j] * (mc[a] * vd[a])
        y[j] = acc
    if k > 0:
        ry, off = _mat(ws, off, k, d)
        rhs, off = _vec(ws, off, k)
        for i in range(k):
            for j in range(d):
                acc = 0.0
                for a in range(n):
                    acc += rows[i, a] * u[a, j]
                ry[i, j] = acc
            acc = 0.0
            for j in range(d):
                acc += ry[i, j] * y[j]
            rhs[i] = -acc
        winv, off = _vec(ws, off, d)
        for j in range(d):
            winv[j] = 1.0 / np.sqrt(dcurv[j])
        dy, off = _vec(ws, off, d)
        _min_norm(ry, k, d, rhs, winv, 1e-10, True, dy, nu, ws[off:])
        for j in range(d):
            y[j] = y[j] + dy[j]
    for a in range(n):
        acc = 0.0
        for j in range(d):
            acc += u[a, j] * y[j]
        vel[a] = acc


@inline
def _wrap(x):
    """(x + π) mod 2π − π with numpy's floored modulo."""
    tp = 2 * np.pi
    r = np.fmod(x + np.pi, tp)
    if r != 0.0 and r < 0:
        r += tp
    return r - np.pi


@inline
def _turn(th, dx, dy, kind, vp, dt, car_speed, with_car_speed):
    """``vehicles.turn_rate`` for one robot: ω toward (dx, dy) or against it, rate-bounded."""
    if kind == _HOLONOMIC:
        return 0.0
    speed = np.sqrt(dx * dx + dy * dy)
    err = _wrap(np.arctan2(dy, dx) - th)
    if abs(err) > np.pi / 2:
        err = _wrap(err + np.pi)
    if not speed > 1e-9:
        err = 0.0
    cap = vp[1]
    if kind == _DIFF:
        cap = min(cap, 2.0 * vp[2] / vp[3])
    if kind == _CAR and with_car_speed:
        cap = min(cap, car_speed * vp[4])
    om = err / dt
    return min(max(om, -cap), cap)


@inline
def _saturate(vel, omega, q, vkind, vpar, groups, ng, singletons, sat, ws):
    """Step 6 for one row: one factor per group (min over members of v_lim/|v|, at most 1), all
    robots at the smallest where per-group factors would turn descent (qᵀẊ ≤ 0) into ascent."""
    nr = vkind.shape[0]
    gmin, off = _vec(ws, 0, ng)
    ratio, off = _vec(ws, off, nr)
    for g in range(ng):
        gmin[g] = 1.0
    for i in range(nr):
        sp = np.hypot(vel[2 * i], vel[2 * i + 1])
        lim = vpar[i, 0]
        if vkind[i] == _DIFF:
            wheel = max(vpar[i, 2] - 0.5 * abs(omega[i]) * vpar[i, 3], 0.0)
            lim = min(lim, wheel)
        ratio[i] = (lim / (sp if sp > 0 else 1.0)) if sp > lim else 1.0
        if ratio[i] < gmin[groups[i]]:
            gmin[groups[i]] = ratio[i]
    before = 0.0
    after = 0.0
    smin = np.inf
    for i in range(nr):
        s = ratio[i] if singletons else min(gmin[groups[i]], 1.0)
        sat[i] = s
        if s < smin:
            smin = s
    for a in range(2 * nr):
        before += q[a] * vel[a]
    for a in range(2 * nr):
        after += q[a] * (vel[a] * sat[a // 2])
    if before <= 0.0 and after > 0.0:
        for i in range(nr):
            sat[i] = smin


@inline
def _hol_share(jh, vd, mc, out, ws, qr_first):
    """The holonomic rows' share of step 5's correction of Λh for one row (M-orthogonal, off the
    tangent): ``out`` (K,) ← ν = −(C Cᵀ)⁺ (−Δ Λh), C = Δ M^(−1/2), ``vd`` (2N,) = Λh."""
    kh = jh.shape[0]
    n = jh.shape[1]
    rhs, off = _vec(ws, 0, kh)
    winv, off = _vec(ws, off, n)
    for a in range(n):
        winv[a] = 1.0 / np.sqrt(mc[a])
    for i in range(kh):
        acc = 0.0
        for a in range(n):
            acc += jh[i, a] * vd[a]
        rhs[i] = -acc
    _min_norm(jh, kh, n, rhs, winv, 1e-10, False, winv, out, ws[off:], qr_first)


@inline
def _stage_row(p, th, hrow, lam, has_lam, vo, has_vel, u, murow, d, jh, q, mc, mu_floor,
               vk, vi, sr, vkind, vpar, groups, ng, singletons, has_car, dt, car_iters,
               vel_des, vel, omega, mult, force, sat, mh, ws, qr_first=True, want_hmult=True):
    """Steps 4–7 of ``step._stage`` for one row (linear velocity rows); returns the residual of
    the applied velocity on every row (holonomic Δ, formation rows, no-slip rows at ``mh``).
    ``want_hmult`` False leaves the holonomic rows' multipliers ``mult[:K]`` unwritten (nothing
    else reads them: :func:`hol_multipliers_kernel` gives them later, bit for bit)."""
    nr = th.shape[0]
    n = 2 * nr
    kh = jh.shape[0]
    nf = vk.shape[0]
    ns = sr.shape[0]
    vd, off = _vec(ws, 0, n)
    for i in range(nr):
        bx = vo[i, 0] if has_vel else hrow[2 * i]
        by = vo[i, 1] if has_vel else hrow[2 * i + 1]
        if has_lam:
            vx = lam[i, 0, 0] * bx + lam[i, 0, 1] * by
            vy = lam[i, 1, 0] * bx + lam[i, 1, 1] * by
        else:
            vx = bx
            vy = by
        vd[2 * i] = vx
        vd[2 * i + 1] = vy
        vel_des[i, 0] = vx
        vel_des[i, 1] = vy
    dcurv, off = _vec(ws, off, d)
    for j in range(d):
        am = abs(murow[j])
        dcurv[j] = am if am > mu_floor else mu_floor
    rows, off = _mat(ws, off, nf + ns, n)
    nu, off = _vec(ws, off, nf + ns)
    v, off = _vec(ws, off, n)
    free, off = _vec(ws, off, n)
    new, off = _vec(ws, off, nr)
    ident = kh == 0  # no holonomic rows: without velocity rows the projection is the identity
    for i in range(nr):
        mh[i] = th[i]
    rest = ws[off:]
    if ns > 0:
        # step 7, turn then move: each vehicle turns (rate-bounded) toward the motion the
        # formation rows alone allow; the no-slip rows then use the heading after the turn
        kf = _velocity_rows(p, th, mh, vk, vi, sr, rows, False)
        if kf == 0 and ident:
            for a in range(n):
                free[a] = vd[a]
        else:
            _modal_project(vd, mc, u, d, dcurv, rows, kf, free, nu, rest)
        for i in range(nr):
            omega[i] = _turn(th[i], free[2 * i], free[2 * i + 1], vkind[i], vpar[i], dt, 0.0, False)
        rounds = car_iters if has_car else 1
        for it in range(rounds):
            for i in range(nr):
                mh[i] = th[i] + dt * omega[i]
            kt = _velocity_rows(p, th, mh, vk, vi, sr, rows, True)
            _modal_project(vd, mc, u, d, dcurv, rows, kt, v, nu, rest)
            _saturate(v, omega, q, vkind, vpar, groups, ng, singletons, sat, rest)
            if it == rounds - 1:
                break
            settled = True
            for i in range(nr):
                spd = np.hypot(v[2 * i], v[2 * i + 1]) * sat[i]
                new[i] = _turn(th[i], free[2 * i], free[2 * i + 1], vkind[i], vpar[i], dt, spd, True)
                if not abs(new[i] - omega[i]) <= 1e-13 * (1.0 + abs(omega[i])):
                    settled = False
            if settled:
                break
            for i in range(nr):
                omega[i] = new[i]
    else:
        kt = _velocity_rows(p, th, mh, vk, vi, sr, rows, False)
        for i in range(nr):
            omega[i] = 0.0
        if kt == 0 and ident:
            for a in range(n):
                v[a] = vd[a]
        else:
            _modal_project(vd, mc, u, d, dcurv, rows, kt, v, nu, rest)
        _saturate(v, omega, q, vkind, vpar, groups, ng, singletons, sat, rest)
    kt = nf + (ns if ns > 0 else 0)
    if kh > 0 and want_hmult:
        _hol_share(jh, vd, mc, mult[:kh], rest, qr_first)
    for i in range(kt):
        mult[kh + i] = nu[i]
    res = 0.0
    for i in range(nr):
        for c in range(2):
            a = 2 * i + c
            force[i, c] = mc[a] * (v[a] - vd[a])
            vel[i, c] = v[a] * sat[i]
    bad = False
    for i in range(kh):
        acc = 0.0
        for a in range(n):
            acc += jh[i, a] * vel[a // 2, a % 2]
        if acc != acc:
            bad = True
        elif abs(acc) > res:
            res = abs(acc)
    for i in range(kt):
        acc = 0.0
        for a in range(n):
            acc += rows[i, a] * vel[a // 2, a % 2]
        if acc != acc:
            bad = True
        elif abs(acc) > res:
            res = abs(acc)
    return np.nan if bad else res


@inline
def _maxabs(c):
    """max |c_k| with NaN propagated (as ``np.max``)."""
    out = -np.inf
    for i in range(c.shape[0]):
        a = abs(c[i])
        if a != a:
            return np.nan
        if a > out:
            out = a
    return out


@inline
def _project_row(x, mrow, hk, hi, hp, tol, max_iter, rcond, ws, qr_first=True):
    """``project_positions`` for one row, in place on ``x`` (N, 2): (max |c| after, iterations)."""
    nr = x.shape[0]
    n = 2 * nr
    kk = hk.shape[0]
    c, off = _vec(ws, 0, kk)
    jac, off = _mat(ws, off, kk, n)
    winv, off = _vec(ws, off, n)
    rhs, off = _vec(ws, off, kk)
    dx, off = _vec(ws, off, n)
    nu, off = _vec(ws, off, kk)
    rest = ws[off:]
    for a in range(n):
        winv[a] = 1.0 / np.sqrt(mrow[a])
    iters = 0
    converged = False
    for _ in range(max_iter):
        _hol_eval(x, hk, hi, hp, c, jac, True, False)
        if not _maxabs(c) >= tol:
            converged = True
            break
        _hol_eval(x, hk, hi, hp, c, jac, False, True)
        for i in range(kk):
            rhs[i] = -c[i]
        _min_norm(jac, kk, n, rhs, winv, rcond, True, dx, nu, rest, qr_first, False)
        for i in range(nr):
            x[i, 0] += dx[2 * i]
            x[i, 1] += dx[2 * i + 1]
        iters += 1
    if not converged:
        _hol_eval(x, hk, hi, hp, c, jac, True, False)
    return _maxabs(c), iters


def _step(pos, heading, h, lam, has_lam, vo, has_vel, modes, mu, dim, jac, nu_f, grad, grad_t, has_gt,
          tau, mc, mu_floor, hk, hi, hp, vk, vi, sr, vkind, vpar, groups, ng, singletons, has_car,
          car_iters, tol, max_iter, qr_first, dt, integrate, wrap, want_hmult, nchunk, wsize,
          vel_des, vel, omega, mult, force, sat, mh, vres, fforce, pos_out, heading_out, hres, iters):
    """Steps 4–7 for every row and, with ``integrate``, the Euler move over ``dt`` and the position
    projection (step 8); ``wrap`` wraps the new heading to [−π, π). q = g/τ + ∂g/∂t (the descent
    test of step 6); ``fforce`` (B, N, 2) = Δᵀν_f, the constraints' reaction to the field.
    ``want_hmult`` False leaves ``mult[:, :K]`` to :func:`hol_multipliers_kernel`."""
    nb = pos.shape[0]
    kk = hk.shape[0]
    n = grad.shape[1]
    for c in prange(nchunk):
        ws = np.empty(wsize + n)
        q = ws[wsize:]
        lo, hi_ = _chunk(c, nchunk, nb)
        for b in range(lo, hi_):
            mrow = mc[b] if mc.shape[0] > 1 else mc[0]
            for a in range(n):
                q[a] = grad[b, a] / tau + grad_t[b, a] if has_gt else grad[b, a] / tau
            kf = jac.shape[1]
            for a in range(jac.shape[2]):
                acc = 0.0
                for r in range(kf):
                    acc += jac[b, r, a] * nu_f[b, r]
                fforce[b, a // 2, a % 2] = acc
            lb = b if has_lam else 0
            vb = b if has_vel else 0
            vres[b] = _stage_row(
                pos[b], heading[b], h[b], lam[lb], has_lam, vo[vb], has_vel, modes[b], mu[b], dim[b],
                jac[b], q, mrow, mu_floor, vk, vi, sr, vkind, vpar, groups, ng, singletons, has_car,
                dt, car_iters, vel_des[b], vel[b], omega[b], mult[b], force[b], sat[b], mh[b], ws[:wsize],
                qr_first, want_hmult,
            )  # fmt: skip
            if integrate:
                nr = pos.shape[1]
                for i in range(nr):
                    pos_out[b, i, 0] = pos[b, i, 0] + dt * vel[b, i, 0]
                    pos_out[b, i, 1] = pos[b, i, 1] + dt * vel[b, i, 1]
                    th = heading[b, i] + dt * omega[b, i]
                    heading_out[b, i] = _wrap(th) if wrap else th
                if kk > 0:
                    hres[b], iters[b] = _project_row(
                        pos_out[b], mrow, hk, hi, hp, tol, max_iter, 1e-10, ws[:wsize], qr_first
                    )
                else:
                    hres[b] = 0.0
                    iters[b] = 0


step_kernel = kernel(_step)


def _hol_multipliers(jac, vel_des, mc, qr_first, nchunk, wsize, mult):
    """``mult[:, :K]`` ← the holonomic rows' share of step 5's multipliers, what ``_step`` writes
    with ``want_hmult`` (the same per-row code on the same Δ (B, K, 2N) and Λh ``vel_des``
    (B, N, 2)): computed only when they are read, since only a caller who asks needs them."""
    nb, kh, n = jac.shape
    for c in prange(nchunk):
        ws = np.empty(wsize)
        vd = np.empty(n)
        lo, hi_ = _chunk(c, nchunk, nb)
        for b in range(lo, hi_):
            mrow = mc[b] if mc.shape[0] > 1 else mc[0]
            for i in range(n // 2):
                vd[2 * i] = vel_des[b, i, 0]
                vd[2 * i + 1] = vel_des[b, i, 1]
            _hol_share(jac[b], vd, mrow, mult[b, :kh], ws, qr_first)


hol_multipliers_kernel = kernel(_hol_multipliers)


def _reproject(pos, heading, vel_avg, modes, mu, dim, jac, q, omega, mc, mu_floor,
               vk, vi, sr, vkind, vpar, groups, ng, singletons, nchunk, wsize, vel, vres):
    """RK4's averaged velocity projected back onto the velocity rows at the step's start in the
    first stage's metric, saturated again (``step._reproject``); residual on every row."""
    nb = pos.shape[0]
    for c in prange(nchunk):
        ws = np.empty(wsize)
        lo, hi_ = _chunk(c, nchunk, nb)
        for b in range(lo, hi_):
            mrow = mc[b] if mc.shape[0] > 1 else mc[0]
            nr = pos.shape[1]
            n = 2 * nr
            d = dim[b]
            dcurv, off = _vec(ws, 0, d)
            for j in range(d):
                am = abs(mu[b, j])
                dcurv[j] = am if am > mu_floor else mu_floor
            rows, off = _mat(ws, off, vk.shape[0] + sr.shape[0], n)
            kt = _velocity_rows(pos[b], heading[b], heading[b], vk, vi, sr, rows, sr.shape[0] > 0)
            vd, off = _vec(ws, off, n)
            for i in range(nr):
                vd[2 * i] = vel_avg[b, i, 0]
                vd[2 * i + 1] = vel_avg[b, i, 1]
            v, off = _vec(ws, off, n)
            nu, off = _vec(ws, off, kt)
            sat, off = _vec(ws, off, nr)
            kh = jac.shape[1]
            if kt == 0 and kh == 0:
                for a in range(n):
                    v[a] = vd[a]
            else:
                _modal_project(vd, mrow, modes[b], d, dcurv, rows, kt, v, nu, ws[off:])
            _saturate(v, omega[b], q[b], vkind, vpar, groups, ng, singletons, sat, ws[off:])
            res = 0.0
            bad = False
            for i in range(nr):
                vel[b, i, 0] = v[2 * i] * sat[i]
                vel[b, i, 1] = v[2 * i + 1] * sat[i]
            for r in range(kh + kt):
                acc = 0.0
                for a in range(n):
                    row = jac[b, r, a] if r < kh else rows[r - kh, a]
                    acc += row * vel[b, a // 2, a % 2]
                if acc != acc:
                    bad = True
                elif abs(acc) > res:
                    res = abs(acc)
            vres[b] = np.nan if bad else res


reproject_kernel = kernel(_reproject)


def _project(pos, mc, hk, hi, hp, tol, max_iter, rcond, qr_first, nchunk, wsize, pos_out, res, iters):
    """``projection.project_positions`` for every row (``pos_out`` starts as a copy of ``pos``)."""
    nb = pos.shape[0]
    for c in prange(nchunk):
        ws = np.empty(wsize)
        lo, hi_ = _chunk(c, nchunk, nb)
        for b in range(lo, hi_):
            mrow = mc[b] if mc.shape[0] > 1 else mc[0]
            for i in range(pos.shape[1]):
                pos_out[b, i, 0] = pos[b, i, 0]
                pos_out[b, i, 1] = pos[b, i, 1]
            res[b], iters[b] = _project_row(pos_out[b], mrow, hk, hi, hp, tol, max_iter, rcond, ws, qr_first)


project_kernel = kernel(_project)


def _residual(pos, hk, hi, hp, out):
    """max |c(X)| (B,) of the holonomic table."""
    nb = pos.shape[0]
    kk = hk.shape[0]
    for b in prange(nb):
        c = np.empty(kk)
        jac = np.empty((1, 1))
        _hol_eval(pos[b], hk, hi, hp, c, jac, True, False)
        out[b] = _maxabs(c)


residual_kernel = kernel(_residual)
