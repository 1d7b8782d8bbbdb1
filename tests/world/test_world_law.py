"""The world feeding the law: geometry_fn in law_step, then resolve, over a short rollout."""

from __future__ import annotations

import numpy as np

from formation_env.law import (
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    ObstacleRepulsion,
    RigidConstraint,
    StaticTarget,
    law_step,
    stack_holonomic,
)
from formation_env.world import ArenaWalls, BoxObstacle, CircleObstacle, ConstantVelocity, World


def test_rigid_team_through_obstacles_with_law_and_resolve() -> None:
    shape = np.array([[0.0, 0.0], [0.5, 0.0], [0.25, 0.4]])
    radius = np.full(3, 0.1)
    model = FormationModel(
        mass=np.ones(3),
        fields=(
            GoalAttraction(
                1.0,
                StaticTarget(np.array([4.0, 0.0])),
                shape - shape.mean(axis=0),
                huber_radius=1.0,
            ),
            ObstacleRepulsion(eta=0.05, d0=0.5, radius=radius),
        ),
        holonomic=(RigidConstraint.from_positions(shape),),
        params=LawParams(dt=0.2, tau=0.3),
    )
    world = World(
        [
            ArenaWalls([-5, -3, 6, 3], thickness=0.2),
            CircleObstacle([1.5, 0.3], 0.4),
            BoxObstacle([2.5, -0.8], [0.3, 0.8], motion=ConstantVelocity([0.0, 0.3])),
        ],
        radius,
        8,
    )
    rng = np.random.default_rng(31)
    start = np.broadcast_to(shape - shape.mean(axis=0) + [-3.0, 0.0], (8, 3, 2)) + rng.normal(
        0, 0.3, (8, 1, 2)
    )
    world.check_spawn(start)
    state = LawState.at_rest(start)
    geo = world.geometry_fn(0.5)
    collisions = 0
    for _ in range(60):
        new, info = law_step(model, state, geometry_fn=geo)
        res = world.resolve(state.pos, new.pos, state.t, new.t, model.groups, model.project)
        collisions += int(res.collided.sum())
        state = LawState(res.pos, new.heading, new.t, (res.pos - state.pos) / model.params.dt)
        assert world.clearance(state.pos, state.t).min() >= -1e-9
        c, _ = stack_holonomic(model.holonomic, state.pos)
        assert np.abs(c).max() <= 1e-9
        assert np.all(np.isfinite(info.h))
    centroid = state.pos.mean(axis=1)
    np.testing.assert_allclose(centroid, np.broadcast_to([4.0, 0.0], centroid.shape), atol=0.05)
    assert collisions > 0  # some teams met an obstacle on the way, and still arrived intact
