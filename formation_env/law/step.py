"""One step of the formation law (DESIGN §4 steps 1–8), batched, state in, state out.

    fields → tangent → span → λ → velocity constraints → saturation per group
           → vehicles → integration (Euler with substeps, or RK4) → position projection

Collisions (step 9) belong to the world layer, which is the only one that knows pymunk;
the law asks it for obstacle distances through ``geometry_fn`` and never imports it.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from formation_env import _jit
from formation_env._records import Deferred, build_deferred
from formation_env._records import build as _build
from formation_env.errors import InfeasibleConstraintsError, NonFiniteError, ShapeError
from formation_env.law import _constrained, _kernels
from formation_env.law._checks import as_float_array, check_positive
from formation_env.law.constraints import (
    HolonomicConstraint,
    VelocityConstraint,
    _holonomic_stack,
)
from formation_env.law.fields import (
    _TRUSTED,
    FieldContext,
    FieldEval,
    FieldTerm,
    ObstacleGeometry,
    evaluate_fields,
)
from formation_env.law.projection import (
    PositionProjection,
    _min_norm_correction,
    project_positions,
    project_velocity,
)
from formation_env.law.span import Span, _span_compiled, _span_modes
from formation_env.law.vehicles import VehicleSpec, speed_limits, turn_rate

__all__ = [
    "Diagnosis",
    "FormationModel",
    "LawParams",
    "LawState",
    "StepInfo",
    "constraint_groups",
    "diagnose",
    "lambda_blocks",
    "law_step",
]

GeometryFn = Callable[[np.ndarray, np.ndarray], ObstacleGeometry]


@dataclass(frozen=True)
class LawParams:
    """Numerical parameters of the law (units: seconds, metres)."""

    dt: float = 0.05
    substeps: int = 1
    integrator: str = "euler"  # "euler" (with substeps) or "rk4"
    tau: float = 1.0
    mu_floor: float = 1e-2
    projection_tol: float = 1e-10
    projection_max_iter: int = 30
    gauss_newton_iters: int = 20
    gauss_newton_tol: float = 1e-12
    rank_tol: float = 1e-9
    car_iterations: int = 60  # fixed-point iterations of a car's (speed, turn) pair, step 7
    #: step 3 over the whole team ("global") or per constrained group on J's diagonal blocks
    #: ("local", DESIGN §4 "Local scheme"; :mod:`formation_env.law.local`)
    scheme: str = "global"

    def __post_init__(self) -> None:
        for name in ("dt", "tau", "mu_floor", "projection_tol", "gauss_newton_tol", "rank_tol"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v > 0):
                raise ShapeError(f"LawParams.{name}: must be a positive finite number, got {v!r}")
        for name in ("substeps", "projection_max_iter", "gauss_newton_iters", "car_iterations"):
            v = getattr(self, name)
            if not (isinstance(v, int | np.integer) and v >= 1):
                raise ShapeError(f"LawParams.{name}: must be an integer >= 1, got {v!r}")
        if self.integrator not in ("euler", "rk4"):
            raise ShapeError(
                f"LawParams.integrator: expected 'euler' or 'rk4', got {self.integrator!r}"
            )
        if self.scheme not in ("global", "local"):
            raise ShapeError(f"LawParams.scheme: expected 'global' or 'local', got {self.scheme!r}")


def constraint_groups(
    num_robots: int, constraints: Sequence[HolonomicConstraint | VelocityConstraint]
) -> np.ndarray:
    """Label (N,) of the connected components of robots joined by constraints (union–find)."""
    parent = list(range(num_robots))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for con in constraints:
        rob = list(con.robots)
        for r in rob[1:]:
            ra, rb = find(rob[0]), find(r)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(i) for i in range(num_robots)])
    _, labels = np.unique(roots, return_inverse=True)
    return labels.astype(np.intp)


@dataclass(frozen=True)
class FormationModel:
    """Everything fixed about a team: masses, field terms, constraints, vehicles, parameters.

    ``velocity`` holds the formation-level velocity constraints (towing, pursuit, equal
    speeds, parallel headings); the vehicles' no-slip rows come from ``vehicles``.
    """

    mass: np.ndarray
    fields: tuple[FieldTerm, ...] = ()
    holonomic: tuple[HolonomicConstraint, ...] = ()
    velocity: tuple[VelocityConstraint, ...] = ()
    vehicles: VehicleSpec | None = None
    params: LawParams = field(default_factory=LawParams)
    groups: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        m = as_float_array("FormationModel.mass", self.mass, (None,))
        if m.shape[0] == 0:
            raise ShapeError("FormationModel.mass: a team needs at least one robot")
        check_positive("FormationModel.mass", m)
        object.__setattr__(self, "mass", m)
        n = m.shape[0]
        object.__setattr__(self, "fields", tuple(self.fields))
        object.__setattr__(self, "holonomic", tuple(self.holonomic))
        object.__setattr__(self, "velocity", tuple(self.velocity))
        veh = self.vehicles if self.vehicles is not None else VehicleSpec.uniform(n)
        if veh.num_robots != n:
            raise ShapeError(
                f"FormationModel.vehicles: describes {veh.num_robots} robots, mass has {n}"
            )
        object.__setattr__(self, "vehicles", veh)
        for con in (*self.holonomic, *self.velocity):
            con.check(n)
        object.__setattr__(self, "groups", constraint_groups(n, (*self.holonomic, *self.velocity)))
        if self.params.integrator == "rk4" and np.any(veh.nonholonomic):
            raise ShapeError(
                "LawParams.integrator: 'rk4' re-runs the turn of non-holonomic vehicles at every stage, and the "
                "average of four stage velocities along four headings is along none of them; use 'euler' (with "
                "substeps) for teams with unicycle, diff_drive or car robots"
            )
        for con in self.velocity:
            if not con.linear and type(con).quadratic_form is VelocityConstraint.quadratic_form:
                raise ShapeError(
                    f"FormationModel.velocity: {con.describe()} is nonlinear but not a quadratic form in the "
                    "velocity; the law solves nonlinear rows as quadratic forms (provide quadratic_form)"
                )

    @property
    def num_robots(self) -> int:
        return int(self.mass.shape[0])

    @functools.cached_property
    def mass_coord(self) -> np.ndarray:
        """Diagonal of M, (2N,) (read-only, computed once: the model is frozen)."""
        mc = np.repeat(self.mass, 2)
        mc.setflags(write=False)
        return mc

    @functools.cached_property
    def _mc_rows(self) -> dict[int, np.ndarray]:
        return {}

    def _mass_coord_rows(self, b: int) -> np.ndarray:
        """``mass_coord`` repeated to (B, 2N), C-contiguous (read-only, one per batch size)."""
        mc = self._mc_rows.get(b)
        if mc is None:
            mc = np.repeat(self.mass_coord[None], b, axis=0)
            mc.setflags(write=False)
            self._mc_rows[b] = mc
        return mc

    @functools.cached_property
    def _plan(self) -> _StagePlan:
        """What :func:`_stage` needs from the fixed model data (computed once)."""
        return _StagePlan(self)

    @functools.cached_property
    def free_team(self) -> bool:
        """No constraints, holonomic robots, one Euler substep: the law step is λh, saturated
        per robot and moved (the compiled fast path of :func:`law_step`)."""
        p = self.params
        return (
            not self.holonomic
            and not self.velocity
            and not np.any(self.vehicles.nonholonomic)
            and not self.vehicles.has_diff_drive
            and p.integrator == "euler"
            and p.substeps == 1
        )

    @functools.cached_property
    def _tables(self):
        """The compiled constrained law's tables of this model (``law._constrained.pack``), or
        ``None`` where some constraint has no compiled form (the numpy path runs)."""
        return _constrained.pack(self)

    def project(self, pos: np.ndarray):
        """Project ``pos`` (B, N, 2) onto the holonomic constraints; see :func:`project_positions`
        (in the local scheme group by group, which is the same projection: no constraint joins
        two groups)."""
        p = self.params
        if p.scheme == "local" and self.holonomic:
            from formation_env.law import local

            return local.project(self, pos)
        if self.holonomic and _compiled_law(self):
            return _project_compiled(self, pos)
        return project_positions(
            pos,
            self.mass_coord,
            self.holonomic,
            tol=p.projection_tol,
            max_iter=p.projection_max_iter,
        )

    def feasible_start(self, pos: np.ndarray) -> np.ndarray:
        """Project a start configuration onto c(X) = 0, raising if the constraints cannot be met."""
        pos = as_float_array("pos", pos, (None, self.num_robots, 2))
        res = self.project(pos)
        bad = res.residual > 1e3 * self.params.projection_tol
        if np.any(bad):
            b = int(np.argmax(bad))
            c = np.concatenate([con.residual(res.pos[b : b + 1])[0] for con in self.holonomic])
            worst, offset = int(np.argmax(np.abs(c))), 0
            for con in self.holonomic:
                if worst < offset + con.num_rows:
                    break
                offset += con.num_rows
            raise InfeasibleConstraintsError(
                f"holonomic constraints cannot all hold near the start configuration of env {b}: "
                f"max |c| = {res.residual[b]:.3g} after {int(res.iterations[b])} Newton iterations, "
                f"worst {con.describe()} (residual {c[worst]:.3g}); check that the distances are consistent"
            )
        return res.pos


@dataclass(frozen=True)
class LawState:
    """Team state: ``pos`` (B, N, 2), ``heading`` (B, N), time ``t`` (B,), last velocity ``vel`` (B, N, 2)."""

    pos: np.ndarray
    heading: np.ndarray
    t: np.ndarray
    vel: np.ndarray

    @staticmethod
    def at_rest(
        pos: np.ndarray, heading: np.ndarray | None = None, t: np.ndarray | None = None
    ) -> LawState:
        pos = np.asarray(pos, dtype=np.float64)
        b, n = pos.shape[:2]
        heading = np.zeros((b, n)) if heading is None else np.asarray(heading, dtype=np.float64)
        t = np.zeros(b) if t is None else np.asarray(t, dtype=np.float64)
        return LawState(pos, heading, t, np.zeros_like(pos))

    @property
    def batch_size(self) -> int:
        return int(self.pos.shape[0])


@dataclass(frozen=True)
class StepInfo(Deferred):
    """Everything one law step computed (values at the start of the step unless stated).

    Two kinds of multipliers: ``field_multipliers`` ν = (Δ M⁻¹ Δᵀ)⁺ Δ M⁻¹ g, the holonomic
    constraints' reaction to the field (the internal field eq. 19 solves for; its force
    ``field_constraint_force`` = Δᵀν), and ``multipliers``, those of step 5's correction of the
    desired velocity Λh: first the holonomic rows (the M-orthogonal removal of Λh's part off the
    tangent space, M(Ẋ_T − Λh) = −Δᵀν), then the formation velocity rows, the vehicles' no-slip
    rows and the nonlinear rows (in the step's metric). With the compiled constrained law the
    holonomic rows' share of ``multipliers`` is computed when the field is first read (the env step
    never reads it), from the step's own Δ and Λh: the same values as computed at once.
    """

    h: np.ndarray  # (B, N, 2) span direction
    mu: np.ndarray  # (B, m) modal spectrum, ascending (l_j = −μ_j); NaN beyond tangent_dim
    tangent_dim: np.ndarray  # (B,) dimension of the tangent space of the holonomic constraints
    vel_des: np.ndarray  # (B, N, 2) Λ h (or the velocity action)
    vel: np.ndarray  # (B, N, 2) applied velocity (after constraints, limits, vehicles)
    omega: np.ndarray  # (B, N) applied turn rate
    field_multipliers: np.ndarray  # (B, k_h) ν of the field's constraint force (step 3)
    field_constraint_force: np.ndarray  # (B, N, 2) Δᵀν: the constraints' reaction to the field
    multipliers: np.ndarray  # (B, k) multipliers of step 5's correction of Λh
    constraint_force: np.ndarray  # (B, N, 2) M(vel − vel_des) before saturation
    phi: np.ndarray  # (B,) field value
    saturation: np.ndarray  # (B, N) group saturation factor s ≤ 1
    velocity_residual: np.ndarray  # (B,) max |velocity row| of the applied velocity [length/s]
    holonomic_residual: np.ndarray  # (B,) max |c(X)| after the position projection
    projection_iterations: np.ndarray  # (B,) Newton iterations of the position projection


def lambda_blocks(gain: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """λ_i = σ_i R(α_i) (DESIGN §4 step 4): gains and angles (B, N) -> blocks (B, N, 2, 2)."""
    gain = np.asarray(gain, dtype=np.float64)
    angle = np.asarray(angle, dtype=np.float64)
    c, s = gain * np.cos(angle), gain * np.sin(angle)
    out = np.empty((*c.shape, 2, 2))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    return out


@dataclass(frozen=True)
class Diagnosis:
    """Steps 1–3 of the law at one state (fields, tangent space, span): what observations need.

    Pass it back to :func:`law_step` as ``diagnosis`` for the same state and fields to skip
    recomputing them in the step's first stage. ``span`` holds the modes, the per-row tangent
    dimension and the field multipliers (:class:`formation_env.law.span.Span`).
    """

    fields: FieldEval
    geometry: ObstacleGeometry | None
    jac: np.ndarray  # (B, k, 2N) stacked holonomic Jacobian
    span: Span

    @property
    def h(self) -> np.ndarray:
        """(B, N, 2) the span direction."""
        b, n = self.span.h.shape
        return self.span.h.reshape(b, n // 2, 2)

    @property
    def mu(self) -> np.ndarray:
        return self.span.mu

    @property
    def tangent_dim(self) -> np.ndarray:
        return self.span.dim

    @property
    def field_multipliers(self) -> np.ndarray:
        return self.span.field_multipliers


def _diagnose(
    model: FormationModel,
    fields: Sequence[FieldTerm],
    pos: np.ndarray,
    t: np.ndarray,
    geometry_fn: GeometryFn | None,
) -> Diagnosis:
    p = model.params
    if p.scheme == "local":  # steps 1–3 per constrained group (DESIGN §4, "Local scheme")
        from formation_env.law import local

        return local.diagnose(model, fields, pos, t, geometry_fn)
    b, n_rob = pos.shape[:2]
    geo = None
    if geometry_fn is not None:
        geo = geometry_fn(pos, t)
        if not getattr(geometry_fn, "trusted_output", False):
            _check_geometry_output(geo, b, n_rob)
    fe = evaluate_fields(fields, pos, FieldContext(t, geo))  # step 1
    if model.holonomic and _compiled_law(model):  # compiled steps 2–3
        return _diagnose_compiled(model, fe, geo, pos)
    mc = model._mass_coord_rows(b)
    if model.holonomic:  # steps 2–3 on the curved constraint manifold, eq. (19.a)
        stack = _holonomic_stack(model.holonomic)
        jac_h = stack.jacobian(pos)
        span = _span_modes(
            fe.grad,
            fe.hess,
            mc,
            jac_h,
            lambda w: stack.weighted_hessian(pos, w),
            p.mu_floor,
            p.tau,
            fe.grad_t,
            p.rank_tol,
        )
        return Diagnosis(fe, geo, jac_h, span)
    jac_h = np.zeros((b, 0, 2 * n_rob))
    if _jit.enabled():  # step 3 without holonomic constraints, compiled
        h, mu, modes = _span_compiled(
            fe.grad, fe.hess, model.mass_coord[None], p.mu_floor, p.tau, fe.grad_t, model._plan.needs_modes
        )
        span = Span(h, mu, modes, np.full(b, 2 * n_rob, dtype=np.int64), np.zeros((b, 0)))
    else:
        span = _span_modes(fe.grad, fe.hess, mc, None, None, p.mu_floor, p.tau, fe.grad_t, p.rank_tol)
    return Diagnosis(fe, geo, jac_h, span)


def _check_geometry_output(geo: object, b: int, n_rob: int) -> None:
    """The world's answer must be well formed; NaN would silently switch an obstacle off."""
    if not isinstance(geo, ObstacleGeometry):
        raise ShapeError(f"geometry_fn: must return an ObstacleGeometry, got {type(geo).__name__}")
    k = geo.distance.shape[-1] if np.ndim(geo.distance) == 3 else -1
    if (
        np.shape(geo.distance) != (b, n_rob, k)
        or np.shape(geo.normal) != (b, n_rob, k, 2)
        or np.shape(geo.rho) != (b, n_rob, k)
        or np.shape(geo.mask) != (b, n_rob, k)
        or (geo.velocity is not None and np.shape(geo.velocity) != (b, n_rob, k, 2))
    ):
        raise ShapeError(
            f"geometry_fn: expected distance/rho/mask of shape (B, N, K) = ({b}, {n_rob}, K) and normal "
            f"(and velocity, if given) (B, N, K, 2), got {np.shape(geo.distance)}, {np.shape(geo.rho)}, "
            f"{np.shape(geo.mask)}, {np.shape(geo.normal)}"
            + ("" if geo.velocity is None else f", {np.shape(geo.velocity)}")
        )
    m = np.asarray(geo.mask, dtype=bool)
    ok = np.isfinite(geo.distance) & np.all(np.isfinite(geo.normal), axis=-1) & ~np.isnan(geo.rho)
    if geo.velocity is not None:
        ok &= np.all(np.isfinite(geo.velocity), axis=-1)
    bad = m & ~ok
    if np.any(bad):
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise NonFiniteError(
            f"geometry_fn: returned NaN or inf for {int(bad.sum())} obstacle entries (distance, normal, rho "
            f"or velocity), first at (env, robot, shape) {first}"
        )


def diagnose(
    model: FormationModel,
    state: LawState,
    *,
    fields: Sequence[FieldTerm] | None = None,
    geometry_fn: GeometryFn | None = None,
    check: bool = True,
) -> Diagnosis:
    """Fields, tangent spaces, field multipliers, modes and span direction h at ``state``
    (DESIGN §4 steps 1–3).

    ``check=False`` skips validating ``state`` and the field inputs, for callers whose arrays
    are well formed by construction (the env core); bad input then fails deep inside numpy.
    """
    if check:
        state = _check_state(model, state)
    terms = model.fields if fields is None else fields if type(fields) is tuple else tuple(fields)
    token = _TRUSTED.set(True)
    try:
        return _diagnose(model, terms, state.pos, state.t, geometry_fn)
    finally:
        _TRUSTED.reset(token)


@dataclass(frozen=True)
class _Stage:
    vel: np.ndarray
    omega: np.ndarray
    diag: Diagnosis
    vel_des: np.ndarray
    multipliers: np.ndarray
    force: np.ndarray
    saturation: np.ndarray
    vres: np.ndarray
    rows: np.ndarray  # (B, k, 2N) every linear velocity row at this stage (for re-projection)
    heading: np.ndarray  # (B, N) the heading the no-slip rows used


class _StagePlan:
    """The fixed parts of :func:`_stage` for one model: constraint split, no-slip rows, groups."""

    def __init__(self, model: FormationModel) -> None:
        n_rob = model.num_robots
        self.lin_form = tuple(c for c in model.velocity if c.linear)
        self.nonlin = [c for c in model.velocity if not c.linear]
        self.no_slip = model.vehicles.no_slip_constraints()
        self.slip_robots = np.array([c.robot for c in self.no_slip], dtype=np.intp)
        #: the projection of step 5 needs the span's modes (some velocity row besides the holonomic ones)
        self.needs_modes = bool(self.lin_form or self.nonlin or self.no_slip)
        groups = model.groups
        self.singletons = bool(groups.max() + 1 == n_rob)
        self.num_groups = int(groups.max()) + 1
        self.order = np.argsort(groups, kind="stable")
        self.starts = np.searchsorted(groups[self.order], np.arange(self.num_groups))
        self.one_group = self.num_groups == 1
        self.cars = model.vehicles.has_car

    def slip_rows(self, pos: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """The no-slip rows of every non-holonomic robot, stacked (B, k, 2N)."""
        b, n_rob = pos.shape[:2]
        k = len(self.no_slip)
        out = np.zeros((b, k, n_rob, 2))
        for row, r in enumerate(self.slip_robots):
            th = heading[:, r]
            out[:, row, r, 0] += -np.sin(th)
            out[:, row, r, 1] += np.cos(th)
        return out.reshape(b, k, 2 * n_rob)

    def saturation(self, speed: np.ndarray, limit: np.ndarray, groups: np.ndarray) -> np.ndarray:
        """:func:`_group_saturation` with the group layout precomputed (min is exact in any order)."""
        ratio = np.where(speed > limit, limit / np.where(speed > 0, speed, 1.0), 1.0)
        if self.singletons:
            return ratio
        if self.one_group:
            per_group = np.minimum(ratio.min(axis=1, keepdims=True), 1.0)
            return np.repeat(per_group, groups.shape[0], axis=1)
        per_group = np.minimum(np.minimum.reduceat(ratio[:, self.order], self.starts, axis=1), 1.0)
        return per_group[:, groups]


def _group_saturation(
    speed: np.ndarray, limit: np.ndarray, groups: np.ndarray, singletons: bool = False
) -> np.ndarray:
    """One factor s = min(1, min_i∈g limit_i/|v_i|) per constrained group, broadcast to robots.

    ``singletons``: every robot is its own group (then s is the robot's own factor).
    """
    ratio = np.where(speed > limit, limit / np.where(speed > 0, speed, 1.0), 1.0)
    if singletons:
        return ratio
    num_groups = int(groups.max()) + 1
    per_group = np.ones((speed.shape[0], num_groups))
    np.minimum.at(per_group, (slice(None), groups), ratio)
    return per_group[:, groups]


def _keep_descent(sat: np.ndarray, vel: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Per-group factors that would turn a descent direction (qᵀẊ ≤ 0) into an ascent one are
    replaced, in that row, by the smallest factor for every robot (a positive multiple of Ẋ).

    Groups are coupled through the field's Hessian, so one group may climb while the team
    descends; scaling groups by different factors could then make the team climb."""
    b = vel.shape[0]
    v = vel.reshape(b, -1)
    before = np.einsum("bn,bn->b", q, v)
    after = np.einsum("bn,bn->b", q, (vel * sat[..., None]).reshape(b, -1))
    flip = (before <= 0.0) & (after > 0.0)
    if not np.any(flip):
        return sat
    out = sat.copy()
    out[flip] = sat[flip].min(axis=1, keepdims=True)
    return out


def _project(model, vd, pos, heading, rows, diag, kw):
    """Step 5 in the step's metric (the span's modes), or the identity without any row."""
    if rows.shape[1] == 0 and not kw["nonlinear"] and not model.holonomic:
        b = vd.shape[0]
        return vd, np.zeros((b, 0))
    p = model.params
    modes = diag.span.modes
    curv = diag.span.curvature(p.mu_floor) if modes is not None else None
    proj = project_velocity(
        vd, model.mass_coord, pos, heading, linear_rows=rows, modes=modes, curvature=curv, **kw
    )
    return proj.vel, proj.multipliers


def _stage(
    model: FormationModel,
    fields: Sequence[FieldTerm],
    pos: np.ndarray,
    heading: np.ndarray,
    t: np.ndarray,
    lam: np.ndarray | None,
    vel_override: np.ndarray | None,
    geometry_fn: GeometryFn | None,
    dt: float,
    diag: Diagnosis | None = None,
) -> _Stage:
    """Steps 1–7 of the law at one state: the velocity and turn rate to integrate over ``dt``."""
    p = model.params
    if p.scheme == "local":  # steps 3 and 5 group by group, the rest unchanged
        from formation_env.law import local

        return local.stage(model, fields, pos, heading, t, lam, vel_override, geometry_fn, dt, diag)
    b, n_rob = pos.shape[:2]
    mc = model.mass_coord
    d = diag if diag is not None else _diagnose(model, fields, pos, t, geometry_fn)
    fe, jac_h, h = d.fields, d.jac, d.h
    base = h if vel_override is None else vel_override
    vel_des = base if lam is None else (lam @ base[..., None])[..., 0]  # step 4
    # step 5: every velocity-level row at once, in the step's metric
    veh = model.vehicles
    plan = model._plan
    lin_form = [c.rows(pos, heading) for c in plan.lin_form]
    form_rows = np.concatenate(lin_form, axis=1) if lin_form else np.zeros((b, 0, 2 * n_rob))
    vd = vel_des.reshape(b, -1)
    kw = dict(nonlinear=plan.nonlin, gn_iters=p.gauss_newton_iters, gn_tol=p.gauss_newton_tol)
    omega = np.zeros((b, n_rob))
    move_heading = heading
    q = fe.grad / p.tau if fe.grad_t is None else fe.grad / p.tau + fe.grad_t
    if plan.no_slip:
        # step 7 (turn, then move): each non-holonomic robot first turns, rate-bounded, toward
        # the direction the formation rows alone allow; the no-slip rows then use the heading
        # after that turn. A rigid group of such vehicles can move only when their headings fit
        # one instantaneous centre of rotation, which a turn that lands exactly on the free
        # direction gives and a turn that stops short never does.
        free, _ = _project(model, vd, pos, heading, form_rows, d, kw)
        direction = free.reshape(b, n_rob, 2)
        omega_des = turn_rate(heading, direction, veh, dt)
        omega = omega_des
        rounds = p.car_iterations if plan.cars else 1
        for it in range(rounds):
            move_heading = heading + dt * omega
            all_rows = np.concatenate([form_rows, plan.slip_rows(pos, move_heading)], axis=1)
            vel_flat, mult = _project(model, vd, pos, move_heading, all_rows, d, kw)
            vel = vel_flat.reshape(b, n_rob, 2)
            speed = np.hypot(vel[..., 0], vel[..., 1])
            sat = _keep_descent(plan.saturation(speed, speed_limits(omega, veh), model.groups), vel, q)
            if it == rounds - 1:
                break
            # a car's turn is bounded by the speed it applies in this same step: |ω| ≤ |v| tan δ/L.
            # Turning less changes the heading the car moves along, hence its speed: iterate
            # ω ← clip(ω_des, ±|v(ω)| tan δ/L) from the full turn down to the largest pair that
            # fits. A row that has converged keeps its ω (and so recomputes the same pair), so a
            # row's result never depends on the others in the batch.
            new = turn_rate(heading, direction, veh, dt, car_speed=speed * sat)
            settled = np.all(np.abs(new - omega) <= 1e-13 * (1.0 + np.abs(omega)), axis=1)
            if np.all(settled):
                break
            omega = np.where(settled[:, None], omega, new)
    else:
        all_rows = form_rows
        vel_flat, mult = _project(model, vd, pos, heading, all_rows, d, kw)
        vel = vel_flat.reshape(b, n_rob, 2)
        speed = np.hypot(vel[..., 0], vel[..., 1])
        sat = _keep_descent(plan.saturation(speed, speed_limits(omega, veh), model.groups), vel, q)
    if model.holonomic:  # the holonomic rows' share of the correction (M-orthogonal, off T)
        inv_sqrt = 1.0 / np.sqrt(mc)[None]
        _, nu_h = _min_norm_correction(jac_h, -np.einsum("bkn,bn->bk", jac_h, vd), inv_sqrt, 1e-10)
        mult = np.concatenate([nu_h, mult], axis=1)
    force = (mc * (vel.reshape(b, -1) - vd)).reshape(b, n_rob, 2)
    # step 6: one saturation factor per constrained group (keeps every homogeneous row)
    vel = vel * sat[..., None]
    rows = np.concatenate([jac_h, all_rows], axis=1)
    return _Stage(
        vel,
        omega,
        d,
        vel_des,
        mult,
        force,
        sat,
        velocity_residual(rows, plan.nonlin, pos, move_heading, vel),
        rows,
        move_heading,
    )


def velocity_residual(
    rows: np.ndarray,
    nonlinear: Sequence[VelocityConstraint],
    pos: np.ndarray,
    heading: np.ndarray,
    vel: np.ndarray,
) -> np.ndarray:
    """Max |residual| (B,) [length/s] of the linear ``rows`` (B, k, 2N) and the nonlinear
    constraints (in velocity units, ``velocity_residual``) at ``vel`` (B, N, 2)."""
    b = vel.shape[0]
    res = np.zeros(b)
    if rows.shape[1]:
        res = np.max(np.abs(np.einsum("bkn,bn->bk", rows, vel.reshape(b, -1))), axis=1)
    for c in nonlinear:
        res = np.maximum(res, np.max(np.abs(c.velocity_residual(pos, heading, vel)), axis=1))
    return res


def _check_state(model: FormationModel, state: LawState) -> LawState:
    n = model.num_robots
    pos = as_float_array("state.pos", state.pos, (None, n, 2))
    b = pos.shape[0]
    heading = as_float_array("state.heading", state.heading, (b, n))
    t = as_float_array("state.t", state.t, (b,))
    vel = as_float_array("state.vel", state.vel, (b, n, 2))
    return LawState(pos, heading, t, vel)


def law_step(
    model: FormationModel,
    state: LawState,
    *,
    lam: np.ndarray | None = None,
    vel_override: np.ndarray | None = None,
    fields: Sequence[FieldTerm] | None = None,
    geometry_fn: GeometryFn | None = None,
    diagnosis: Diagnosis | None = None,
    check: bool = True,
) -> tuple[LawState, StepInfo]:
    """Advance the team by ``model.params.dt`` under the formation law.

    Args:
        model: the team (masses, fields, constraints, vehicles, parameters).
        state: positions (B, N, 2), headings (B, N), time (B,), last velocity.
        lam: λ(t) blocks (B, N, 2, 2), one per robot (eq. 18); ``None`` is λ = I (the pure law).
        vel_override: (B, N, 2) desired velocities that replace h (the ``velocity`` ablation).
        fields: field terms to use this step instead of ``model.fields`` (action-shaped φ_int).
        geometry_fn: ``(pos, t) -> ObstacleGeometry`` for the obstacle field (the world layer).
        diagnosis: :func:`diagnose` of this same state with these same fields, to reuse (optional).
        check: validate the inputs (``False`` for callers whose arrays are well formed by
            construction, such as the env core).

    Returns:
        The new state and a :class:`StepInfo`. Inputs are never modified.
    """
    terms = model.fields if fields is None else fields if type(fields) is tuple else tuple(fields)
    if check:
        state = _check_state(model, state)
        b, n = state.pos.shape[:2]
        if lam is not None:
            lam = as_float_array("lam", lam, (b, n, 2, 2))
        if vel_override is not None:
            vel_override = as_float_array("vel_override", vel_override, (b, n, 2))
    token = _TRUSTED.set(True)  # trusted_inputs() without contextlib's generator (per step)
    try:
        return _law_step(model, state, lam, vel_override, terms, geometry_fn, diagnosis)
    finally:
        _TRUSTED.reset(token)


_NO_LAM = np.zeros((1, 1, 2, 2))  # placeholder for the kernel's λ argument when λ = I


def _law_step_free(model, state, lam, vel_override, terms, geometry_fn, diagnosis):
    """:func:`_law_step` for a ``model.free_team`` by the compiled kernel (same results to rounding)."""
    b, n = state.pos.shape[:2]
    p = model.params
    d = diagnosis if diagnosis is not None else _diagnose(model, terms, state.pos, state.t, geometry_fn)
    vel_des, vel = np.empty((b, n, 2)), np.empty((b, n, 2))
    sat, pos = np.empty((b, n)), np.empty((b, n, 2))
    fe = d.fields
    q = fe.grad / p.tau if fe.grad_t is None else fe.grad / p.tau + fe.grad_t
    _jit.pick(_kernels.free_stage_kernel, b)(
        d.h,
        _NO_LAM if lam is None else lam,
        lam is not None,
        d.h if vel_override is None else vel_override,
        vel_override is not None,
        model.vehicles.v_max,
        float(p.dt),
        state.pos,
        q,
        vel_des,
        vel,
        sat,
        pos,
    )
    zero = np.zeros(b)
    heading = (state.heading + np.pi) % (2 * np.pi) - np.pi
    new = _build(LawState, pos, heading, state.t + p.dt, vel)
    sp = d.span
    info = _build(
        StepInfo, d.h, sp.mu, sp.dim, vel_des, vel, np.zeros((b, n)), np.zeros((b, 0)), np.zeros((b, n, 2)),
        np.zeros((b, 0)), np.zeros((b, n, 2)), d.fields.value, sat, zero, zero, np.zeros(b, dtype=np.int64),
    )  # fmt: skip
    return new, info





def _compiled_law(model: FormationModel) -> bool:
    """Whether ``model``'s constrained law runs by the kernels of :mod:`formation_env.law._constrained`."""
    # the local scheme has its own per-group path (law.local); the compiled law is the global one
    return model.params.scheme == "global" and _constrained.enabled() and model._tables is not None


def _c(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def _project_compiled(model: FormationModel, pos: np.ndarray):
    """:meth:`FormationModel.project` by the compiled kernel (same results to rounding)."""
    tab = model._tables
    p = model.params
    pos = _c(pos)
    b = pos.shape[0]
    out, res, iters = np.empty_like(pos), np.empty(b), np.empty(b, dtype=np.int64)
    _jit.pick(_constrained.project_kernel, b)(
        pos, model.mass_coord[None], tab.hk, tab.hi, tab.hp, float(p.projection_tol),
        int(p.projection_max_iter), 1e-10, tab.qr_first, _constrained.nchunk(b), tab.wsize, out, res,
        iters,
    )  # fmt: skip
    return PositionProjection(out, res, iters)


def _diagnose_compiled(model: FormationModel, fe: FieldEval, geo, pos: np.ndarray) -> Diagnosis:
    """Steps 2–3 with holonomic constraints by the compiled kernel (``span._span_modes``)."""
    tab = model._tables
    b, n = fe.grad.shape
    k = tab.num_holonomic
    h, mu, modes = np.empty((b, n)), np.empty((b, n)), np.empty((b, n, n))
    dim, nu, jac = np.empty(b, dtype=np.int64), np.empty((b, k)), np.empty((b, k, n))
    gt = fe.grad_t
    _jit.pick(_constrained.span_kernel, b)(
        _c(pos), fe.grad, fe.hess, fe.grad if gt is None else gt, gt is not None, *tab.span_args,
        _constrained.nchunk(b), tab.wsize, h, mu, modes, dim, nu, jac,
    )  # fmt: skip
    return span_diagnosis(fe, geo, jac, h, mu, modes, dim, nu)


def span_diagnosis(fe: FieldEval, geo, jac, h, mu, modes, dim, nu) -> Diagnosis:
    """The :class:`Diagnosis` of ``span_kernel``'s outputs (h (B, n), μ (B, n), modes (B, n, n),
    dim (B,), ν (B, K), Δ (B, K, n)) for the fields ``fe`` and obstacle geometry ``geo``: μ and
    the modes cut to the batch's largest tangent dimension, as the numpy reference pads them."""
    b, n = h.shape
    m = int(dim[0]) if b == 1 else int(dim.max()) if b else 0
    if m < n:
        mu, modes = np.ascontiguousarray(mu[:, :m]), np.ascontiguousarray(modes[:, :, :m])
    return _build(Diagnosis, fe, geo, jac, _build(Span, h, mu, modes, dim, nu))


_NO_VEL = np.zeros((1, 1, 2))  # placeholder for the kernel's velocity-action argument
_NO_POS, _NO_HEAD = np.empty((1, 1, 2)), np.empty((1, 1))
_NO_RES, _NO_ITERS = np.empty(1), np.empty(1, dtype=np.int64)


def _compiled_stage(model, d: Diagnosis, pos, heading, lam, vel_override, dt, integrate, wrap):
    """Steps 4–7 (and with ``integrate`` the Euler move and step 8) by the compiled kernel, for
    the diagnosis ``d`` at (``pos``, ``heading``). Returns (vel_des, vel, omega, multipliers,
    constraint force, saturation, vres, field constraint force, new pos, new heading, holonomic
    residual, projection iterations); the last four only with ``integrate``. The multipliers'
    holonomic columns are left unwritten: :func:`_hol_multipliers` fills them on demand."""
    tab = model._tables
    b, n_rob = pos.shape[:2]
    sp = d.span
    fe = d.fields
    gt = fe.grad_t
    modes, mu = sp.modes, sp.mu
    if modes is None:  # no velocity rows and no holonomic ones: the kernel never reads them
        modes, mu = np.zeros((b, 2 * n_rob, 1)), np.ones((b, 1))
    vel_des, vel, force, fforce = np.empty((4, b, n_rob, 2))  # views of one block, each C-contiguous
    omega, sat, used = np.empty((3, b, n_rob))
    mult, vres = np.empty((b, d.jac.shape[1] + tab.num_velocity)), np.empty(b)
    if integrate:
        new_pos, new_heading = np.empty((b, n_rob, 2)), np.empty((b, n_rob))
        hres, iters = np.empty(b), np.empty(b, dtype=np.int64)
    else:
        new_pos, new_heading, hres, iters = _NO_POS, _NO_HEAD, _NO_RES, _NO_ITERS
    # the diagnosis' arrays are C-contiguous by construction (kernel outputs, numpy results,
    # merged copies); the state and the actions may come from a caller
    _jit.pick(_constrained.step_kernel, b)(
        _c(pos), _c(heading), sp.h, _NO_LAM if lam is None else _c(lam), lam is not None,
        _NO_VEL if vel_override is None else _c(vel_override), vel_override is not None,
        modes, mu, sp.dim, d.jac, sp.field_multipliers, fe.grad,
        fe.grad if gt is None else gt, gt is not None, *tab.stage_args, float(dt), integrate, wrap, False,
        _constrained.nchunk(b), tab.wsize, vel_des, vel, omega, mult, force, sat, used, vres, fforce,
        new_pos, new_heading, hres, iters,
    )  # fmt: skip
    return vel_des, vel, omega, mult, force, sat, vres, fforce, new_pos, new_heading, hres, iters


def _hol_multipliers(model, jac: np.ndarray, vel_des: np.ndarray, mult: np.ndarray):
    """A function that fills the holonomic columns of ``mult`` (B, K + k_v), which
    :func:`_compiled_stage` left unwritten, from the stage's Δ (B, K, 2N) and Λh ``vel_des``
    (B, N, 2), and returns it: the step's multipliers, computed when first read."""

    def fill() -> np.ndarray:
        k = jac.shape[1]
        if k:
            tab = model._tables
            b = jac.shape[0]
            _jit.pick(_constrained.hol_multipliers_kernel, b)(
                jac, vel_des, model.mass_coord[None], tab.qr_first, _constrained.nchunk(b), tab.wsize, mult
            )
        return mult

    return fill


def _law_step_compiled(model, state, lam, vel_override, terms, geometry_fn, diagnosis):
    """:func:`_law_step` for a model whose constraints all have compiled forms (``model._tables``):
    the same steps by the kernels of :mod:`formation_env.law._constrained` (results equal to
    rounding; the numpy path stays the reference)."""
    tab = model._tables
    b, n_rob = state.pos.shape[:2]
    p = model.params
    pos, heading, t = state.pos, state.heading, state.t
    if p.integrator == "euler":
        dt = p.dt / p.substeps
        first = d0 = vres = None
        for s in range(p.substeps):
            d = diagnosis if s == 0 and diagnosis is not None else _diagnose(model, terms, pos, t, geometry_fn)
            o = _compiled_stage(model, d, pos, heading, lam, vel_override, dt, True, p.substeps == 1)
            if first is None:
                first, d0 = o, d
            vres = o[6] if vres is None else np.maximum(vres, o[6])
            pos, heading, t = o[8], o[9], t + dt
        if p.substeps == 1:
            vel_applied = first[1]
        else:
            vel_applied = (pos - state.pos) / p.dt
            heading = (heading + np.pi) % (2 * np.pi) - np.pi
        hres, iters = o[10], o[11]
    else:
        dt = p.dt
        stages = []
        for frac in (0.0, 0.5, 0.5, 1.0):
            if not stages:
                d = diagnosis if diagnosis is not None else _diagnose(model, terms, pos, t, geometry_fn)
                ps = pos
            else:
                ps = pos + frac * dt * stages[-1][0][1]
                d = _diagnose(model, terms, ps, t + frac * dt, geometry_fn)
            stages.append((_compiled_stage(model, d, ps, heading, lam, vel_override, dt, False, False), d))
        (first, d0), (k2, _), (k3, _), (k4, _) = stages
        vel_avg = (first[1] + 2 * k2[1] + 2 * k3[1] + k4[1]) / 6.0
        sp = d0.span
        fe = d0.fields
        q = fe.grad / p.tau if fe.grad_t is None else fe.grad / p.tau + fe.grad_t
        modes, mu = sp.modes, sp.mu
        if modes is None:
            modes, mu = np.zeros((b, 2 * n_rob, 1)), np.ones((b, 1))
        vel_applied, vres = np.empty((b, n_rob, 2)), np.empty(b)
        _jit.pick(_constrained.reproject_kernel, b)(
            _c(pos), _c(heading), _c(vel_avg), _c(modes), _c(mu), sp.dim, _c(d0.jac), q, first[2],
            model.mass_coord[None], float(p.mu_floor), tab.vk, tab.vi, tab.sr, tab.vkind, tab.vpar,
            tab.groups, tab.num_groups, tab.singletons, _constrained.nchunk(b), tab.wsize, vel_applied, vres,
        )  # fmt: skip
        proj = model.project(pos + dt * vel_applied)
        pos, t = proj.pos, t + dt
        hres, iters = proj.residual, proj.iterations
        heading = (heading + np.pi) % (2 * np.pi) - np.pi
    new = _build(LawState, pos, heading, t, vel_applied)
    sp = d0.span
    # the stage's own arrays, which nothing writes after the step: the deferred multipliers read
    # the same Δ and Λh as if they had been computed in the stage
    info = build_deferred(
        StepInfo, {"multipliers": _hol_multipliers(model, d0.jac, first[0], first[3])}, d0.h, sp.mu, sp.dim,
        first[0], vel_applied, first[2], sp.field_multipliers, first[7], None, first[4], d0.fields.value,
        first[5], vres, hres, iters,
    )  # fmt: skip
    return new, info


def _reproject(model, st: _Stage, vel_avg, pos, heading):
    """RK4's averaged velocity, projected back onto every velocity row at the step's start (in
    the first stage's metric) and saturated again: the velocity the step applies."""
    if model.params.scheme == "local":
        from formation_env.law import local

        return local.reproject(model, st, vel_avg, pos, heading)
    b, n_rob = pos.shape[:2]
    plan = model._plan
    p = model.params
    kw = dict(nonlinear=plan.nonlin, gn_iters=p.gauss_newton_iters, gn_tol=p.gauss_newton_tol)
    rows = st.rows[:, st.diag.jac.shape[1] :]  # the holonomic rows are held by the modes
    vel_flat, _ = _project(model, vel_avg.reshape(b, -1), pos, heading, rows, st.diag, kw)
    vel = vel_flat.reshape(b, n_rob, 2)
    speed = np.hypot(vel[..., 0], vel[..., 1])
    fe = st.diag.fields
    q = fe.grad / p.tau if fe.grad_t is None else fe.grad / p.tau + fe.grad_t
    sat = _keep_descent(plan.saturation(speed, speed_limits(st.omega, model.vehicles), model.groups), vel, q)
    vel = vel * sat[..., None]
    return vel, velocity_residual(st.rows, plan.nonlin, pos, heading, vel)


def _law_step(model, state, lam, vel_override, terms, geometry_fn, diagnosis):
    if _jit.enabled() and model.free_team:
        return _law_step_free(model, state, lam, vel_override, terms, geometry_fn, diagnosis)
    if _compiled_law(model):
        return _law_step_compiled(model, state, lam, vel_override, terms, geometry_fn, diagnosis)
    b, n_rob = state.pos.shape[:2]
    p = model.params
    pos, heading, t = state.pos, state.heading, state.t
    first: _Stage | None = None
    vres = np.zeros(b)
    if p.integrator == "euler":
        dt = p.dt / p.substeps
        for _ in range(p.substeps):
            st = _stage(
                model,
                terms,
                pos,
                heading,
                t,
                lam,
                vel_override,
                geometry_fn,
                dt,
                diagnosis if first is None else None,
            )
            first = first or st
            vres = np.maximum(vres, st.vres)
            pos = pos + dt * st.vel
            heading = heading + dt * st.omega
            t = t + dt
            proj = model.project(pos)
            pos = proj.pos
        vel_applied = st.vel if p.substeps == 1 else (pos - state.pos) / p.dt
    else:
        dt = p.dt

        def stage(k: _Stage | None, frac: float) -> _Stage:
            return _stage(
                model,
                terms,
                pos if k is None else pos + frac * dt * k.vel,
                heading,
                t + frac * dt,
                lam,
                vel_override,
                geometry_fn,
                dt,
                diagnosis if k is None else None,
            )

        k1 = first = stage(None, 0.0)
        k2 = stage(k1, 0.5)
        k3 = stage(k2, 0.5)
        k4 = stage(k3, 1.0)
        vel_avg = (k1.vel + 2 * k2.vel + 2 * k3.vel + k4.vel) / 6.0
        vel_applied, vres = _reproject(model, k1, vel_avg, pos, heading)
        proj = model.project(pos + dt * vel_applied)
        pos, t = proj.pos, t + dt
    heading = (heading + np.pi) % (2 * np.pi) - np.pi
    assert first is not None
    new = LawState(pos, heading, t, vel_applied)
    d = first.diag
    nu_f = d.field_multipliers
    f_force = (
        np.einsum("bkn,bk->bn", d.jac, nu_f).reshape(b, n_rob, 2)
        if nu_f.shape[1]
        else np.zeros((b, n_rob, 2))
    )
    info = StepInfo(
        h=d.h,
        mu=d.mu,
        tangent_dim=d.tangent_dim,
        vel_des=first.vel_des,
        vel=vel_applied,
        omega=first.omega,
        field_multipliers=nu_f,
        field_constraint_force=f_force,
        multipliers=first.multipliers,
        constraint_force=first.force,
        phi=d.fields.value,
        saturation=first.saturation,
        velocity_residual=vres,
        holonomic_residual=proj.residual,
        projection_iterations=proj.iterations,
    )
    return new, info
