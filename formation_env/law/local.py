"""The local scheme of the law (``LawParams.scheme = "local"``; DESIGN §4, "Local scheme").

Step 3 of the global scheme couples every robot through one eigenproblem of size 2N. The local
scheme solves it per constrained group G (robots joined by any constraint; a free robot is a
group of one) on the group's own block: the gradient g_G, the diagonal block J_GG of the
field's Hessian (the field as seen with every other robot held still, so it already holds
their repulsion and formation pull), the tangent space of G's own holonomic constraints and
its curvature term Σ ν_k ∇²c_k. The field direction is the concatenation of the groups'

    h_G = −U_G diag(1 / max(|μ_j|, μ_floor)) U_Gᵀ (g_G / τ + ∂g_G/∂t),

each a descent direction for φ with the other groups held still, so h is one for φ:
gᵀh = Σ_G g_Gᵀ h_G < 0 away from critical points. Steps 4–9 are those of the global scheme.
Step 5's metric is then block-diagonal by group and every velocity row involves the robots
of one group only, so step 5 separates into one least-change problem per group, solved by
the global scheme's own code on the group alone (:func:`formation_env.law.step._stage` on a
sub-model of the group); so are the position projection and RK4's re-projection. Step 6's
descent safeguard (per-group saturation factors that would turn a descending team into a
climbing one are replaced by the smallest) is applied to the whole team, as in the global
scheme.

Groups with the same structure (the same constraints, masses and vehicles up to relabelling
their robots, e.g. the free robots of a swarm, or many identical towing pairs) form one
*template* and are solved together, stacked along the batch axis: the cost is O(Σ_G |G|³)
for the groups plus O(N) for the fields (:meth:`~formation_env.law.fields.FieldTerm.accumulate_blocks`,
with a grid for robot–robot repulsion), independent of how the groups are numbered. A free
robot's 2×2 problem is solved in closed form by a compiled kernel.

Reported quantities keep the global scheme's shapes: ``mu`` (B, m) is every group's spectrum,
sorted ascending (NaN-padded where a row's tangent space is smaller), the multipliers are
in the global scheme's order, and the field's Hessian in :class:`Diagnosis` is the flat array
of the group blocks (B, H) (:class:`~formation_env.law.blocks.GroupLayout`).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np

from formation_env import _jit
from formation_env.errors import ShapeError
from formation_env.law import _local_kernels as _lk
from formation_env.law.blocks import GroupLayout
from formation_env.law.constraints import _holonomic_stack
from formation_env.law.fields import FieldContext, FieldEval, evaluate_field_blocks
from formation_env.law.projection import PositionProjection, project_positions
from formation_env.law.span import Span, _span_modes
from formation_env.law.step import (
    Diagnosis,
    FormationModel,
    _check_geometry_output,
    _keep_descent,
    _project,
    _Stage,
    _stage,
    velocity_residual,
)
from formation_env.law.vehicles import VehicleSpec, speed_limits

__all__ = ["LocalSpan", "group_layout", "local_plan", "robot_curvature"]

#: dataclass fields of the shipped constraints that hold robot indices
_INDEX_FIELDS = ("robot", "i", "j", "a", "m", "b", "follower", "target", "pairs")
_VEHICLE_FIELDS = ("kind", "v_max", "omega_max", "wheel_speed_max", "track_width", "steer_max", "wheelbase")


def _remap(con, mapping: dict[int, int]):
    """A copy of constraint ``con`` on relabelled robots (``mapping``: global → local index)."""
    if not dataclasses.is_dataclass(con):
        raise ShapeError(
            f"law.scheme 'local': {con.describe()} is not a dataclass, so its robots cannot be relabelled "
            "to solve its group on its own; use law.scheme 'global'"
        )
    changes = {}
    for f in dataclasses.fields(con):
        if f.init and f.name in _INDEX_FIELDS:
            v = getattr(con, f.name)
            if isinstance(v, np.ndarray):
                changes[f.name] = np.vectorize(mapping.__getitem__, otypes=[np.intp])(v)
            else:
                changes[f.name] = mapping[int(v)]
    out = dataclasses.replace(con, **changes)
    if tuple(out.robots) != tuple(mapping[r] for r in con.robots):
        raise ShapeError(
            f"law.scheme 'local': could not relabel the robots of {con.describe()} (got {list(out.robots)}); "
            "use law.scheme 'global'"
        )
    return out


def _key(obj) -> tuple:
    """A hashable description of a constraint's type and data (to find groups alike)."""
    parts: list = [type(obj).__name__]
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        v = np.asarray(getattr(obj, f.name))
        parts.append((f.name, v.dtype.str, v.shape, v.tobytes()))
    return tuple(parts)


@dataclass(frozen=True, eq=False)
class _Template:
    """Groups of one structure: ``robots`` (K, s) ascending per group, the ``model`` of one such
    group (its robots relabelled 0 … s − 1, global scheme), and where its pieces go in the team:
    ``coords`` (K, 2s) coordinates of X, ``hrows`` (K, k_h) holonomic rows, ``mcols`` (K, k)
    multiplier columns of step 5, ``groups`` (K,) group labels."""

    robots: np.ndarray
    model: FormationModel  # one group of the structure, its robots relabelled, global scheme
    coords: np.ndarray
    hrows: np.ndarray
    mcols: np.ndarray
    groups: np.ndarray

    @property
    def count(self) -> int:
        return int(self.robots.shape[0])

    @property
    def size(self) -> int:
        return int(self.robots.shape[1])

    @functools.cached_property
    def free(self) -> bool:
        """A group of one without holonomic constraints: its 2×2 span in closed form."""
        return self.size == 1 and not self.model.holonomic


@dataclass(frozen=True, eq=False)
class LocalPlan:
    """The fixed structure of the local scheme for one model (built once per model)."""

    layout: GroupLayout
    templates: tuple[_Template, ...]
    free_robots: np.ndarray  # (R,) robots of the free templates, template by template
    free_slices: tuple[slice | None, ...]  # per template: its rows of free_robots (None if not free)
    num_hol_rows: int
    num_mult: int
    free_modes: bool  # a free template needs its modes (velocity rows in step 5)


def group_layout(model) -> GroupLayout:
    """The :class:`GroupLayout` of ``model.groups`` (cached on the model)."""
    return local_plan(model).layout


def local_plan(model) -> LocalPlan:
    """The :class:`LocalPlan` of ``model`` (cached on the frozen model)."""
    plan = model.__dict__.get("_local_plan")
    if plan is None:
        plan = _build_plan(model)
        model.__dict__["_local_plan"] = plan
    return plan


def _build_plan(model) -> LocalPlan:
    n = model.num_robots
    layout = GroupLayout(model.groups)
    # rows of the team's stacks, constraint by constraint (the global scheme's order)
    hol_rows, k = [], 0
    for c in model.holonomic:
        hol_rows.append(np.arange(k, k + c.num_rows))
        k += c.num_rows
    k_h = k
    lin = [c for c in model.velocity if c.linear]
    nonlin = [c for c in model.velocity if not c.linear]
    lin_cols, k = [], k_h
    for c in lin:
        lin_cols.append(np.arange(k, k + c.num_rows))
        k += c.num_rows
    slip_robots = np.flatnonzero(model.vehicles.nonholonomic)
    slip_col = {int(r): k + a for a, r in enumerate(slip_robots)}
    k += len(slip_robots)
    nl_cols = []
    for c in nonlin:
        nl_cols.append(np.arange(k, k + c.num_rows))
        k += c.num_rows
    num_mult = k
    veh = model.vehicles
    by_key: dict[tuple, list] = {}
    for g in range(layout.num_groups):
        rob = layout.group_robots(g)
        mapping = {int(r): a for a, r in enumerate(rob)}
        # a constraint lies in one group: its first robot says which
        hol = [(a, c) for a, c in enumerate(model.holonomic) if c.robots[0] in mapping]
        vlin = [(a, c) for a, c in enumerate(lin) if c.robots[0] in mapping]
        vnl = [(a, c) for a, c in enumerate(nonlin) if c.robots[0] in mapping]
        hol_l = tuple(_remap(c, mapping) for _, c in hol)
        vel_l = tuple(_remap(c, mapping) for _, c in (*vlin, *vnl))
        vdata = tuple(np.asarray(getattr(veh, f))[rob].tobytes() for f in _VEHICLE_FIELDS)
        key = (
            rob.size,
            tuple(_key(c) for c in hol_l),
            tuple(_key(c) for c in vel_l),
            model.mass[rob].tobytes(),
            vdata,
        )
        hrows = np.concatenate([hol_rows[a] for a, _ in hol]) if hol else np.zeros(0, np.int64)
        mcols = np.concatenate(
            [hrows]
            + [lin_cols[a] for a, _ in vlin]
            + [np.array([slip_col[int(r)] for r in rob if int(r) in slip_col], dtype=np.int64)]
            + [nl_cols[a] for a, _ in vnl]
        ).astype(np.int64)
        by_key.setdefault(key, []).append((g, rob, hol_l, vel_l, hrows, mcols))
    templates = []
    for items in by_key.values():
        _, rob0, hol_l, vel_l, _, _ = items[0]
        sub_veh = VehicleSpec(*(np.asarray(getattr(veh, f))[rob0] for f in _VEHICLE_FIELDS))
        params = dataclasses.replace(model.params, scheme="global")
        sub = FormationModel(model.mass[rob0], (), hol_l, vel_l, sub_veh, params)
        robots = np.stack([it[1] for it in items]).astype(np.int64)
        coords = np.stack([robots * 2, robots * 2 + 1], -1).reshape(len(items), -1)
        templates.append(
            _Template(
                robots,
                sub,
                coords,
                np.stack([it[4] for it in items]).astype(np.int64),
                np.stack([it[5] for it in items]).astype(np.int64),
                np.array([it[0] for it in items], dtype=np.int64),
            )
        )
    free, slices, r0 = [], [], 0
    for tp in templates:
        if tp.free:
            free.append(tp.robots[:, 0])
            slices.append(slice(r0, r0 + tp.count))
            r0 += tp.count
        else:
            slices.append(None)
    free_robots = np.concatenate(free).astype(np.int64) if free else np.zeros(0, np.int64)
    free_modes = any(tp.free and tp.model._plan.needs_modes for tp in templates)
    assert sum(tp.count * tp.size for tp in templates) == n
    return LocalPlan(layout, tuple(templates), free_robots, tuple(slices), k_h, num_mult, free_modes)


@dataclass(frozen=True)
class LocalSpan(Span):
    """:class:`Span` of the local scheme; ``parts`` holds, per template, its groups' span
    (stacked rows B·K) and stacked holonomic Jacobian, for step 5 of the same state."""

    parts: tuple = ()


# ----------------------------------------------------------------------------- steps 1–3


def _rows(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """a[:, idx] (B, K, …) stacked as rows (B·K, …)."""
    out = a[:, idx]
    return out.reshape(a.shape[0] * idx.shape[0], *out.shape[2:])


def _template_blocks(layout: GroupLayout, blocks: np.ndarray, tp: _Template) -> np.ndarray:
    """The J_GG (B·K, 2s, 2s) of the template's groups from the flat blocks (B, H)."""
    d = 2 * tp.size
    idx = layout.offset[tp.groups][:, None] + np.arange(d * d)[None, :]
    return _rows(blocks, idx).reshape(-1, d, d)


def _spans(model, plan: LocalPlan, fe: FieldEval, pos: np.ndarray) -> tuple:
    """Per template: (Span of its stacked groups, stacked holonomic Jacobian (B·K, k, 2s))."""
    p = model.params
    b = pos.shape[0]
    layout = plan.layout
    blocks, grad, gt = fe.hess, fe.grad, fe.grad_t
    free_out = None
    nf = plan.free_robots.size
    if nf:
        if _jit.enabled():
            boff = layout.robot_entries[plan.free_robots][:, 0, 0].astype(np.int64)
            h = np.zeros((b, grad.shape[1]))
            mu = np.empty((b, nf, 2))
            modes = np.empty((b, nf, 2, 2)) if plan.free_modes else np.empty((1, 1, 2, 2))
            _jit.pick(_lk.span_free_kernel, b)(
                grad, blocks, plan.free_robots, boff, model.mass, float(p.mu_floor), float(p.tau),
                grad if gt is None else gt, gt is not None, plan.free_modes, h, mu, modes,
            )  # fmt: skip
            coords = np.stack([2 * plan.free_robots, 2 * plan.free_robots + 1], -1)
            free_out = (h[:, coords], mu, modes if plan.free_modes else None)
        else:
            coords = np.stack([2 * plan.free_robots, 2 * plan.free_robots + 1], -1)
            jb = blocks[:, layout.robot_entries[plan.free_robots]].reshape(b * nf, 2, 2)
            mc = np.repeat(model.mass[plan.free_robots], 2)[None].repeat(b, 0).reshape(b * nf, 2)
            sp = _span_modes(
                _rows(grad, coords), jb, mc, None, None, p.mu_floor, p.tau,
                None if gt is None else _rows(gt, coords), p.rank_tol,
            )  # fmt: skip
            free_out = (sp.h.reshape(b, nf, 2), sp.mu.reshape(b, nf, 2), sp.modes.reshape(b, nf, 2, 2))
    parts = []
    for tp, sl in zip(plan.templates, plan.free_slices):
        s = tp.size
        bk = b * tp.count
        if sl is not None:
            h, mu, modes = free_out
            span = Span(
                h[:, sl].reshape(bk, 2),
                mu[:, sl].reshape(bk, 2),
                None if modes is None else modes[:, sl].reshape(bk, 2, 2),
                np.full(bk, 2, dtype=np.int64),
                np.zeros((bk, 0)),
            )
            parts.append((span, np.zeros((bk, 0, 2))))
            continue
        sub = tp.model
        pos_t = _rows(pos, tp.robots)
        g_t = _rows(grad, tp.coords)
        j_t = _template_blocks(layout, blocks, tp)
        gt_t = None if gt is None else _rows(gt, tp.coords)
        mc = sub._mass_coord_rows(bk)
        if sub.holonomic:
            stack = _holonomic_stack(sub.holonomic)
            jac = stack.jacobian(pos_t)
            span = _span_modes(
                g_t, j_t, mc, jac, lambda w, st=stack, x=pos_t: st.weighted_hessian(x, w),
                p.mu_floor, p.tau, gt_t, p.rank_tol,
            )  # fmt: skip
        else:
            jac = np.zeros((bk, 0, 2 * s))
            span = _span_modes(g_t, j_t, mc, None, None, p.mu_floor, p.tau, gt_t, p.rank_tol)
        parts.append((span, jac))
    return tuple(parts)


def diagnose(model, fields, pos: np.ndarray, t: np.ndarray, geometry_fn):
    """Steps 1–3 in the local scheme: a :class:`~formation_env.law.step.Diagnosis` whose fields
    hold the group blocks (B, H) in ``hess`` and whose span is a :class:`LocalSpan`."""
    plan = local_plan(model)
    b, n_rob = pos.shape[:2]
    geo = None
    if geometry_fn is not None:
        geo = geometry_fn(pos, t)
        if not getattr(geometry_fn, "trusted_output", False):
            _check_geometry_output(geo, b, n_rob)
    fe = evaluate_field_blocks(fields, pos, FieldContext(t, geo), plan.layout)  # step 1
    parts = _spans(model, plan, fe, pos)  # steps 2–3, group by group
    return Diagnosis(fe, geo, *_assemble(plan, parts, b, n_rob))


def _assemble(plan: LocalPlan, parts, b: int, n_rob: int):
    """The team's holonomic Jacobian (B, k_h, 2N) and :class:`LocalSpan` from the groups'."""
    h = np.zeros((b, 2 * n_rob))
    nu = np.zeros((b, plan.num_hol_rows))
    jac = np.zeros((b, plan.num_hol_rows, 2 * n_rob))
    mus, dim = [], np.zeros(b, dtype=np.int64)
    for tp, (span, jac_t) in zip(plan.templates, parts):
        k = tp.count
        h[:, tp.coords] = span.h.reshape(b, k, -1)
        mus.append(span.mu.reshape(b, -1))
        dim += span.dim.reshape(b, k).sum(axis=1)
        if tp.hrows.shape[1]:
            nu[:, tp.hrows] = span.field_multipliers.reshape(b, k, -1)
            jac[:, tp.hrows[:, :, None], tp.coords[:, None, :]] = jac_t.reshape(b, k, *jac_t.shape[1:])
    mu = np.sort(np.concatenate(mus, axis=1), axis=1)  # NaN (padding) last
    return jac, LocalSpan(h, mu, None, dim, nu, parts)


def _parts_of(model, diag, pos: np.ndarray) -> tuple:
    """The per-template spans of a local diagnosis (recomputed from its fields when a caller
    rebuilt the diagnosis as a plain :class:`Span`, e.g. merging rows after a reset)."""
    if isinstance(diag.span, LocalSpan) and diag.span.parts:
        return diag.span.parts
    return _spans(model, local_plan(model), diag.fields, pos)


def robot_curvature(blocks: np.ndarray, model) -> np.ndarray:
    """(B, N, 2) ascending eigenvalues of each robot's own block M_i⁻¹ J_ii, from the flat group
    blocks (B, H) (the local scheme's form of ``FormationCore._curvature``)."""
    layout = local_plan(model).layout
    hb = blocks[:, layout.robot_entries] / model.mass[None, :, None, None]  # (B, N, 2, 2)
    a, c = hb[..., 0, 0], hb[..., 1, 1]
    off = 0.5 * (hb[..., 0, 1] + hb[..., 1, 0])
    mid = 0.5 * (a + c)
    rad = np.hypot(0.5 * (a - c), off)
    return np.stack([mid - rad, mid + rad], -1)


# ----------------------------------------------------------------------------- steps 4–7


@dataclass(frozen=True)
class _Parts:
    """What one template's groups computed in a stage (for RK4's re-projection)."""

    stages: tuple


@dataclass(frozen=True)
class _LocalStage(_Stage):
    """The team's stage in the local scheme, with its groups' stages (``parts``)."""

    parts: _Parts = _Parts(())


def _sub_diagnosis(plan, tp, span, jac_t, fe: FieldEval, b: int):
    bk = b * tp.count
    sub_fe = FieldEval(
        np.zeros(bk),
        _rows(fe.grad, tp.coords),
        _template_blocks(plan.layout, fe.hess, tp),
        None if fe.grad_t is None else _rows(fe.grad_t, tp.coords),
    )
    return Diagnosis(sub_fe, None, jac_t, span)


def stage(model, fields, pos, heading, t, lam, vel_override, geometry_fn, dt, diag=None):
    """Steps 1–7 at one state in the local scheme (see the module docstring); returns the
    global scheme's ``_Stage`` for the team, with the groups' own stages attached."""
    plan = local_plan(model)
    b, n_rob = pos.shape[:2]
    d = diag if diag is not None else diagnose(model, fields, pos, t, geometry_fn)
    parts = _parts_of(model, d, pos)
    vel = np.empty((b, n_rob, 2))
    vel_des = np.empty((b, n_rob, 2))
    force = np.empty((b, n_rob, 2))
    omega = np.empty((b, n_rob))
    sat = np.empty((b, n_rob))
    move_heading = np.empty((b, n_rob))
    mult = np.zeros((b, plan.num_mult))
    vres = np.zeros(b)
    stages = []
    for tp, (span, jac_t) in zip(plan.templates, parts):
        k, s = tp.count, tp.size
        sub_d = _sub_diagnosis(plan, tp, span, jac_t, d.fields, b)
        st = _stage(
            tp.model,
            (),
            _rows(pos, tp.robots),
            _rows(heading, tp.robots),
            np.repeat(t, k),
            None if lam is None else _rows(lam, tp.robots),
            None if vel_override is None else _rows(vel_override, tp.robots),
            None,
            dt,
            sub_d,
        )
        stages.append(st)
        vel[:, tp.robots] = st.vel.reshape(b, k, s, 2)
        vel_des[:, tp.robots] = st.vel_des.reshape(b, k, s, 2)
        force[:, tp.robots] = st.force.reshape(b, k, s, 2)
        omega[:, tp.robots] = st.omega.reshape(b, k, s)
        sat[:, tp.robots] = st.saturation.reshape(b, k, s)
        move_heading[:, tp.robots] = st.heading.reshape(b, k, s)
        if tp.mcols.shape[1]:
            mult[:, tp.mcols] = st.multipliers.reshape(b, k, -1)
        vres = np.maximum(vres, st.vres.reshape(b, k).max(axis=1))
    fe = d.fields
    q = fe.grad / model.params.tau if fe.grad_t is None else fe.grad / model.params.tau + fe.grad_t
    vel, sat, vres = _team_descent(plan, stages, pos, vel, sat, vres, q)
    return _LocalStage(
        vel, omega, d, vel_des, mult, force, sat, vres, np.zeros((b, 0, 2 * n_rob)), move_heading,
        _Parts(tuple(stages)),
    )  # fmt: skip


def _team_descent(plan, stages, pos, vel, sat, vres, q):
    """Step 6's safeguard on the whole team (``step._keep_descent``): each group's stage saturated
    it by one factor s_G; where that turns a descending team (qᵀẊ ≤ 0 before saturation) into a
    climbing one, every robot of that row takes the row's smallest factor instead."""
    b = vel.shape[0]
    v = vel.reshape(b, -1)
    after = np.einsum("bn,bn->b", q, v)
    before = np.zeros(b)
    for tp, st in zip(plan.templates, stages):
        k = tp.count
        dot = np.einsum("bkn,bkn->bk", q[:, tp.coords], v[:, tp.coords])
        s_g = st.saturation.reshape(b, k, -1)[..., 0]
        before += (dot / s_g).sum(axis=1)
    flip = (before <= 0.0) & (after > 0.0)
    if not np.any(flip):
        return vel, sat, vres
    smin = sat.min(axis=1)
    vel, sat, vres = vel.copy(), sat.copy(), vres.copy()
    factor = np.where(flip[:, None], smin[:, None] / sat, 1.0)
    vel *= factor[..., None]
    sat[flip] = smin[flip, None]
    vres[flip] = 0.0
    for tp, st in zip(plan.templates, stages):
        k = tp.count
        r = velocity_residual(
            st.rows, tp.model._plan.nonlin, _rows(pos, tp.robots), st.heading, _rows(vel, tp.robots)
        ).reshape(b, k)
        vres = np.where(flip, np.maximum(vres, r.max(axis=1)), vres)
    return vel, sat, vres


def reproject(model, st, vel_avg, pos, heading):
    """RK4's re-projection (``step._reproject``): the averaged velocity projected back onto
    every velocity row group by group (in each group's first-stage metric), then saturated by
    group with step 6's safeguard on the whole team."""
    plan = local_plan(model)
    p = model.params
    b, n_rob = pos.shape[:2]
    vel = np.empty((b, n_rob, 2))
    for tp, sub_st in zip(plan.templates, st.parts.stages):
        k, s = tp.count, tp.size
        sp = tp.model._plan
        kw = dict(nonlinear=sp.nonlin, gn_iters=p.gauss_newton_iters, gn_tol=p.gauss_newton_tol)
        rows = sub_st.rows[:, sub_st.diag.jac.shape[1] :]  # the holonomic rows are held by the modes
        vf, _ = _project(
            tp.model, _rows(vel_avg, tp.robots).reshape(b * k, -1), _rows(pos, tp.robots),
            _rows(heading, tp.robots), rows, sub_st.diag, kw,
        )  # fmt: skip
        vel[:, tp.robots] = vf.reshape(b, k, s, 2)
    speed = np.hypot(vel[..., 0], vel[..., 1])
    fe = st.diag.fields
    q = fe.grad / p.tau if fe.grad_t is None else fe.grad / p.tau + fe.grad_t
    sat = _keep_descent(model._plan.saturation(speed, speed_limits(st.omega, model.vehicles), model.groups), vel, q)
    vel = vel * sat[..., None]
    vres = np.zeros(b)
    for tp, sub_st in zip(plan.templates, st.parts.stages):
        r = velocity_residual(
            sub_st.rows, tp.model._plan.nonlin, _rows(pos, tp.robots), _rows(heading, tp.robots),
            _rows(vel, tp.robots),
        )  # fmt: skip
        vres = np.maximum(vres, r.reshape(b, tp.count).max(axis=1))
    return vel, vres


# ----------------------------------------------------------------------------- step 8


def project(model, pos: np.ndarray) -> PositionProjection:
    """:func:`~formation_env.law.projection.project_positions` group by group: the Newton steps
    of one group do not move another (no constraint joins two groups); each group stops at the
    tolerance on its own. Residual and iteration count are the team's largest."""
    plan = local_plan(model)
    p = model.params
    b = pos.shape[0]
    out = np.array(pos, dtype=np.float64, copy=True)
    res = np.zeros(b)
    iters = np.zeros(b, dtype=np.int64)
    for tp in plan.templates:
        sub = tp.model
        if not sub.holonomic:
            continue
        k, s = tp.count, tp.size
        pr = project_positions(
            _rows(pos, tp.robots), sub.mass_coord, sub.holonomic, tol=p.projection_tol,
            max_iter=p.projection_max_iter,
        )  # fmt: skip
        out[:, tp.robots] = pr.pos.reshape(b, k, s, 2)
        res = np.maximum(res, pr.residual.reshape(b, k).max(axis=1))
        iters = np.maximum(iters, pr.iterations.reshape(b, k).max(axis=1))
    return PositionProjection(out, res, iters)
