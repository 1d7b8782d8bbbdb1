"""The local scheme of the law (``LawParams.scheme = "local"``; DESIGN §4, "Local scheme").

* the group blocks J_GG of every field term equal the diagonal blocks of its dense Hessian (the
  definition), the compiled block kernels equal that numpy reference, and the grid that finds
  robot–robot pairs gives exactly the pairs (and the sums) of every pair;
* the neighbour queries on a grid (close pairs, k nearest) equal brute force, ties included;
* with the groups decoupled (J block-diagonal by group) the local scheme *is* the global one;
* where they are coupled it still descends: gᵀh < 0 and gᵀẊ ≤ 0 under the pure law at every
  step, and every constraint holds to 1e-9 over 10⁵ steps;
* batch rows give what they give alone, the numpy reference equals the kernels.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from formation_env import _jit
from formation_env.errors import ShapeError
from formation_env.law import (
    UNICYCLE,
    CentroidGoal,
    CircleConstraint,
    CirclePath,
    DisplacementFormation,
    DistanceConstraint,
    DistanceFormation,
    EqualSpeedConstraint,
    FieldContext,
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    LineConstraint,
    ObstacleGeometry,
    ObstacleRepulsion,
    PolylinePath,
    RigidConstraint,
    RobotRepulsion,
    StaticTarget,
    TowingConstraint,
    UniformField,
    VehicleSpec,
    diagnose,
    evaluate_fields,
    lambda_blocks,
    law_step,
    stack_holonomic,
)
from formation_env.law import _local_kernels as _lk
from formation_env.law.blocks import GroupLayout
from formation_env.law.fields import evaluate_field_blocks
from formation_env.law.local import LocalSpan, local_plan
from formation_env.law.neighbours import close_pairs, nearest
from formation_env.law.span import Span
from formation_env.law.step import Diagnosis

from .analytic import circle_obstacles

RNG = np.random.default_rng(11)
jit_only = pytest.mark.skipif(not _jit.enabled(), reason="numba kernels switched off")


# ----------------------------------------------------------------------------- block fields

GROUPS = np.array([0, 0, 1, 2, 2, 2, 3, 4, 1])  # groups of 2, 2 (robots 2 and 8), 3, 1, 1
N = GROUPS.size


def _geometry(b: int, n: int, k: int = 3, moving: bool = False) -> ObstacleGeometry:
    ang = RNG.uniform(0, 2 * np.pi, (b, n, k))
    rho = RNG.uniform(0.2, 3.0, (b, n, k))
    rho[..., 1] = np.inf
    mask = RNG.uniform(size=(b, n, k)) < 0.8
    dist = RNG.uniform(0.05, 1.2, (b, n, k))
    dist[~mask] = np.nan
    vel = RNG.normal(size=(b, n, k, 2)) if moving else None
    return ObstacleGeometry(dist, np.stack([np.cos(ang), np.sin(ang)], -1), rho, mask, vel)


def _terms(b: int):
    n = N
    radius = RNG.uniform(0.1, 0.2, n)
    edges = np.array([(i, j) for i in range(n) for j in range(i + 1, n) if RNG.uniform() < 0.5])
    e = len(edges)
    return [
        GoalAttraction(1.3, StaticTarget(RNG.normal(size=(b, 2))), RNG.normal(size=(n, 2))),
        GoalAttraction(
            0.7,
            CirclePath(np.array([0.5, -0.2]), 2.0, 0.3),
            RNG.normal(size=(b, n, 2)),
            weights=RNG.uniform(0, 1, n),
            huber_radius=0.8,
        ),
        CentroidGoal(2.0, PolylinePath(np.array([[0.0, 0], [3, 1], [4, 4]]), 0.5), RNG.uniform(1, 2, n), 1.5),
        ObstacleRepulsion(0.3, 0.8, radius),
        DisplacementFormation(
            n,
            edges,
            RNG.normal(size=(b, e, 2)),
            RNG.uniform(0.5, 2, (b, e)),
            RNG.uniform(0.5, 1.5, b),
            RNG.uniform(-1, 1, b),
        ),
        DistanceFormation(n, edges, RNG.uniform(0.5, 1.5, e), RNG.uniform(0.5, 2, e)),
        RobotRepulsion(radius, 0.05, 0.6),
        RobotRepulsion(radius, 0.05, 0.6, pairs=edges[::2]),
        UniformField(np.array([0.1, -0.3]), np.ones(n)),
    ]


def _close(got, want, rtol=1e-12):
    scale = 1.0 + max(np.abs(want.hess).max(initial=0), np.abs(want.grad).max(initial=0))
    np.testing.assert_allclose(got.value, want.value, rtol=rtol, atol=rtol * scale)
    np.testing.assert_allclose(got.grad, want.grad, rtol=rtol, atol=rtol * scale)
    np.testing.assert_allclose(got.hess, want.hess, rtol=rtol, atol=rtol * scale)
    assert (got.grad_t is None) == (want.grad_t is None)
    if want.grad_t is not None:
        np.testing.assert_allclose(got.grad_t, want.grad_t, rtol=rtol, atol=rtol * scale)


def test_group_layout_places_every_block():
    lay = GroupLayout(GROUPS)
    assert lay.num_groups == 5 and lay.total == 16 + 16 + 36 + 4 + 4
    assert lay.group_robots(1).tolist() == [2, 8] and lay.local[8] == 1
    h = RNG.normal(size=(2, 2 * N, 2 * N))
    mask = GROUPS[np.arange(2 * N) // 2][:, None] == GROUPS[np.arange(2 * N) // 2][None, :]
    np.testing.assert_array_equal(lay.to_dense(lay.from_dense(h)), np.where(mask, h, 0.0))
    for g in range(lay.num_groups):
        c = np.stack([2 * lay.group_robots(g), 2 * lay.group_robots(g) + 1], 1).ravel()
        np.testing.assert_array_equal(lay.group_block(lay.from_dense(h), g), h[:, c][:, :, c])


@pytest.mark.parametrize("b", [1, 70])
@pytest.mark.parametrize("index", range(9))
def test_block_terms_are_the_diagonal_blocks_of_the_dense_hessian(monkeypatch, b, index):
    monkeypatch.setattr(_jit, "_enabled", False)
    lay = GroupLayout(GROUPS)
    term = _terms(b)[index]
    pos = RNG.normal(scale=1.2, size=(b, N, 2))
    ctx = FieldContext(RNG.uniform(0, 20, b), _geometry(b, N, moving=index == 3))
    dense = term.evaluate(pos, ctx)
    want = dataclasses.replace(dense, hess=lay.from_dense(dense.hess))
    _close(term.evaluate_blocks(pos, ctx, lay), want)


@jit_only
@pytest.mark.parametrize("b", [1, 70])
def test_block_kernels_match_the_numpy_reference(monkeypatch, b):
    lay = GroupLayout(GROUPS)
    terms = _terms(b)
    pos = RNG.normal(scale=1.2, size=(b, N, 2))
    ctx = FieldContext(RNG.uniform(0, 20, b), _geometry(b, N, moving=True))
    for k in range(len(terms)):
        got = evaluate_field_blocks(terms[k : k + 1], pos, ctx, lay)
        monkeypatch.setattr(_jit, "_enabled", False)
        want = evaluate_field_blocks(terms[k : k + 1], pos, ctx, lay)
        monkeypatch.setattr(_jit, "_enabled", True)
        _close(got, want)
    got = evaluate_field_blocks(terms, pos, ctx, lay)
    if b > 1:  # the parallel build, row by row as the serial one: bit for bit
        for r in (0, b // 2, b - 1):
            sl = slice(r, r + 1)
            row_ctx = FieldContext(ctx.t[sl], ObstacleGeometry(*(getattr(ctx.obstacles, f)[sl] for f in ("distance", "normal", "rho", "mask", "velocity"))))
            one = evaluate_field_blocks(_terms_row(terms, r), pos[sl], row_ctx, lay)
            np.testing.assert_array_equal(one.hess, got.hess[sl])
            np.testing.assert_array_equal(one.grad, got.grad[sl])


def _terms_row(terms, r):
    """The terms with their per-env parameters cut to row r."""
    out = []
    for t in terms:
        if isinstance(t, GoalAttraction) and isinstance(t.target, StaticTarget):
            t = dataclasses.replace(t, target=StaticTarget(t.target.point[r : r + 1]))
        if isinstance(t, GoalAttraction) and t.offsets.ndim == 3:
            t = dataclasses.replace(t, offsets=t.offsets[r : r + 1])
        if isinstance(t, DisplacementFormation) and np.ndim(t.offsets) == 3:
            t = dataclasses.replace(
                t, offsets=t.offsets[r : r + 1], weights=t.weights[r : r + 1], scale=t.scale[r : r + 1],
                rotation=t.rotation[r : r + 1],
            )  # fmt: skip
        out.append(t)
    return out


def _swarm_positions(n: int, kind: str) -> np.ndarray:
    if kind == "grid":
        c = int(np.ceil(np.sqrt(n)))
        k = np.arange(n)
        return np.stack([(k // c) * 0.3, (k % c) * 0.3], -1) + RNG.uniform(-0.05, 0.05, (n, 2))
    if kind == "clusters":  # far apart: the grid would be too large, the sweep takes over
        centres = RNG.uniform(-1e4, 1e4, (5, 2))
        return centres[RNG.integers(0, 5, n)] + RNG.normal(scale=0.3, size=(n, 2))
    if kind == "column":
        return np.stack([np.zeros(n), 0.25 * np.arange(n)], -1) + RNG.uniform(-0.01, 0.01, (n, 2))
    return RNG.uniform(0, 4, (n, 2))


@jit_only
@pytest.mark.parametrize("kind", ["grid", "clusters", "column", "uniform"])
def test_repulsion_on_the_grid_is_every_pair_bit_for_bit(kind):
    # the grid visits the pairs within reach in lexicographic order, which is the dense kernel's
    # order over the pairs that contribute: the sums are the same to the last bit
    n = 150
    radius = RNG.uniform(0.05, 0.12, n)
    pos = np.stack([_swarm_positions(n, kind) for _ in range(3)])
    term = RobotRepulsion(radius, 0.02, 0.25, min_clearance=0.01)
    lay = GroupLayout(np.arange(n))
    ctx = FieldContext(np.zeros(3))
    grid = evaluate_field_blocks([term], pos, ctx, lay)
    dense = evaluate_fields([term], pos, ctx)
    assert np.count_nonzero(grid.grad) > 0
    np.testing.assert_array_equal(grid.value, dense.value)
    np.testing.assert_array_equal(grid.grad, dense.grad)
    np.testing.assert_array_equal(grid.hess, lay.from_dense(dense.hess))


# ----------------------------------------------------------------------------- neighbours


def _point_sets():
    yield RNG.uniform(0, 10, (300, 2))
    yield np.stack([RNG.uniform(0, 10, 200), np.zeros(200)], -1)  # a line
    yield np.round(RNG.uniform(0, 5, (250, 2)) * 2) / 2  # a lattice: ties and duplicates
    yield np.r_[RNG.uniform(0, 1, (99, 2)), [[1e4, -3e3]]]  # an outlier
    yield _swarm_positions(400, "clusters")
    yield RNG.uniform(0, 1, (2, 2))


@pytest.mark.parametrize("case", range(6))
def test_neighbour_queries_equal_brute_force(monkeypatch, case):
    pts = list(_point_sets())[case]
    n = len(pts)
    radius = RNG.uniform(0, 0.3, n)
    for reach in (0.0, 0.4):
        got = close_pairs(pts, radius, reach)
        monkeypatch.setattr(_jit, "_enabled", False)
        want = close_pairs(pts, radius, reach)
        monkeypatch.setattr(_jit, "_enabled", _jit._nb is not None)
        np.testing.assert_array_equal(got, want)
        e = pts[want[:, 1]] - pts[want[:, 0]]
        assert np.all(np.hypot(e[:, 0], e[:, 1]) < reach + radius[want[:, 0]] + radius[want[:, 1]])
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    for k in sorted({1, min(4, n - 1), n - 1}):
        got = nearest(pts[None], k)[0]
        np.testing.assert_array_equal(got, np.argsort(d, axis=1, kind="stable")[:, :k])


def test_neighbour_queries_refuse_bad_input():
    with pytest.raises(ShapeError, match="nearest: k must lie in"):
        nearest(np.zeros((1, 3, 2)), 3)
    with pytest.raises(ShapeError, match="close_pairs: expected points of shape"):
        close_pairs(np.zeros((3, 3)))
    with pytest.raises(ShapeError, match="must be finite"):
        close_pairs(np.full((3, 2), np.nan))


# ----------------------------------------------------------------------------- free robots' span


@jit_only
def test_free_robot_span_in_closed_form_matches_eigh(monkeypatch):
    b, n = 6, 40
    lay = GroupLayout(np.arange(n))
    blocks = RNG.normal(size=(b, n, 2, 2))
    blocks = blocks + blocks.transpose(0, 1, 3, 2)
    blocks[:, 0] = 2.5 * np.eye(2)  # isotropic
    blocks[:, 1] = np.diag([3.0, -1.0])  # axis-aligned, larger first
    blocks[:, 2] = np.diag([1e-4, 0.0])  # below the floor
    flat = np.zeros((b, lay.total))
    lay.add_robot_blocks(flat, blocks)
    mass = RNG.uniform(0.5, 3, n)
    grad = RNG.normal(size=(b, 2 * n))
    gt = RNG.normal(size=(b, 2 * n))
    robots = np.arange(n)
    for grad_t in (None, gt):
        h = np.zeros((b, 2 * n))
        mu = np.empty((b, n, 2))
        modes = np.empty((b, n, 2, 2))
        _lk.span_free_kernel[0](
            grad, flat, robots, lay.robot_entries[:, 0, 0].copy(), mass, 0.05, 0.7,
            grad if grad_t is None else grad_t, grad_t is not None, True, h, mu, modes,
        )  # fmt: skip
        c = blocks / mass[None, :, None, None]
        lam, w = np.linalg.eigh(c)
        np.testing.assert_allclose(mu, lam, rtol=1e-12, atol=1e-12)
        q = (grad / 0.7 + (0.0 if grad_t is None else grad_t)).reshape(b, n, 2)
        coef = np.einsum("bnij,bni->bnj", w, q) / np.maximum(np.abs(lam), 0.05)
        want = -np.einsum("bnij,bnj->bni", w, coef) / mass[None, :, None]
        np.testing.assert_allclose(h.reshape(b, n, 2), want, rtol=1e-11, atol=1e-11)
        # M-orthonormal modes of the pencil (J_ii, m_i I)
        utmu = np.einsum("bnki,bnkj->bnij", modes, modes) * mass[None, :, None, None]
        np.testing.assert_allclose(utmu, np.broadcast_to(np.eye(2), utmu.shape), atol=1e-12)
        np.testing.assert_allclose(
            np.einsum("bnij,bnjk->bnik", blocks, modes), mass[None, :, None, None] * modes * mu[:, :, None, :],
            atol=1e-10,
        )  # fmt: skip


# ----------------------------------------------------------------------------- teams


def _team(
    coupled: bool, *, scheme: str, integrator: str = "euler", substeps: int = 1, vehicles: bool = True,
    b: int = 2, moving: bool = True, nonlinear: bool = True,
):
    """16 robots in groups of every kind: two identical towing pairs (one template of two groups),
    a robot on a circle, a rigid triangle, a robot on a line, a bar, an equal-speed pair (no
    holonomic row), a unicycle, free robots. ``coupled``: fields join the groups (formation edges
    and repulsion across them, a centroid goal), so J is not block-diagonal."""
    n = 16
    base = np.array([
        [0, 0], [0.8, 0], [3, 1], [5, 0], [5.6, 0.2], [5.2, 0.7], [8, -1], [9, 1], [9.9, 1.1],
        [11, 0], [11.6, 0.4], [13, -1], [0, 3], [0.8, 3], [-2, 1], [-3, -1],
    ], dtype=float)  # fmt: skip
    hol = (
        DistanceConstraint(0, 1, 0.8),
        CircleConstraint(2, np.array([3.0, 0.0]), 1.0),
        RigidConstraint.from_positions(base[[3, 4, 5]], [(0, 1), (1, 2), (0, 2)]),
        LineConstraint(6, np.array([8.0, -1.0]), np.array([1.0, 0.3])),
        DistanceConstraint(7, 8, float(np.linalg.norm(base[8] - base[7]))),
        DistanceConstraint(12, 13, 0.8),
    )
    hol = (hol[0], hol[1], dataclasses.replace(hol[2], pairs=hol[2].pairs + 3), *hol[3:])
    vel = (TowingConstraint(1, 0), TowingConstraint(13, 12))
    if nonlinear:
        vel += (EqualSpeedConstraint(9, 10),)
    kind = np.zeros(n, dtype=np.int64)
    if vehicles:
        kind[11] = UNICYCLE
    veh = VehicleSpec(kind, np.full(n, 1.5), np.full(n, 2.0), np.full(n, 1.0), np.full(n, 0.2), np.full(n, 0.6), np.full(n, 0.3))
    mass = np.where(np.arange(n) % 3 == 0, 2.0, 1.0)
    mass[12:14] = mass[0:2]  # the two towing pairs alike
    mass[15] = mass[14]  # and the two free holonomic robots
    slots = base - base.mean(0)
    target = CirclePath(np.array([6.0, 0.0]), 4.0, 0.2) if moving else StaticTarget(np.array([9.0, 4.0]))
    goal = GoalAttraction(1.0, target, slots, huber_radius=1.5)
    within = np.array([[0, 1], [3, 4], [4, 5], [3, 5], [7, 8], [9, 10], [12, 13]])
    radius = np.full(n, 0.15)
    terms = [goal, ObstacleRepulsion(0.3, 0.9, radius)]
    if coupled:
        across = np.array([[1, 2], [2, 3], [5, 6], [6, 7], [8, 9], [10, 11], [11, 14], [14, 15], [15, 0]])
        edges = np.r_[within, across]
        terms += [
            DisplacementFormation(n, edges, slots[edges[:, 1]] - slots[edges[:, 0]], 0.4),
            RobotRepulsion(radius, 0.05, 0.5),
            CentroidGoal(0.3, StaticTarget(np.array([6.0, 1.0])), mass),
        ]
    else:
        terms += [
            DisplacementFormation(n, within, slots[within[:, 1]] - slots[within[:, 0]], 0.4),
            RobotRepulsion(radius, 0.05, 0.5, pairs=np.array([[3, 5], [3, 4]])),  # rigid: never pressed
        ]
    params = LawParams(dt=0.05, tau=0.5, mu_floor=0.05, integrator=integrator, substeps=substeps, scheme=scheme)
    model = FormationModel(mass, tuple(terms), hol, vel, veh, params)
    geo = circle_obstacles(np.array([[4.0, 2.5], [10.0, -1.5]]), np.array([0.4, 0.5]))
    pos = base[None] + RNG.normal(scale=0.03, size=(b, n, 2))
    pos = model.feasible_start(pos)
    heading = RNG.uniform(-np.pi, np.pi, (b, n))
    return model, geo, LawState.at_rest(pos, heading)


def test_plan_stacks_groups_alike():
    model, _, _ = _team(True, scheme="local")
    plan = local_plan(model)
    assert plan.layout.num_groups == 10
    towing = [tp for tp in plan.templates if tp.size == 2 and 0 in tp.robots]
    assert len(towing) == 1 and towing[0].robots.tolist() == [[0, 1], [12, 13]]  # one template, two groups
    # robots of one: 2 is on a circle (not free), 11 a unicycle, 14 and 15 holonomic (alike)
    free = [tp for tp in plan.templates if tp.free]
    assert sorted(tp.robots[:, 0].tolist() for tp in free) == [[11], [14, 15]]


def _assert_steps_equal(a, b, tol, vel_tol=None):
    (sa, ia), (sb, ib) = a, b
    np.testing.assert_allclose(sa.pos, sb.pos, rtol=0, atol=tol)
    np.testing.assert_allclose(sa.heading, sb.heading, rtol=0, atol=tol)
    np.testing.assert_allclose(ia.vel, ib.vel, rtol=0, atol=tol if vel_tol is None else vel_tol)
    np.testing.assert_allclose(ia.h, ib.h, rtol=0, atol=tol)
    np.testing.assert_allclose(ia.vel_des, ib.vel_des, rtol=0, atol=tol)
    np.testing.assert_allclose(ia.omega, ib.omega, rtol=0, atol=tol)
    np.testing.assert_allclose(ia.mu, ib.mu, rtol=1e-9, atol=tol)
    np.testing.assert_array_equal(ia.tangent_dim, ib.tangent_dim)
    np.testing.assert_allclose(ia.field_multipliers, ib.field_multipliers, rtol=1e-9, atol=tol)
    np.testing.assert_allclose(ia.field_constraint_force, ib.field_constraint_force, rtol=1e-9, atol=tol)
    np.testing.assert_allclose(ia.multipliers, ib.multipliers, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(ia.constraint_force, ib.constraint_force, rtol=0, atol=tol)
    np.testing.assert_allclose(ia.saturation, ib.saturation, rtol=0, atol=tol)
    np.testing.assert_allclose(ia.phi, ib.phi, rtol=1e-12)
    assert ia.holonomic_residual.max() <= 1e-9 and ib.holonomic_residual.max() <= 1e-9
    assert ia.velocity_residual.max() <= 1e-9 and ib.velocity_residual.max() <= 1e-9


@pytest.mark.parametrize(
    ("integrator", "substeps", "vehicles"),
    [("euler", 1, True), ("euler", 3, True), ("rk4", 1, False)],
    ids=["euler", "substeps", "rk4"],
)
@pytest.mark.parametrize("with_lam", [False, True], ids=["pure", "lambda"])
def test_local_equals_global_when_the_groups_are_decoupled(integrator, substeps, vehicles, with_lam):
    glob, geo, state = _team(False, scheme="global", integrator=integrator, substeps=substeps, vehicles=vehicles)
    loc = dataclasses.replace(glob, params=dataclasses.replace(glob.params, scheme="local"))
    lam = lambda_blocks(RNG.uniform(0.5, 1.5, (2, 16)), RNG.uniform(-0.6, 0.6, (2, 16))) if with_lam else None
    dg = diagnose(glob, state, geometry_fn=geo)
    dl = diagnose(loc, state, geometry_fn=geo)
    assert isinstance(dl.span, LocalSpan) and dl.fields.hess.ndim == 2
    # J block-diagonal: the global Hessian has nothing outside the group blocks
    lay = local_plan(loc).layout
    np.testing.assert_allclose(lay.to_dense(lay.from_dense(dg.fields.hess)), dg.fields.hess, atol=0)
    np.testing.assert_allclose(dl.fields.hess, lay.from_dense(dg.fields.hess), rtol=1e-12, atol=1e-12)
    for _ in range(20):  # along a short rollout, each step from the same state in both schemes
        a = law_step(glob, state, lam=lam, geometry_fn=geo)
        b = law_step(loc, state, lam=lam, geometry_fn=geo)
        # the same numbers up to rounding, amplified by the condition number of the pencil (a robot
        # that λ presses against an obstacle makes J stiff: |μ| up to 1e8 against the floor 0.05)
        # and by where the Newton projection stops (each group at 1e-10 alone); with substeps the
        # applied velocity is the positions' difference over dt
        mu = np.abs(a[1].mu[np.isfinite(a[1].mu)])
        kappa = mu.max() / glob.params.mu_floor
        assert kappa < 1e7  # the rollout stays where rounding is not amplified beyond that
        tol = 1e-9 + 1e-15 * kappa * (1.0 + np.abs(a[1].h).max())
        _assert_steps_equal(a, b, tol, tol / glob.params.dt)
        state = a[0]


def test_local_direction_descends_and_the_pure_law_never_climbs():
    # a static φ (a moving goal's feed-forward may climb it, in either scheme)
    model, geo, state = _team(True, scheme="local", b=3, moving=False)
    lay = local_plan(model).layout
    start = state
    phi0 = diagnose(model, state, geometry_fn=geo).fields.value
    for step in range(300):
        d = diagnose(model, state, geometry_fn=geo)
        g = d.fields.grad
        new, info = law_step(model, state, geometry_fn=geo, diagnosis=d)
        h = info.h.reshape(3, -1)
        v = info.vel.reshape(3, -1)
        gh = np.einsum("bn,bn->b", g, h)
        gv = np.einsum("bn,bn->b", g, v)
        away = np.linalg.norm(h, axis=1) > 1e-9
        assert np.all(gh[away] < 0.0), (step, gh)
        # h is a descent direction group by group, hence for the team (gᵀh = Σ_G g_Gᵀh_G)
        for gr in range(lay.num_groups):
            c = np.stack([2 * lay.group_robots(gr), 2 * lay.group_robots(gr) + 1], 1).ravel()
            assert np.all(np.einsum("bn,bn->b", g[:, c], h[:, c]) <= 1e-12 * (1 + np.abs(gh)))
        assert np.all(gv <= 1e-10 * (1.0 + np.linalg.norm(g, axis=1) * np.linalg.norm(v, axis=1))), (step, gv)
        assert info.holonomic_residual.max() <= 1e-9 and info.velocity_residual.max() <= 1e-9
        state = new
    assert np.all(diagnose(model, state, geometry_fn=geo).fields.value < 0.5 * phi0)
    assert np.abs(state.pos - start.pos).max() > 1.0


@pytest.mark.slow
def test_local_scheme_keeps_every_constraint_over_1e5_steps():
    # 20 independent rollouts of 5,000 steps each (10⁵ steps), random λ at every step: the
    # constrained groups of a coupled team of 16 keep every holonomic and velocity row to 1e-9.
    # (Without the equal-speed pair: its nonlinear row is solved to about 1e-9 relative to the
    # desired speeds, which random λ makes up to ~60 m/s, so its residual reaches a few 1e-9;
    # docs/law.md, "Local scheme".)
    b, steps = 20, 5_000
    model, geo, state = _team(True, scheme="local", b=b, nonlinear=False)
    rng = np.random.default_rng(5)
    worst_c = worst_v = moved = 0.0
    for _ in range(steps):
        lam = lambda_blocks(rng.uniform(0.0, 2.0, (b, 16)), rng.uniform(-1.4, 1.4, (b, 16)))
        new, info = law_step(model, state, lam=lam, geometry_fn=geo)
        worst_c = max(worst_c, float(info.holonomic_residual.max()))
        worst_v = max(worst_v, float(info.velocity_residual.max()))
        moved += float(np.abs(new.pos - state.pos).sum())
        state = new
    c, _ = stack_holonomic(model.holonomic, state.pos)
    assert worst_c <= 1e-9 and np.max(np.abs(c)) <= 1e-9
    assert worst_v <= 1e-9
    assert moved > 1000.0 and np.all(np.isfinite(state.pos))


def test_batch_rows_give_what_they_give_alone():
    model, geo, state = _team(True, scheme="local", b=3)
    lam = lambda_blocks(RNG.uniform(0.3, 1.8, (3, 16)), RNG.uniform(-1.2, 1.2, (3, 16)))
    new, info = law_step(model, state, lam=lam, geometry_fn=geo)
    for r in range(3):
        sl = slice(r, r + 1)
        one, oi = law_step(model, LawState(state.pos[sl], state.heading[sl], state.t[sl], state.vel[sl]), lam=lam[sl], geometry_fn=geo)
        np.testing.assert_array_equal(one.pos, new.pos[sl])
        np.testing.assert_array_equal(oi.h, info.h[sl])
        np.testing.assert_array_equal(oi.mu, info.mu[sl])
        np.testing.assert_array_equal(oi.multipliers, info.multipliers[sl])


def test_a_diagnosis_rebuilt_without_its_parts_gives_the_same_step():
    # the env merges diagnoses of reset rows into a plain Span: the step recomputes the groups'
    model, geo, state = _team(True, scheme="local")
    d = diagnose(model, state, geometry_fn=geo)
    s = d.span
    plain = Diagnosis(d.fields, d.geometry, d.jac, Span(s.h, s.mu, s.modes, s.dim, s.field_multipliers))
    a = law_step(model, state, geometry_fn=geo, diagnosis=d)
    b = law_step(model, state, geometry_fn=geo, diagnosis=plain)
    np.testing.assert_array_equal(a[0].pos, b[0].pos)
    np.testing.assert_array_equal(a[1].multipliers, b[1].multipliers)


@jit_only
def test_local_step_kernels_match_the_numpy_reference(monkeypatch):
    model, geo, state = _team(True, scheme="local", b=3)
    lam = lambda_blocks(RNG.uniform(0.3, 1.8, (3, 16)), RNG.uniform(-1.2, 1.2, (3, 16)))
    got = law_step(model, state, lam=lam, geometry_fn=geo)
    monkeypatch.setattr(_jit, "_enabled", False)
    want = law_step(model, state, lam=lam, geometry_fn=geo)
    _assert_steps_equal(got, want, 1e-10)


def test_scheme_is_validated():
    with pytest.raises(ShapeError, match=r"LawParams\.scheme: expected 'global' or 'local', got 'block'"):
        LawParams(scheme="block")


def test_the_team_saturation_safeguard_is_the_global_one():
    # robot 0 descends fast and is slowed hardest by its speed limit; robot 1, stiffly attracted
    # and turned by λ almost half a turn, climbs at a speed under its limit: per-group factors
    # would make the team climb (qᵀẊ: −1600 + 47.5 before, −20 + 47.5 after), so both schemes give
    # every robot the smallest factor (robot 2 on a circle: not a free team)
    mass = np.ones(3)
    goal = GoalAttraction(1.0, StaticTarget(np.array([0.0, 0.0])), np.zeros((3, 2)), weights=np.array([1.0, 200.0, 1.0]))
    veh = VehicleSpec.uniform(3, v_max=0.5)
    cons = (CircleConstraint(2, np.array([50.0, 0.0]), 1.0),)
    pos = np.array([[[20.0, 0.0], [0.0, 0.25], [51.0, 0.0]]])
    lam = lambda_blocks(np.ones((1, 3)), np.array([[0.0, 0.9 * np.pi, 0.0]]))
    out = {}
    for scheme in ("global", "local"):
        model = FormationModel(mass, (goal,), cons, (), veh, LawParams(tau=0.5, scheme=scheme))
        out[scheme] = law_step(model, LawState.at_rest(pos), lam=lam)
    sat = out["local"][1].saturation[0]
    assert np.allclose(sat, sat.min()) and sat.min() < 0.1  # the safeguard acted
    _assert_steps_equal(out["global"], out["local"], 1e-12)
    q = goal.weights[:, None] * pos[0] / 0.5
    assert float(np.sum(q * out["local"][1].vel[0])) <= 0.0
