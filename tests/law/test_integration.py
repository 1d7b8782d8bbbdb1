"""Integration (DESIGN §4 step 8): the velocity the step applies meets every velocity row, and
the residual reported is the one of that velocity (issue 11 item 7: RK4 on a towing chain applied
an averaged velocity whose towing residual was 2.1e-2 while 3.8e-16 was reported)."""

from __future__ import annotations

import numpy as np
import pytest

import formation_env
from formation_env.errors import ConfigError
from formation_env.law import (
    DistanceConstraint,
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    StaticTarget,
    TowingConstraint,
    VehicleSpec,
    law_step,
)


def _towing(integrator):
    n, bar = 4, 0.7
    hol = tuple(DistanceConstraint(i - 1, i, bar) for i in range(1, n))
    tow = tuple(TowingConstraint(i, i - 1) for i in range(1, n))
    goal = GoalAttraction(
        1.0, StaticTarget(np.array([5.0, 3.0])), np.zeros((n, 2)), weights=np.array([1.0, 0, 0, 0])
    )
    model = FormationModel(
        np.ones(n), (goal,), hol, tow, VehicleSpec.uniform(n, v_max=1.0), LawParams(dt=0.05, integrator=integrator)
    )
    pos = np.array([[[0.0, 0.0], [-0.7, 0.0], [-1.4, 0.0], [-2.1, 0.0]]])
    return model, LawState.at_rest(pos), tow


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_applied_velocity_meets_the_towing_rows_and_is_reported(integrator):
    model, state, tow = _towing(integrator)
    for _ in range(80):
        prev = state
        state, info = law_step(model, state)
        rows = np.concatenate([c.rows(prev.pos, prev.heading) for c in tow], axis=1)
        hol = np.concatenate([c.jacobian(prev.pos) for c in model.holonomic], axis=1)
        v = info.vel.reshape(1, -1)
        true = max(
            np.abs(np.einsum("bkn,bn->bk", rows, v)).max(), np.abs(np.einsum("bkn,bn->bk", hol, v)).max()
        )
        assert true <= 1e-12
        assert info.velocity_residual[0] >= true - 1e-15  # what is reported is what was applied
        assert info.holonomic_residual[0] <= 1e-10
    assert np.linalg.norm(state.pos[0, 0] - [5.0, 3.0]) < np.linalg.norm([5.0, 3.0])


def test_rk4_with_vehicles_is_a_config_error_naming_the_robots():
    with pytest.raises(ConfigError, match=r"law\.integrator: 'rk4'.*robot 0 \(unicycle\)"):
        formation_env.parallel_env("unicycle_line", overrides={"law.integrator": "rk4"})
