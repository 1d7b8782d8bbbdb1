"""Positive quantities whose reciprocal the law takes are bounded from below, and the shaping
stiffness exponent where exp stays finite (issue 11 item 9)."""

from __future__ import annotations

import numpy as np
import pytest

import formation_env
from formation_env import _jit
from formation_env.errors import ConfigError
from formation_env.law import FieldContext, GoalAttraction, StaticTarget, evaluate_fields


@pytest.mark.parametrize("value", [1e-150, 1e-200, 1e-7])
def test_tiny_masses_are_refused_naming_the_field(value):
    with pytest.raises(ConfigError, match=r"robots\.mass"):
        formation_env.load_config("corridor", {"robots.mass": value})


@pytest.mark.parametrize(
    "path", ["law.tau", "law.mu_floor", "law.dt", "robots.radius", "formation.spacing", "fields.obstacle.min_clearance"]
)
def test_tiny_reciprocals_are_refused(path):
    with pytest.raises(ConfigError, match=path.replace(".", r"\.")):
        formation_env.load_config("corridor", {path: 1e-300})


def test_log_stiffness_max_is_bounded_where_exp_stays_finite():
    with pytest.raises(ConfigError, match=r"control\.log_stiffness_max"):
        formation_env.load_config("corridor", {"control.log_stiffness_max": 1e6})
    env = formation_env.parallel_env(
        "corridor", overrides={"control.mode": "shaping", "control.log_stiffness_max": 20.0}
    )
    obs, _ = env.reset(seed=0)
    for k in range(30):
        a = np.full(3, 1.0 if k % 2 else -1.0, np.float32)
        obs, *_ = env.step({ag: a for ag in env.agents})
        assert all(np.all(np.isfinite(o)) for o in obs.values())


def test_smallest_mass_rolls_out_finite():
    env = formation_env.parallel_env("paper_circle", overrides={"robots.mass": 1e-6})
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(200):
        if not env.agents:
            break
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
        assert all(np.all(np.isfinite(o)) for o in obs.values())


@pytest.mark.parametrize("jit", [True, False])
def test_terms_own_their_parameters(monkeypatch, jit):
    """Editing the caller's array after building a term changes nothing, on either path."""
    if jit and not _jit.enabled():
        pytest.skip("numba kernels switched off")
    monkeypatch.setattr(_jit, "_enabled", jit)
    point = np.array([1.0, 2.0])
    offsets = np.zeros((1, 2))
    term = GoalAttraction(1.0, StaticTarget(point), offsets)
    pos = np.zeros((1, 1, 2))
    before = evaluate_fields([term], pos, FieldContext(np.zeros(1))).grad.copy()
    point[0] = 50.0
    offsets[0, 1] = -7.0
    after = evaluate_fields([term], pos, FieldContext(np.zeros(1))).grad
    np.testing.assert_array_equal(before, after)
