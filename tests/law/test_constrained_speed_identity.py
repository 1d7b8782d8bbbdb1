"""Constrained law paths: batch rows are independent bit for bit, and trusted == checked inputs."""

import dataclasses

import numpy as np
import pytest

import formation_env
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
    ParallelHeadingConstraint,
    StaticTarget,
    TowingConstraint,
    VehicleSpec,
    lambda_blocks,
    law_step,
    stack_holonomic,
)
from formation_env.law.fields import trusted_inputs
from formation_env.law.step import _law_step

SCENARIOS = ["paper_circle", "unicycle_line", "towing_chain", "rigid_transport"]


def _rows(state: LawState, r: int) -> LawState:
    return LawState(*(getattr(state, f.name)[r : r + 1] for f in dataclasses.fields(state)))


def _assert_same(a, b, what):
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert x.shape == y.shape and np.array_equal(x, y), f"{what}: {f.name} differs"


def _roll(model, state, fields, geo_fn, steps, seed, trusted=False):
    rng = np.random.default_rng(seed)
    b, n = state.pos.shape[:2]
    out = []
    for k in range(steps):
        lam = vel = None
        if k % 3 == 1:
            lam = lambda_blocks(rng.uniform(0.0, 2.0, (b, n)), rng.uniform(-1.4, 1.4, (b, n)))
        elif k % 3 == 2:
            vel = rng.uniform(-1.0, 1.0, (b, n, 2))
        if trusted:
            with trusted_inputs():
                state, info = _law_step(model, state, lam, vel, fields, geo_fn, None)
        else:
            state, info = law_step(
                model, state, lam=lam, vel_override=vel, fields=fields, geometry_fn=geo_fn
            )
        out.append((state, info))
    return out


def _batch_vs_single(model, state, fields_of, geo_of, steps=12):
    b = state.pos.shape[0]
    # the same per-step random λ / velocity draws for every row: draw them per batch of B, then slice
    rng = np.random.default_rng(0)
    n = state.pos.shape[1]
    plan = []
    for k in range(steps):
        if k % 3 == 1:
            plan.append(
                (
                    "lam",
                    lambda_blocks(rng.uniform(0.0, 2.0, (b, n)), rng.uniform(-1.4, 1.4, (b, n))),
                )
            )
        elif k % 3 == 2:
            plan.append(("vel_override", rng.uniform(-1.0, 1.0, (b, n, 2))))
        else:
            plan.append((None, None))
    full = state
    singles = [_rows(state, r) for r in range(b)]
    for kind, arr in plan:
        kw = {} if kind is None else {kind: arr}
        full, info = law_step(model, full, fields=fields_of(None), geometry_fn=geo_of(None), **kw)
        for r in range(b):
            kw_r = {} if kind is None else {kind: arr[r : r + 1]}
            singles[r], info_r = law_step(
                model, singles[r], fields=fields_of(r), geometry_fn=geo_of(r), **kw_r
            )
            _assert_same(_rows(full, r), singles[r], f"row {r} state")
            for f in dataclasses.fields(info):
                x = getattr(info, f.name)[r : r + 1]
                y = getattr(info_r, f.name)
                if x.ndim == y.ndim and x.shape[1:] == y.shape[1:]:
                    assert np.array_equal(x, y), (
                        f"row {r}: StepInfo.{f.name} differs from the B=1 run"
                    )


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenario_batch_rows_match_single_runs_bitwise(name):
    cfg = formation_env.load_config(name)
    core = FormationCore(cfg, 3)
    cs = core.initial_state([np.random.default_rng(20 + i) for i in range(3)])
    fields_full = tuple(core._fields(cs.goal, cs.shift, cs.stiffness))
    one = FormationCore(cfg, 1)

    def fields_of(r):
        if r is None:
            return fields_full
        return tuple(one.scenario.fields(cs.goal[r : r + 1].copy()))

    def geo_of(r):
        return core._geometry_fn() if r is None else one._geometry_fn()

    _batch_vs_single(core.model, cs.law, fields_of, geo_of)


def _synthetic_models():
    n = 4
    goal = GoalAttraction(1.0, StaticTarget(np.array([3.0, 1.0])), np.zeros((n, 2)))
    ang = np.linspace(0, 2, n)
    base = 1.5 * np.stack([np.cos(ang), np.sin(ang)], -1)
    mass = np.array([1.0, 2.0, 1.5, 1.0])
    d01 = float(np.linalg.norm(base[1] - base[0]))
    yield (
        FormationModel(
            mass,
            (goal,),
            (DistanceConstraint(0, 1, d01), CircleConstraint(2, np.zeros(2), 1.5)),
            (EqualSpeedConstraint(0, 1), ParallelHeadingConstraint(2, 3), TowingConstraint(1, 0)),
            VehicleSpec.uniform(n, v_max=1.0),
        ),
        base,
    )
    yield (
        FormationModel(
            mass,
            (goal,),
            (CircleConstraint(0, np.zeros(2), 1.5), CollinearConstraint(1, 2, 3)),
            (),
            VehicleSpec(np.array([UNICYCLE, DIFF_DRIVE, CAR, 0]), 1.0, 2.0, 1.2, 0.3, 0.5, 0.4),
            LawParams(dt=0.05, substeps=2),
        ),
        base,
    )
    yield (
        FormationModel(
            mass,
            (goal,),
            (CircleConstraint(0, np.zeros(2), 1.5), CircleConstraint(1, np.zeros(2), 1.5)),
            (EqualSpeedConstraint(2, 3),),
            VehicleSpec.uniform(n, v_max=0.7),
            LawParams(dt=0.05, integrator="rk4"),
        ),
        base,
    )


@pytest.mark.parametrize("case", range(3))
def test_synthetic_batch_rows_match_single_runs_bitwise(case):
    model, base = list(_synthetic_models())[case]
    rng = np.random.default_rng(case)
    pos = model.feasible_start(base[None] + 0.05 * rng.normal(size=(4, 4, 2)))
    state = LawState(pos, rng.uniform(-3, 3, (4, 4)), np.zeros(4), 0.1 * rng.normal(size=(4, 4, 2)))
    _batch_vs_single(model, state, lambda r: model.fields, lambda r: None)


@pytest.mark.parametrize("name", SCENARIOS)
def test_trusted_and_checked_paths_agree_bitwise(name):
    core = FormationCore(formation_env.load_config(name), 2)
    cs = core.initial_state([np.random.default_rng(5 + i) for i in range(2)])
    fields = tuple(core._fields(cs.goal, cs.shift, cs.stiffness))
    a = _roll(core.model, cs.law, fields, core._geometry_fn(), 9, 1, trusted=False)
    b = _roll(core.model, cs.law, fields, core._geometry_fn(), 9, 1, trusted=True)
    for (sa, ia), (sb, ib) in zip(a, b, strict=True):
        _assert_same(sa, sb, "state")
        _assert_same(ia, ib, "info")


def test_stacked_holonomic_rows_match_each_constraint():
    model, base = next(_synthetic_models())
    pos = base[None] + 0.1 * np.random.default_rng(0).normal(size=(3, 4, 2))
    c, jac = stack_holonomic(model.holonomic, pos)
    assert np.array_equal(c, np.concatenate([k.residual(pos) for k in model.holonomic], axis=1))
    assert np.array_equal(jac, np.concatenate([k.jacobian(pos) for k in model.holonomic], axis=1))
