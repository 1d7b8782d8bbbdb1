"""Nonlinear velocity rows solved to their true least-change solution (issue 11 item 5).

``project_velocity`` with desired [[10, 0], [0, 0]], unit masses and EqualSpeedConstraint(0, 1)
returned v0 = (0.0049, 0), v1 = 0 after 20 Gauss–Newton iterations (a robot asked to stand
still has a zero row gradient there, so first-order steps never move it); the least change has
|v0| = |v1| = 5. Residuals are reported in velocity units.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize as sopt

import formation_env
from formation_env.law import (
    EqualSpeedConstraint,
    ParallelHeadingConstraint,
    project_velocity,
)


def _project(vd, mc, cons, rows=None, **kw):
    b, n = vd.shape
    z = np.zeros((b, n // 2, 2))
    rows = np.zeros((b, 0, n)) if rows is None else rows
    return project_velocity(vd, mc, z, z[..., 0], linear_rows=rows, nonlinear=cons, **kw)


def test_equal_speed_from_a_standing_partner():
    out = _project(np.array([[10.0, 0.0, 0.0, 0.0]]), np.ones(4), [EqualSpeedConstraint(0, 1)])
    v = out.vel.reshape(2, 2)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), [5.0, 5.0], rtol=1e-12)
    np.testing.assert_allclose(v[0], [5.0, 0.0], atol=1e-12)
    assert out.residual[0] <= 1e-12
    np.testing.assert_allclose(np.sum((out.vel - [[10.0, 0, 0, 0]]) ** 2), 50.0, rtol=1e-12)


def test_equal_speed_closed_form_with_masses():
    """Two robots, masses m_i, m_j: the common speed is (m_i|a| + m_j|b|)/(m_i + m_j), each along
    its own desired direction."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        a, b = rng.normal(size=2), rng.normal(size=2)
        mi, mj = rng.uniform(0.2, 5.0, 2)
        out = _project(np.concatenate([a, b])[None], np.array([mi, mi, mj, mj]), [EqualSpeedConstraint(0, 1)])
        s = (mi * np.linalg.norm(a) + mj * np.linalg.norm(b)) / (mi + mj)
        v = out.vel.reshape(2, 2)
        np.testing.assert_allclose(v[0], s * a / np.linalg.norm(a), atol=1e-10)
        np.testing.assert_allclose(v[1], s * b / np.linalg.norm(b), atol=1e-10)


def _brute_force(vd, mc, cons, lin_rows, starts=40, seed=0):
    """Best objective of SLSQP from many random starts (an independent global search)."""
    rng = np.random.default_rng(seed)
    n = vd.shape[0]
    z = np.zeros((1, n // 2, 2))

    def resid(v):
        v3 = v.reshape(1, -1, 2)
        r = [c.residual(z, z[..., 0], v3)[0] for c in cons]
        return np.concatenate([*r, lin_rows @ v])

    best = np.inf
    for _ in range(starts):
        x0 = vd + rng.normal(scale=np.abs(vd).max() + 1.0, size=n)
        r = sopt.minimize(
            lambda v: np.sum(mc * (v - vd) ** 2),
            x0,
            constraints=[{"type": "eq", "fun": resid}],
            method="SLSQP",
            options={"ftol": 1e-15, "maxiter": 1000},
        )
        if r.success and np.max(np.abs(resid(r.x))) < 1e-9:
            best = min(best, r.fun)
    return best


@pytest.mark.parametrize(
    "make",
    [
        lambda: [EqualSpeedConstraint(0, 1)],
        lambda: [ParallelHeadingConstraint(0, 2)],
        lambda: [EqualSpeedConstraint(0, 1), EqualSpeedConstraint(1, 2)],
        lambda: [EqualSpeedConstraint(0, 1), ParallelHeadingConstraint(0, 2)],
    ],
    ids=["equal", "parallel", "equal-chain", "both"],
)
def test_global_least_change_against_a_multistart_search(make):
    rng = np.random.default_rng(3)
    cons = make()
    n = 6
    for case in range(6):
        vd = rng.normal(size=n) * 2.0
        if case % 2:
            vd[2:4] = 0.0  # a robot asked to stand still
        mc = np.repeat(rng.uniform(0.5, 2.0, 3), 2)
        lin = rng.normal(size=(1, n)) if case % 3 == 2 else np.zeros((0, n))
        out = _project(vd[None], mc, cons, rows=lin[None])
        ours = float(np.sum(mc * (out.vel[0] - vd) ** 2))
        assert out.residual[0] <= 1e-10
        if lin.shape[0]:
            assert np.max(np.abs(lin @ out.vel[0])) <= 1e-11
        best = _brute_force(vd, mc, cons, lin)
        assert ours <= best + 1e-8 * (1 + best), (case, ours, best)


def test_residuals_are_in_velocity_units():
    v = np.array([[[3.0, 4.0], [0.0, 2.0]]])  # speeds 5 and 2
    z = np.zeros((1, 2, 2))
    np.testing.assert_allclose(EqualSpeedConstraint(0, 1).velocity_residual(z, z[..., 0], v), [[3.0]])
    # parallel headings: the slower robot's speed across the faster one's direction
    np.testing.assert_allclose(
        ParallelHeadingConstraint(0, 1).velocity_residual(z, z[..., 0], v), [[(3 * 2 - 0) / 5.0]]
    )


def _equal_speed_env(goal_robot_only=True, with_row=True, n=2, **over):
    cfg = {
        "name": "equal_speed_pair",
        "robots": {"count": n, "radius": 0.15, "spawn": {"center": [0.0, 0.0]}},
        "formation": {"shape": "line", "spacing": 0.8, "kind": "none"},
        "constraints": [{"type": "equal_speed", "robots": [0, 1]}] if with_row else [],
        "goal": {"type": "point", "point": [4.0, 0.0], "tolerance": 0.25, "robots": [0] if goal_robot_only else "all"},
        "law": {"dt": 0.05, "tau": 0.5, "v_max": 1.0},
        "episode": {"max_cycles": 300},
    }
    return formation_env.parallel_env(cfg, overrides=over or None)


@pytest.mark.parametrize("with_row", [True, False])
def test_equal_speed_pair_reaches_the_goal(with_row):
    """Only robot 0 is attracted; with the equal-speed row robot 1 must keep pace. Before, robot 0
    crept 0.1 m in 200 steps and robot 1 never moved; without the row it succeeds in ~100 steps."""
    env = _equal_speed_env(with_row=with_row)
    env.reset(seed=0)
    zero = {a: np.zeros(2, np.float32) for a in env.possible_agents}
    steps = 0
    while env.agents:
        _, _, term, _trunc, infos = env.step({a: zero[a] for a in env.agents})
        steps += 1
        assert infos["robot_0"]["velocity_residual"] <= 1e-9
        if any(term.values()):
            break
    assert any(term.values()) and steps < 200, steps


def test_equal_speed_holds_in_velocity_units_under_random_actions():
    cfg = {
        "name": "equal_speed_team",
        "robots": {"count": 8, "radius": 0.1, "spawn": {"center": [0.0, 0.0]}},
        "formation": {"shape": "grid", "spacing": 0.6, "kind": "displacement", "graph": "chain"},
        "constraints": [{"type": "equal_speed", "robots": [i, i + 1]} for i in range(0, 7, 2)],
        "goal": {"type": "point", "point": [4.0, 0.0]},
        "law": {"dt": 0.05, "tau": 0.5, "v_max": 1.0},
        "episode": {"max_cycles": 60},
    }
    env = formation_env.parallel_env(cfg)
    env.reset(seed=1)
    rng = np.random.default_rng(2)
    while env.agents:
        act = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        _, _, _, _, infos = env.step(act)
        vel = env.core_state.law.vel[0]
        speed = np.linalg.norm(vel, axis=1)
        np.testing.assert_allclose(speed[0::2], speed[1::2], atol=1e-9)
        assert infos["robot_0"]["velocity_residual"] <= 1e-9
