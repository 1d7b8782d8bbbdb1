"""Vehicle kinematics (DESIGN §4 step 7): a car's applied (v, ω) never turns tighter than its
minimum radius L / tan δ_max (issue 11 item 6: the turn was capped with the previous step's speed,
so a car at rest turned at ω = 2.28 with |v| = 0.068, a 0.03 m radius against 0.44 m)."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.law import (
    CAR,
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    StaticTarget,
    VehicleSpec,
    law_step,
)

STEER, BASE = 0.6, 0.3


def _car(goal, omega_max=5.0, b=1):
    veh = VehicleSpec.uniform(1, CAR, v_max=1.0, omega_max=omega_max, steer_max=STEER, wheelbase=BASE)
    g = GoalAttraction(1.0, StaticTarget(np.asarray(goal, float)), np.zeros((1, 2)))
    return FormationModel(np.ones(1), (g,), vehicles=veh, params=LawParams(dt=0.05))


def _bound_holds(info):
    v = np.linalg.norm(info.vel, axis=-1)
    return np.all(np.abs(info.omega) <= v * np.tan(STEER) / BASE * (1 + 1e-9) + 1e-12)


def test_a_car_at_rest_turns_no_tighter_than_its_minimum_radius():
    model = _car([0.0, 0.3])
    state = LawState.at_rest(np.zeros((1, 1, 2)), np.array([[0.3]]))
    _, info = law_step(model, state)
    assert _bound_holds(info)
    assert abs(info.omega[0, 0]) > 0  # it does turn, as far as its speed allows


@pytest.mark.parametrize("seed", range(4))
def test_random_cars_keep_the_bound_every_step(seed):
    rng = np.random.default_rng(seed)
    b = 16
    model = _car(rng.uniform(-3, 3, 2))
    state = LawState.at_rest(rng.uniform(-2, 2, (b, 1, 2)), rng.uniform(-np.pi, np.pi, (b, 1)))
    for _ in range(60):
        state, info = law_step(model, state)
        assert _bound_holds(info)
        side = -np.sin(state.heading) * info.vel[..., 0] + np.cos(state.heading) * info.vel[..., 1]
        assert np.max(np.abs(side)) <= 1e-9


def test_a_car_gets_to_a_goal_ahead_of_it():
    model = _car([4.0, 1.5])
    state = LawState.at_rest(np.zeros((1, 1, 2)), np.array([[0.0]]))
    for _ in range(400):
        state, _ = law_step(model, state)
    assert np.linalg.norm(state.pos[0, 0] - [4.0, 1.5]) < 0.1
