"""The env core's one-launch diagnosis (envs._fused) equals the generic path bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

import formation_env
from formation_env import _jit
from formation_env.envs._fused import FusedDiagnose
from formation_env.law import LawState, diagnose
from formation_env.law.fields import DisplacementFormation

pytestmark = pytest.mark.skipif(not _jit.enabled(), reason="the fused diagnosis is compiled code")

FUSED = ["paper_circle", "unicycle_line", "towing_chain", "rigid_transport"]


def _records_equal(a, b, what):
    for name in ("value", "grad", "hess", "grad_t"):
        x, y = getattr(a.fields, name), getattr(b.fields, name)
        assert (x is None) == (y is None), f"{what}: fields.{name}"
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=f"{what}: fields.{name}")
    assert (a.geometry is None) == (b.geometry is None), what
    if a.geometry is not None:
        for name in ("distance", "normal", "rho", "mask"):
            np.testing.assert_array_equal(
                getattr(a.geometry, name), getattr(b.geometry, name), err_msg=f"{what}: {name}"
            )
        assert a.geometry.velocity is None and b.geometry.velocity is None
    np.testing.assert_array_equal(a.jac, b.jac, err_msg=f"{what}: jac")
    for name in ("h", "mu", "modes", "dim", "field_multipliers"):
        np.testing.assert_array_equal(
            getattr(a.span, name), getattr(b.span, name), err_msg=f"{what}: span.{name}"
        )


@pytest.mark.parametrize("scenario", FUSED)
def test_fused_diagnosis_is_the_generic_one_bit_for_bit(scenario):
    env = formation_env.parallel_env(scenario)
    env.reset(seed=3)
    core = env.core
    fused = core._fused_diagnose
    assert fused is not None, "the shipped constrained scenarios take the fused path"
    rng = np.random.default_rng(0)
    checked = 0
    for k in range(120):
        if not env.agents:
            env.reset(seed=k)
        st = env.core_state
        fields = core._fields(st.goal, st.shift, st.stiffness)
        # the state, and the team moved by up to 6 m (to bring obstacles within reach)
        for law in (st.law, LawState(st.law.pos + rng.uniform(-6, 6, 2), st.law.heading, st.law.t, st.law.vel)):
            got = fused(law.pos, law.t, fields)
            assert got is not None
            ref = diagnose(core.model, law, fields=fields, geometry_fn=core._geo_fn, check=False)
            _records_equal(got, ref, f"{scenario} step {k}")
            checked += got.geometry is not None and got.geometry.distance.shape[-1] > 0
        env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
    if core._needs_geometry:
        assert checked > 0, "some states had obstacles within reach"


def _rollout(scenario, fused: bool, steps: int = 80):
    env = formation_env.parallel_env(scenario)
    if not fused:
        env.core._fused_diagnose = None
    obs, _ = env.reset(seed=11)
    rng = np.random.default_rng(5)
    out = [obs]
    for k in range(steps):
        if not env.agents:
            out.append(env.reset(seed=100 + k)[0])
        acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        out.append(env.step(acts)[:2])
    return out


@pytest.mark.parametrize("scenario", ["paper_circle", "rigid_transport"])
def test_env_rollouts_are_equal_with_and_without_the_fused_diagnosis(scenario):
    a, b = _rollout(scenario, True), _rollout(scenario, False)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        if isinstance(x, tuple):
            (ox, rx), (oy, ry) = x, y
            assert rx == ry
        else:
            ox, oy = x, y
        assert ox.keys() == oy.keys()
        for key in ox:
            np.testing.assert_array_equal(ox[key], oy[key])


def test_other_configurations_take_the_generic_path():
    # no holonomic constraints, shaping actions (φ_int changes every step), moving obstacles, batches
    assert formation_env.parallel_env("corridor").core._fused_diagnose is None
    shaping = formation_env.parallel_env("paper_circle", overrides={"control.mode": "shaping"})
    assert shaping.core._fused_diagnose is None
    vec = formation_env.make_vec_env("paper_circle", 64)
    assert vec.core._fused_diagnose is None


def test_terms_not_of_the_fused_kind_are_refused():
    env = formation_env.parallel_env("paper_circle")
    env.reset(seed=0)
    core, st = env.core, env.core_state
    fields = core._fields(st.goal, st.shift, st.stiffness)
    fused = FusedDiagnose(core)
    # a kind the kernel does not evaluate, a term given twice, and the order changed
    extra = DisplacementFormation(3, np.array([[0, 1]]), np.array([[1.0, 0.0]]))
    for terms in ((*fields, extra), (*fields, fields[0]), tuple(reversed(fields))):
        assert fused(st.law.pos, st.law.t, terms) is None
    assert fused(st.law.pos, st.law.t, fields) is not None


def test_the_env_step_takes_the_fused_diagnosis(monkeypatch):
    calls = []
    original = FusedDiagnose.__call__

    def counted(self, pos, t, terms):
        got = original(self, pos, t, terms)
        calls.append(got is not None)
        return got

    monkeypatch.setattr(FusedDiagnose, "__call__", counted)
    env = formation_env.parallel_env("unicycle_line")
    env.reset(seed=0)
    for _ in range(5):
        env.step({a: np.zeros(2, dtype=np.float32) for a in env.agents})
    assert len(calls) >= 5 and all(calls)  # (reset's neutral infos take one throw-away step too)


def test_a_world_switched_off_the_fast_backend_takes_the_generic_path():
    env = formation_env.parallel_env("paper_circle")
    env.reset(seed=0)
    core, st = env.core, env.core_state
    fields = core._fields(st.goal, st.shift, st.stiffness)
    assert core._fused_diagnose(st.law.pos, st.law.t, fields) is not None
    core.world.backend = "pymunk"  # the fused kernel is the fast backend's geometry
    assert core._fused_diagnose(st.law.pos, st.law.t, fields) is None
