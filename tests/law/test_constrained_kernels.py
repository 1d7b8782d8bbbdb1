"""The compiled constrained law (``formation_env.law._constrained``) against the numpy reference.

The numpy functions are the definition (``span._span_modes``, ``projection.project_velocity`` and
``project_positions``, ``step._stage``); the kernels must give the same quantities to ~1e-10 on
random inputs, at singular configurations (where rows of Δ become dependent and the tangent
space grows), on rollouts of every constrained scenario and of synthetic teams (cars, differential
drives, substeps, RK4); their serial and parallel builds must agree bit for bit, and a batch row
must equal that row alone bit for bit. Modes are compared through what is basis-independent: the
spectrum, h, and the M-orthogonal projector U Uᵀ M onto the span of the modes of each eigenvalue
cluster (the whole tangent space here).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import formation_env
from formation_env import _jit
from formation_env.envs.core import FormationCore
from formation_env.law import (
    CAR,
    DIFF_DRIVE,
    UNICYCLE,
    CircleConstraint,
    CollinearConstraint,
    DistanceConstraint,
    EqualSpeedConstraint,
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    LineConstraint,
    PinConstraint,
    PursuitConstraint,
    RelativePositionConstraint,
    RigidConstraint,
    StaticTarget,
    TowingConstraint,
    VehicleSpec,
    _constrained,
    diagnose,
    lambda_blocks,
    law_step,
)
from formation_env.law.span import _span_modes

pytestmark = pytest.mark.skipif(not _jit.enabled(), reason="numba kernels switched off")

SCENARIOS = ["paper_circle", "unicycle_line", "towing_chain", "rigid_transport"]


@pytest.fixture
def compiled(monkeypatch):
    """The constrained kernels on for the test (restored after)."""
    monkeypatch.setattr(_constrained, "_enabled", True)


def _reference(monkeypatch, fn):
    """``fn()`` with the constrained kernels off (the numpy reference), then on again."""
    monkeypatch.setattr(_constrained, "_enabled", False)
    try:
        return fn()
    finally:
        monkeypatch.setattr(_constrained, "_enabled", True)


def _random_holonomic(rng, which):
    """Every holonomic kind the kernels know, on random teams, holding at ``base``."""
    if which == 0:  # 5 robots: circle, bar, rigid triangle, relative position, line (8 rows)
        base = rng.normal(scale=1.5, size=(5, 2))
        c = np.array([0.3, -0.2])
        tri = np.array([[1, 2], [2, 3], [1, 3]])
        cons = (
            CircleConstraint(0, c, float(np.linalg.norm(base[0] - c))),
            DistanceConstraint(0, 1, float(np.linalg.norm(base[1] - base[0]))),
            RigidConstraint(tri, np.linalg.norm(base[tri[:, 1]] - base[tri[:, 0]], axis=1)),
            RelativePositionConstraint(3, 4, base[4] - base[3]),
            LineConstraint(4, base[4], np.array([0.6, 0.8])),
        )
        return base, cons
    # 4 robots: a straight bar line with a collinear row, a pin and a bar to it (6 rows)
    ang = rng.uniform(0, np.pi)
    u = np.array([np.cos(ang), np.sin(ang)])
    base = np.stack([0.0 * u, 1.0 * u, 2.5 * u, 2.5 * u + rng.normal(size=2)]) + rng.normal(size=2)
    cons = (
        DistanceConstraint(0, 1, 1.0),
        DistanceConstraint(1, 2, 1.5),
        CollinearConstraint(0, 1, 2),
        PinConstraint(3, base[3]),
        DistanceConstraint(2, 3, float(np.linalg.norm(base[3] - base[2]))),
    )
    return base, cons


def _span_pair(monkeypatch, model, pos, grad, hess, grad_t=None):
    """(compiled, reference) Span of a model with holonomic constraints at ``pos``."""
    from formation_env.law.constraints import _holonomic_stack
    from formation_env.law.step import _diagnose_compiled

    b = pos.shape[0]
    p = model.params
    fe = formation_env.law.FieldEval(np.zeros(b), grad, hess, grad_t)
    got = _diagnose_compiled(model, fe, None, pos)
    stack = _holonomic_stack(model.holonomic)
    want = _span_modes(
        grad, hess, model._mass_coord_rows(b), stack.jacobian(pos),
        lambda w: stack.weighted_hessian(pos, w), p.mu_floor, p.tau, grad_t, p.rank_tol,
    )  # fmt: skip
    return got, want, stack.jacobian(pos)


def _projector(modes, mc, dim):
    """U Uᵀ M of each row's first ``dim`` modes (B, n, n): the M-orthogonal tangent projector."""
    out = []
    for r in range(modes.shape[0]):
        u = modes[r, :, : dim[r]]
        out.append(u @ u.T * mc[None, :])
    return np.stack(out)


def _assert_span_close(got, want, jac, mc, tol=1e-10):
    sg, sw = got.span, want
    assert np.array_equal(sg.dim, sw.dim)
    assert sg.mu.shape == sw.mu.shape and sg.modes.shape == sw.modes.shape
    np.testing.assert_array_equal(np.isnan(sg.mu), np.isnan(sw.mu))
    scale = 1.0 + np.nanmax(np.abs(sw.mu), initial=0.0)
    np.testing.assert_allclose(np.nan_to_num(sg.mu), np.nan_to_num(sw.mu), rtol=0, atol=tol * scale)
    hs = 1.0 + np.abs(sw.h).max()
    np.testing.assert_allclose(sg.h, sw.h, rtol=0, atol=tol * hs)
    ns = 1.0 + np.abs(sw.field_multipliers).max()
    np.testing.assert_allclose(sg.field_multipliers, sw.field_multipliers, rtol=0, atol=tol * ns)
    np.testing.assert_allclose(got.jac, jac, rtol=0, atol=1e-14)
    np.testing.assert_allclose(
        _projector(sg.modes, mc, sg.dim), _projector(sw.modes, mc, sw.dim), rtol=0, atol=tol
    )
    # the padding is the reference's: zero modes, NaN spectrum beyond each row's dim
    for r, d in enumerate(sg.dim):
        assert np.all(sg.modes[r, :, d:] == 0) and np.all(np.isnan(sg.mu[r, d:]))


def test_tables_cover_the_shipped_scenarios_and_refuse_nonlinear_rows():
    for name in SCENARIOS:
        assert FormationCore(formation_env.load_config(name), 1).model._tables is not None, name
    model = FormationModel(np.ones(2), (), (), (EqualSpeedConstraint(0, 1),))
    assert model._tables is None  # quadratic rows keep the numpy path


def test_only_generically_redundant_rows_skip_the_full_rank_qr():
    """``Tables.qr_first`` is off exactly where the holonomic rows are dependent everywhere:
    rigid_transport's six distances of four robots; a rigid triangle, a bar chain or circles keep
    the QR attempt (they are singular only at special configurations)."""
    flags = {n: FormationCore(formation_env.load_config(n), 1).model._tables.qr_first for n in SCENARIOS}
    assert flags == {n: n != "rigid_transport" for n in SCENARIOS}
    rng = np.random.default_rng(3)
    for which in (0, 1):
        _, cons = _random_holonomic(rng, which)
        n_rob = 5 if which == 0 else 4
        assert FormationModel(np.ones(n_rob), (), cons, ())._tables.qr_first


def test_skipping_the_qr_attempt_changes_no_bit(monkeypatch, compiled):
    """On redundant rows the QR attempt always fails and writes nothing, so skipping it leaves
    every result of a rigid_transport rollout (span, stage, projection) bit for bit the same."""
    cfg = formation_env.load_config("rigid_transport")

    def rollout():
        venv = formation_env.make_vec_env(cfg, 8, seed=4)
        venv.reset()
        rng = np.random.default_rng(2)
        out = []
        for _ in range(40):
            a = rng.uniform(-1, 1, (venv.num_envs,) + venv.action_space.shape).astype(np.float32)
            obs, rew, _, _ = venv.step(a)
            out += [obs.copy(), rew.copy(), venv.core_state.law.pos.copy()]
        return out

    skipped = rollout()
    assert not formation_env.make_vec_env(cfg, 1).core.model._tables.qr_first
    monkeypatch.setattr(_constrained, "_redundant", lambda model: False)
    tried = rollout()
    assert formation_env.make_vec_env(cfg, 1).core.model._tables.qr_first
    for x, y in zip(skipped, tried, strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("seed", range(6))
def test_span_matches_numpy_on_random_inputs(monkeypatch, seed):
    rng = np.random.default_rng(seed)
    base, cons = _random_holonomic(rng, seed % 2)
    nr = base.shape[0]
    mass = rng.uniform(0.5, 2.0, nr)
    model = FormationModel(mass, (), cons, params=LawParams(mu_floor=0.05, tau=0.7))
    b, n = 7, 2 * nr
    pos = model.feasible_start(base[None] + 0.05 * rng.normal(size=(b, nr, 2)))
    a = rng.normal(size=(b, n, n))
    hess = a + a.transpose(0, 2, 1)  # indefinite
    grad = rng.normal(size=(b, n))
    for grad_t in (None, rng.normal(size=(b, n))):
        got, want, jac = _span_pair(monkeypatch, model, pos, grad, hess, grad_t)
        _assert_span_close(got, want, jac, model.mass_coord)


def _two_circles_and_a_bar():
    cons = (
        CircleConstraint(0, np.zeros(2), 1.0),
        CircleConstraint(1, np.zeros(2), 0.5),
        DistanceConstraint(0, 1, 0.5),
    )
    return FormationModel(np.array([1.0, 2.0]), (), cons, params=LawParams(mu_floor=1e-3))


@pytest.mark.parametrize(
    "case",
    [
        "rows along one ray",  # two circles and a bar, all rows along x: rank 2 of 3
        "collinear bars",  # a straight chain of bars: infinitesimally flexible (rank drop none, but 1 soft mode)
        "redundant rigid set",  # 4 robots, all 6 distances: rank 5
        "pinned and barred",  # a pin and a bar through it plus a line: tangent of dim 1
        "fully constrained",  # pins on every robot: dim 0
    ],
)
def test_span_at_singular_configurations(monkeypatch, case):
    """The tangent basis, its dimension and ν where rows of Δ are dependent (rank decisions by
    singular values, per row), and one such row batched with regular ones."""
    rng = np.random.default_rng(3)
    if case == "rows along one ray":
        model = _two_circles_and_a_bar()
        pos = np.array([[[1.0, 0.0], [0.5, 0.0]], [[np.cos(0.6), np.sin(0.6)], [0.5 * np.cos(-0.4), 0.5 * np.sin(-0.4)]]])
        dims = [2, 1]
    elif case == "collinear bars":
        pts = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
        cons = (DistanceConstraint(0, 1, 1.0), DistanceConstraint(1, 2, 1.0), DistanceConstraint(0, 2, 2.0))
        model = FormationModel(np.array([1.0, 1.5, 0.7]), (), cons)
        pos = pts[None]
        dims = [4]  # three collinear bars have rank 2: the middle robot's sideways motion stays
    elif case == "redundant rigid set":
        pts = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
        model = FormationModel(np.ones(4), (), (RigidConstraint.from_positions(pts),))
        pos = pts[None] + np.array([[0.3, -0.1]])
        dims = [3]
    elif case == "pinned and barred":
        cons = (PinConstraint(0, np.zeros(2)), DistanceConstraint(0, 1, 1.0), LineConstraint(1, np.array([1.0, 0.0]), np.array([0.0, 1.0])))
        model = FormationModel(np.array([1.0, 3.0]), (), cons)
        pos = np.array([[[0.0, 0.0], [1.0, 0.0]]])
        dims = [1]  # the bar's row and the line's row are parallel at this point: rank 3
    else:
        cons = (PinConstraint(0, np.zeros(2)), PinConstraint(1, np.ones(2)))
        model = FormationModel(np.ones(2), (), cons)
        pos = np.array([[[0.0, 0.0], [1.0, 1.0]]])
        dims = [0]
    b, n = pos.shape[0], pos.shape[1] * 2
    a = rng.normal(size=(b, n, n))
    hess = a @ a.transpose(0, 2, 1)
    grad = rng.normal(size=(b, n))
    got, want, jac = _span_pair(monkeypatch, model, pos, grad, hess)
    assert got.span.dim.tolist() == dims
    _assert_span_close(got, want, jac, model.mass_coord)
    # the tangent basis spans null(Δ) exactly: Δ U = 0 and U is M-orthonormal
    for r in range(b):
        u = got.span.modes[r, :, : dims[r]]
        np.testing.assert_allclose(jac[r] @ u, 0.0, atol=1e-12)
        np.testing.assert_allclose(u.T @ (model.mass_coord[:, None] * u), np.eye(dims[r]), atol=1e-12)


def test_position_projection_matches_numpy(monkeypatch, compiled):
    rng = np.random.default_rng(4)
    for which in (0, 1):
        base, cons = _random_holonomic(rng, which)
        nr = base.shape[0]
        model = FormationModel(rng.uniform(0.5, 2.0, nr), (), cons)
        pos = base[None] + 0.05 * rng.normal(size=(9, nr, 2))
        _compare_projection(monkeypatch, model, pos)


def _compare_projection(monkeypatch, model, pos):
    got = model.project(pos)
    want = _reference(monkeypatch, lambda: model.project(pos))
    np.testing.assert_allclose(got.pos, want.pos, rtol=0, atol=1e-10)
    assert np.all(got.residual < 1e-10) and np.all(want.residual < 1e-10)
    assert np.abs(got.iterations - want.iterations).max() <= 1


def _synthetic_models():
    n = 4
    goal = GoalAttraction(1.0, StaticTarget(np.array([3.0, 1.0])), np.zeros((n, 2)))
    ang = np.linspace(0, 2, n)
    base = 1.5 * np.stack([np.cos(ang), np.sin(ang)], -1)
    mass = np.array([1.0, 2.0, 1.5, 1.0])
    d01 = float(np.linalg.norm(base[1] - base[0]))
    yield "towing and pursuit", FormationModel(
        mass, (goal,), (DistanceConstraint(0, 1, d01), CircleConstraint(2, np.zeros(2), 1.5)),
        (TowingConstraint(1, 0), PursuitConstraint(3, 2)), VehicleSpec.uniform(n, v_max=1.0),
    ), base  # fmt: skip
    yield "mixed vehicles, substeps", FormationModel(
        mass, (goal,), (CircleConstraint(0, np.zeros(2), 1.5), CollinearConstraint(1, 2, 3)), (),
        VehicleSpec(np.array([UNICYCLE, DIFF_DRIVE, CAR, 0]), 1.0, 2.0, 1.2, 0.3, 0.5, 0.4),
        LawParams(dt=0.05, substeps=2),
    ), base  # fmt: skip
    yield "cars in a soft team", FormationModel(
        mass, (goal,), (), (), VehicleSpec.uniform(n, CAR, v_max=1.0, steer_max=0.5, wheelbase=0.4),
    ), base  # fmt: skip
    yield "rk4", FormationModel(
        mass, (goal,), (CircleConstraint(0, np.zeros(2), 1.5), CircleConstraint(1, np.zeros(2), 1.5)),
        (TowingConstraint(3, 2),), VehicleSpec.uniform(n, v_max=0.7), LawParams(dt=0.05, integrator="rk4"),
    ), base  # fmt: skip


def _rollout_pair(monkeypatch, model, state, steps, fields=None, geo=None, seed=0):
    """Step the reference, and from each of its states the kernels; yield (kernel, reference)."""
    rng = np.random.default_rng(seed)
    b, n = state.pos.shape[:2]
    for k in range(steps):
        kw = {}
        if k % 3 == 1:
            kw["lam"] = lambda_blocks(rng.uniform(0.0, 2.0, (b, n)), rng.uniform(-1.4, 1.4, (b, n)))
        elif k % 3 == 2:
            kw["vel_override"] = rng.uniform(-1.0, 1.0, (b, n, 2))
        got = law_step(model, state, fields=fields, geometry_fn=geo, **kw)
        want = _reference(monkeypatch, lambda kw=kw, s=state: law_step(model, s, fields=fields, geometry_fn=geo, **kw))
        yield got, want
        state = want[0]


def _assert_step_close(got, want, what, tol=1e-10):
    (sg, ig), (sw, iw) = got, want
    for f in dataclasses.fields(sw):
        x, y = getattr(sg, f.name), getattr(sw, f.name)
        np.testing.assert_allclose(x, y, rtol=0, atol=tol * (1 + np.abs(y).max()), err_msg=f"{what}: state.{f.name}")
    for f in dataclasses.fields(iw):
        x, y = getattr(ig, f.name), getattr(iw, f.name)
        assert x.shape == y.shape, f"{what}: info.{f.name} shape {x.shape} vs {y.shape}"
        if f.name in ("velocity_residual", "holonomic_residual"):  # both at round-off: compare bounds
            assert np.all(x <= 1e-9) and np.all(y <= 1e-9), f"{what}: {f.name} {x} {y}"
            continue
        if f.name == "projection_iterations":
            assert np.abs(x - y).max(initial=0) <= 1, what
            continue
        scale = 1 + np.nanmax(np.abs(y), initial=0)
        # multipliers of ill-conditioned rows (rigid vehicles nearly at a common centre) are large:
        # relative to their scale
        np.testing.assert_allclose(
            np.nan_to_num(x), np.nan_to_num(y), rtol=0, atol=tol * scale * (100 if "multipliers" in f.name else 1),
            err_msg=f"{what}: info.{f.name}",
        )  # fmt: skip


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenario_steps_match_numpy(monkeypatch, compiled, name):
    core = FormationCore(formation_env.load_config(name), 3)
    cs = core.initial_state([np.random.default_rng(30 + i) for i in range(3)])
    fields = tuple(core._fields(cs.goal, cs.shift, cs.stiffness))
    for k, pair in enumerate(_rollout_pair(monkeypatch, core.model, cs.law, 40, fields, core._geometry_fn())):
        _assert_step_close(*pair, f"{name} step {k}")


@pytest.mark.parametrize("case", range(4))
def test_synthetic_steps_match_numpy(monkeypatch, compiled, case):
    name, model, base = list(_synthetic_models())[case]
    rng = np.random.default_rng(case)
    pos = model.feasible_start(base[None] + 0.05 * rng.normal(size=(5, 4, 2)))
    state = LawState(pos, rng.uniform(-3, 3, (5, 4)), np.zeros(5), 0.1 * rng.normal(size=(5, 4, 2)))
    for k, pair in enumerate(_rollout_pair(monkeypatch, model, state, 30, seed=case)):
        _assert_step_close(*pair, f"{name} step {k}")


def test_closed_loop_rollout_stays_close(monkeypatch, compiled):
    """300 pure-law steps of the towing chain, each backend on its own trajectory: the
    trajectories agree to ~1e-9 (the law is contracting there; chaos would show as growth)."""
    core = FormationCore(formation_env.load_config("towing_chain"), 2)
    cs = core.initial_state([np.random.default_rng(8 + i) for i in range(2)])
    fields = tuple(core._fields(cs.goal, cs.shift, cs.stiffness))
    a = b = cs.law
    for _ in range(300):
        a, _ = law_step(core.model, a, fields=fields, geometry_fn=core._geometry_fn())
        b, _ = _reference(monkeypatch, lambda s=b: law_step(core.model, s, fields=fields, geometry_fn=core._geometry_fn()))
    np.testing.assert_allclose(a.pos, b.pos, rtol=0, atol=1e-8)


def test_serial_and_parallel_builds_agree_bit_for_bit(compiled):
    core = FormationCore(formation_env.load_config("unicycle_line"), 70)
    cs = core.initial_state([np.random.default_rng(i) for i in range(70)])
    fields = tuple(core._fields(cs.goal, cs.shift, cs.stiffness))
    rng = np.random.default_rng(1)
    lam = lambda_blocks(rng.uniform(0.0, 2.0, (70, 3)), rng.uniform(-1.4, 1.4, (70, 3)))
    outs = []
    for which in (0, 1):  # 0: serial below PARALLEL_MIN_ROWS (forced), 1: parallel
        previous = _jit.PARALLEL_MIN_ROWS
        _jit.PARALLEL_MIN_ROWS = 10**9 if which == 0 else 1
        try:
            d = diagnose(core.model, cs.law, fields=fields, geometry_fn=core._geometry_fn())
            st, info = law_step(core.model, cs.law, lam=lam, fields=fields, geometry_fn=core._geometry_fn(), diagnosis=d)
            _ = info.multipliers  # computed on first read: here, by the build under test
            proj = core.model.project(cs.law.pos + 0.01)
        finally:
            _jit.PARALLEL_MIN_ROWS = previous
        outs.append((d.span, st, info, proj))
    for x, y in zip(*outs):
        for f in dataclasses.fields(x):
            assert np.array_equal(getattr(x, f.name), getattr(y, f.name), equal_nan=True), f.name


def test_batch_rows_equal_single_rows_bit_for_bit(compiled):
    """The batch-versus-alone checks of ``test_constrained_speed_identity`` with the kernels on."""
    from tests.law import test_constrained_speed_identity as ident

    for name in SCENARIOS:
        ident.test_scenario_batch_rows_match_single_runs_bitwise(name)
    for case in range(3):
        ident.test_synthetic_batch_rows_match_single_runs_bitwise(case)


def _kernel_arg(fn, name):
    import inspect

    return list(inspect.signature(fn).parameters).index(name)


@pytest.mark.parametrize("b", [3, 70])  # the serial and the parallel builds
@pytest.mark.parametrize("name", SCENARIOS)
def test_deferred_multipliers_equal_the_stage_s_own_bit_for_bit(monkeypatch, compiled, name, b):
    """The step kernel leaves the holonomic rows' multipliers to ``hol_multipliers_kernel``, run when
    ``StepInfo.multipliers`` is first read: they equal, bit for bit, what the stage computes when
    asked to (``want_hmult``), under λ ≠ I and velocity actions, and the velocity rows' columns are
    the stage's own."""
    core = FormationCore(formation_env.load_config(name), b)
    cs = core.initial_state([np.random.default_rng(50 + i) for i in range(b)])
    fields = tuple(core._fields(cs.goal, cs.shift, cs.stiffness))
    geo = core._geometry_fn()
    rng = np.random.default_rng(2)
    n = core.num_robots
    k_h = sum(c.num_rows for c in core.model.holonomic)
    assert k_h > 0
    want_at, mult_at = _kernel_arg(_constrained._step, "want_hmult"), _kernel_arg(_constrained._step, "mult")
    real = _constrained.step_kernel
    state = cs.law
    for k in range(6):
        kw = {"lam": lambda_blocks(rng.uniform(0.2, 2.0, (b, n)), rng.uniform(-1.4, 1.4, (b, n)))}
        if k % 3 == 2:
            kw = {"vel_override": rng.uniform(-1.0, 1.0, (b, n, 2))}
        new, info = law_step(core.model, state, fields=fields, geometry_fn=geo, **kw)
        eager = []

        def asking(fn, eager=eager):
            def call(*args):
                args = list(args)
                args[want_at] = True
                fn(*args)
                eager.append(args[mult_at].copy())

            return call

        monkeypatch.setattr(_constrained, "step_kernel", (asking(real[0]), asking(real[1])))
        law_step(core.model, state, fields=fields, geometry_fn=geo, **kw)
        monkeypatch.setattr(_constrained, "step_kernel", real)
        assert len(eager) == 1
        got = info.multipliers
        assert got.shape == eager[0].shape and got.shape[1] >= k_h
        np.testing.assert_array_equal(got, eager[0], err_msg=f"{name} step {k}")
        assert np.isfinite(got[:, :k_h]).all()
        state = new


def test_an_env_step_does_not_compute_the_multipliers_until_they_are_read(monkeypatch, compiled):
    """The saving itself: the env step never launches the multipliers' solve; reading them does,
    once, and a pickled output carries them."""
    import pickle

    launched = []
    pick = _jit.pick

    def counting(pair, rows):
        launched.append(pair is _constrained.hol_multipliers_kernel)
        return pick(pair, rows)

    monkeypatch.setattr(_jit, "pick", counting)
    core = FormationCore(formation_env.load_config("rigid_transport"), 4)
    cs = core.initial_state([np.random.default_rng(i) for i in range(4)])
    acts = np.zeros((4, core.num_robots, core.action_dim))
    for _ in range(3):
        cs, out = core.step(cs, acts)
    assert launched and not any(launched)
    first = out.multipliers
    assert sum(launched) == 1 and out.multipliers is first and np.isfinite(first).all()
    _, out2 = core.step(cs, acts)
    again = pickle.loads(pickle.dumps(out2))  # pickling computes them
    assert sum(launched) == 2
    np.testing.assert_array_equal(again.multipliers, out2.multipliers)
    assert dataclasses.replace(out2, reward=out2.reward).multipliers is out2.multipliers


# ----------------------------------------------------------------------------- the min-norm solve


def _min_norm_case(k, m, cond, rng):
    """a (k, m) with singular values spread over [1, cond] (after scaling by winv), rhs, winv."""
    u = np.linalg.qr(rng.normal(size=(k, k)))[0]
    v = np.linalg.qr(rng.normal(size=(m, k)))[0]
    c = (u * np.geomspace(1.0, 1.0 / cond, k)) @ v.T
    winv = rng.uniform(0.5, 2.0, m)
    return c / winv, rng.normal(size=k), winv


def _svd_min_norm(a, rhs, winv, rcond=1e-10):
    from formation_env.law.projection import _min_norm_correction

    dx, nu = _min_norm_correction(a[None], rhs[None], winv[None], rcond)
    return dx[0], nu[0]


@pytest.mark.parametrize("k,m", [(1, 1), (1, 4), (2, 2), (3, 8), (4, 5), (5, 12)])
def test_min_norm_qr_equals_the_svd_on_well_conditioned_rows(k, m):
    """The QR route gives the SVD's least-norm correction and multipliers (to rounding) wherever
    it is taken, and is taken for every condition number up to 10⁴."""
    rng = np.random.default_rng(100 * k + m)
    for cond in (1.0, 10.0, 1e2, 1e4):
        a, rhs, winv = _min_norm_case(k, m, cond, rng)
        dx, nu = np.full(m, np.nan), np.full(k, np.nan)
        ws = np.empty(4 * (m * k + k * k + 3 * k + m))
        assert _constrained._min_norm_qr(a, k, m, rhs, winv, True, dx, nu, ws)
        ref_dx, ref_nu = _svd_min_norm(a, rhs, winv)
        scale = np.abs(ref_dx).max()
        np.testing.assert_allclose(dx, ref_dx, rtol=0, atol=1e-13 * cond * scale)
        np.testing.assert_allclose(nu, ref_nu, rtol=0, atol=1e-13 * cond**2 * np.abs(ref_nu).max())
        np.testing.assert_allclose(a @ dx, rhs, rtol=0, atol=1e-12 * cond * np.abs(rhs).max())
        # the multipliers alone (want_dx False) are the same numbers
        nu2 = np.full(k, np.nan)
        assert _constrained._min_norm_qr(a, k, m, rhs, winv, False, dx, nu2, ws)
        np.testing.assert_array_equal(nu2, nu)


@pytest.mark.parametrize("case", ["ill_conditioned", "rank_deficient", "zero_row", "more_rows"])
def test_min_norm_falls_back_to_the_svd_where_qr_could_differ(case):
    """Near-singular, singular, zero and over-determined rows leave the QR route (it returns False
    and writes nothing) and ``_min_norm`` still gives the reference's truncated least squares."""
    rng = np.random.default_rng(7)
    k, m = (5, 3) if case == "more_rows" else (3, 6)
    a, rhs, winv = _min_norm_case(min(k, m), m, 1e8 if case == "ill_conditioned" else 2.0, rng)
    if case == "rank_deficient":
        a[2] = a[0] + 0.5 * a[1]
    elif case == "zero_row":
        a[1] = 0.0
    elif case == "more_rows":
        a = np.vstack([a, a[:2] + a[1:]])
        rhs = rng.normal(size=k)
    dx, nu = np.full(m, np.nan), np.full(k, np.nan)
    ws = np.empty(8 * (m * k + k * k + 3 * k + m))
    if k <= m:
        assert not _constrained._min_norm_qr(a, k, m, rhs, winv, True, dx, nu, ws)
        assert np.isnan(dx).all() and np.isnan(nu).all()
    _constrained._min_norm(a, k, m, rhs, winv, 1e-10, True, dx, nu, ws)
    ref_dx, ref_nu = _svd_min_norm(a, rhs, winv)
    np.testing.assert_allclose(dx, ref_dx, rtol=0, atol=1e-9 * np.abs(ref_dx).max())
    np.testing.assert_allclose(nu, ref_nu, rtol=0, atol=1e-9 * np.abs(ref_nu).max())


@pytest.mark.parametrize("k,n", [(1, 2), (2, 6), (3, 8), (4, 8), (6, 12)])
def test_qr_tangent_basis_and_multipliers(k, n):
    """The span's QR route: an orthonormal basis of ker C and ν = argmin |M^(−1/2) g − Cᵀν|, taken
    for condition numbers up to 10⁴; rank-deficient and ill-conditioned C leave it (the SVD,
    which decides ranks as the reference does, takes over)."""
    rng = np.random.default_rng(10 * k + n)
    for case, take in ((1.0, True), (1e4, True), (1e9, False), ("rank", False)):
        u = np.linalg.qr(rng.normal(size=(k, k)))[0]
        v = np.linalg.qr(rng.normal(size=(n, k)))[0]
        c = (u * np.geomspace(1.0, 1.0 / (2.0 if case == "rank" else case), k)) @ v.T
        if case == "rank":
            c[-1] = 2.0 * c[0] if k > 1 else 0.0
        g, inv = rng.normal(size=n), rng.uniform(0.5, 2.0, n)
        take = take or (k == 1 and case != "rank")  # one row has condition number 1
        nu, z = np.full(k, np.nan), np.full((n, n - k), np.nan)
        ws = np.empty(4 * (n * n + 4 * k + k * k + n))
        assert _constrained._qr_tangent(c.T.copy(), n, k, g, inv, 1e-9, nu, z, ws) == take
        if not take:
            continue
        np.testing.assert_allclose(z.T @ z, np.eye(n - k), rtol=0, atol=1e-13)
        np.testing.assert_allclose(c @ z, 0.0, rtol=0, atol=1e-13)
        want = np.linalg.lstsq(c.T, g * inv, rcond=None)[0]
        np.testing.assert_allclose(nu, want, rtol=0, atol=1e-13 * min(case, 1e4) ** 2 * np.abs(want).max())


def _rank_case(k, m, r, rng, spread=10.0):
    """a (k, m) of rank r (singular values over [1, 1/spread], the rest exactly dependent rows
    up to rounding), rhs, winv."""
    u = np.linalg.qr(rng.normal(size=(k, k)))[0][:, :r]
    v = np.linalg.qr(rng.normal(size=(m, m)))[0][:, :r]
    c = (u * np.geomspace(1.0, 1.0 / spread, r)) @ v.T
    winv = rng.uniform(0.5, 2.0, m)
    return c / winv, rng.normal(size=k), winv


@pytest.mark.parametrize("k,m,r", [(2, 4, 1), (3, 6, 2), (6, 8, 5), (5, 3, 3), (8, 6, 4), (4, 4, 0)])
def test_min_norm_cod_equals_the_svd_on_redundant_rows(k, m, r):
    """Redundant rows (rank r < k, such as the six distances of a rigid square of four robots,
    rank 5; or more rows than coordinates): the complete orthogonal decomposition gives the SVD's
    truncated least squares — the least-norm dx of the least-squares problem and
    ν = −(C Cᵀ)⁺ rhs — and is taken wherever the rank is clear-cut."""
    rng = np.random.default_rng(1000 * k + 10 * m + r)
    for spread in (1.0, 10.0, 1e3):
        a, rhs, winv = _rank_case(k, m, r, rng, spread)
        dx, nu = np.full(m, np.nan), np.full(k, np.nan)
        ws = np.empty(4 * (m * k + k * k + 12 * k + 2 * m))
        assert _constrained._min_norm_cod(a, k, m, rhs, winv, 1e-10, True, dx, nu, ws)
        ref_dx, ref_nu = _svd_min_norm(a, rhs, winv)
        sx = max(np.abs(ref_dx).max(), 1.0)
        sn = max(np.abs(ref_nu).max(), 1.0)
        np.testing.assert_allclose(dx, ref_dx, rtol=0, atol=1e-12 * spread * sx)
        np.testing.assert_allclose(nu, ref_nu, rtol=0, atol=1e-12 * spread**2 * sn)
        nu2 = np.full(k, np.nan)  # the multipliers alone are the same numbers
        assert _constrained._min_norm_cod(a, k, m, rhs, winv, 1e-10, False, dx, nu2, ws)
        np.testing.assert_array_equal(nu2, nu)


@pytest.mark.parametrize("case", ["full_rank", "near_cut", "ill_conditioned", "nan"])
def test_min_norm_cod_leaves_unclear_ranks_to_the_svd(case):
    """Full column rank (the unpivoted QR's case), a singular value near the cut, an ill
    conditioned kept block and NaN rows leave the decomposition (False, nothing written);
    ``_min_norm`` then gives the reference's answer (NaN goes on to the SVD route, as before)."""
    rng = np.random.default_rng(11)
    k, m = 4, 7
    if case == "full_rank":
        a, rhs, winv = _rank_case(k, m, k, rng)
    else:
        a, rhs, winv = _rank_case(k, m, 3, rng)
        extra = np.linalg.qr(rng.normal(size=(m, m)))[0][:, 0] / winv
        if case == "near_cut":  # a fourth singular value of 1e-9, ten times the 1e-10 cut
            a = a + 1e-9 * np.outer(rng.normal(size=k) / 2.0, extra)
        elif case == "ill_conditioned":
            a, rhs, winv = _rank_case(k, m, 3, rng, spread=1e8)
        else:
            a[1, 2] = np.nan
    dx, nu = np.full(m, np.nan), np.full(k, np.nan)
    ws = np.empty(4 * (m * k + k * k + 12 * k + 2 * m))
    assert not _constrained._min_norm_cod(a, k, m, rhs, winv, 1e-10, True, dx, nu, ws)
    assert np.isnan(dx).all() and np.isnan(nu).all()
    if case == "nan":  # left to the SVD route as before (numpy's SVD refuses NaN outright)
        return
    _constrained._min_norm(a, k, m, rhs, winv, 1e-10, True, dx, nu, ws)
    ref_dx, ref_nu = _svd_min_norm(a, rhs, winv)
    np.testing.assert_allclose(dx, ref_dx, rtol=0, atol=1e-6 * np.abs(ref_dx).max())
    np.testing.assert_allclose(nu, ref_nu, rtol=0, atol=1e-6 * np.abs(ref_nu).max())


@pytest.mark.parametrize("k,n,r", [(2, 4, 1), (6, 8, 5), (4, 8, 2), (9, 6, 5), (3, 6, 0)])
def test_cod_tangent_basis_and_multipliers(k, n, r):
    """The span's route for redundant rows: an orthonormal basis of ker C of dimension n − r and
    ν = C⁺ᵀ M^(−1/2) g, the SVD's least-squares multipliers (the min-norm solution of
    min |M^(−1/2) g − Cᵀν|)."""
    rng = np.random.default_rng(100 * k + 10 * n + r)
    for spread in (1.0, 1e3):
        c, _, _ = _rank_case(k, n, r, rng, spread)
        if r == 0:
            c = np.zeros((k, n))
        g, inv = rng.normal(size=n), rng.uniform(0.5, 2.0, n)
        nu, zb = np.full(k, np.nan), np.full(n * n, np.nan)
        ws = np.empty(4 * (k * k + 12 * k + n))
        d = _constrained._cod_tangent(c.T.copy(), n, k, g, inv, 1e-9, nu, zb, ws)
        assert d == n - r
        z = zb[: n * d].reshape(n, d)
        np.testing.assert_allclose(z.T @ z, np.eye(d), rtol=0, atol=1e-13)
        np.testing.assert_allclose(c @ z, 0.0, rtol=0, atol=1e-13 * spread)
        want = np.linalg.pinv(c.T, rcond=1e-9) @ (g * inv)
        np.testing.assert_allclose(nu, want, rtol=0, atol=1e-12 * spread**2 * max(np.abs(want).max(), 1))


def test_rigid_square_takes_the_decomposition_not_the_svd():
    """rigid_transport's load: six distances of four robots (rank 5 on 8 coordinates at every
    configuration: the three rigid motions) go by the decomposition in the projections and the
    span, not by the SVD."""
    rng = np.random.default_rng(0)
    square = np.array([[0.0, 0.0], [0.7, 0.0], [0.0, 0.7], [0.7, 0.7]])
    rigid = RigidConstraint.from_positions(square)
    pos = square + rng.normal(0.0, 0.05, square.shape)  # off the manifold, as a projection sees it
    jac = rigid.jacobian(pos[None])[0]
    k, m = jac.shape
    assert (k, m) == (6, 8) and np.linalg.matrix_rank(jac) == 5
    rhs, winv = -rigid.residual(pos[None])[0], rng.uniform(0.5, 2.0, m)
    dx, nu = np.empty(m), np.empty(k)
    ws = np.empty(4 * (m * k + k * k + 12 * k + 2 * m))
    assert not _constrained._min_norm_qr(jac, k, m, rhs, winv, True, dx, nu, ws)
    assert _constrained._min_norm_cod(jac, k, m, rhs, winv, 1e-10, True, dx, nu, ws)
    ref_dx, ref_nu = _svd_min_norm(jac, rhs, winv)
    np.testing.assert_allclose(dx, ref_dx, rtol=0, atol=1e-13)
    np.testing.assert_allclose(nu, ref_nu, rtol=0, atol=1e-12)
    nu2, zb = np.empty(k), np.empty(m * m)
    g = rng.normal(size=m)
    assert _constrained._cod_tangent((jac * winv).T.copy(), m, k, g, winv, 1e-9, nu2, zb, ws) == 3
