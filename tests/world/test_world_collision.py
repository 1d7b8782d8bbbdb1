"""Continuous collision (DESIGN §4 step 9): no tunnelling, exact rigid groups, moving obstacles."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.law import (
    DistanceConstraint,
    FormationModel,
    PinConstraint,
    RigidConstraint,
    stack_holonomic,
)
from formation_env.world import (
    BoxObstacle,
    CircleObstacle,
    ConstantVelocity,
    PolygonObstacle,
    SegmentObstacle,
    WaypointPath,
    World,
)

from .conftest import obstacle_course

CLEAR_TOL = -1e-9


def _spawn(
    world: World, rng: np.random.Generator, lo: float, hi: float, min_clear: float = 0.01
) -> np.ndarray:
    pos = rng.uniform(lo, hi, (world.num_envs, world.num_robots, 2))
    for _ in range(100):
        bad = world.clearance(pos, 0.0) < min_clear
        if not bad.any():
            world.check_spawn(pos)
            return pos
        pos[bad] = rng.uniform(lo, hi, (int(bad.sum()), 2))
    raise AssertionError("could not spawn")


def _crosses(world: World, a: np.ndarray, b: np.ndarray, samples: int = 64) -> np.ndarray:
    """(B, N) the straight path a → b passes through an obstacle (sampled), for tunnelling counts."""
    hit = np.zeros(a.shape[:2], dtype=bool)
    for s in np.linspace(0.0, 1.0, samples):
        hit |= world.clearance(a + s * (b - a), 0.0, backend="fast") < 0
    return hit


@pytest.mark.parametrize("backend, steps", [("fast", 200), ("pymunk", 200)])
def test_no_tunnelling_at_50_radii_per_step(backend: str, steps: int) -> None:
    """50 envs × 4 robots, random directions at up to 50 robot radii per step, thin walls and
    tiny polygons: clearance ≥ −1e-9 for every robot after every step (10⁴ env-steps on the fast path)."""
    radius = np.array([0.05, 0.03, 0.08, 0.02])
    world = World(obstacle_course(), radius, 50, backend=backend)
    rng = np.random.default_rng(11)
    pos = _spawn(world, rng, -3.8, 3.8)
    groups = np.arange(4)
    worst, hits, tunnels, moved = np.inf, 0, 0, 0.0
    for step in range(steps):
        speed = rng.uniform(0.0, 50.0, (50, 4)) * radius
        ang = rng.uniform(0.0, 2 * np.pi, (50, 4))
        target = pos + speed[..., None] * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
        if step % 10 == 0:
            tunnels += int(
                (_crosses(world, pos, target) & (world.clearance(target, 0.0) > 0)).sum()
            )
        res = world.resolve(pos, target, 0.0, 0.0, groups)
        moved += float(np.mean(np.linalg.norm(res.pos - pos, axis=-1)))
        pos = res.pos
        worst = min(worst, float(world.clearance(pos, 0.0, backend="fast").min()))
        if step % 20 == 0:  # and once in a while by pymunk's own point queries
            worst = min(worst, float(world.clearance(pos, 0.0, backend="pymunk").min()))
        hits += int(res.collided.sum())
        assert not res.crushed.any()
    assert worst >= CLEAR_TOL
    # the test has teeth: straight moves would have jumped through walls, and robots did move
    assert tunnels > 0.02 * steps * 200 / 10
    assert hits > 0.1 * steps * 200
    assert moved / steps > 0.3


def test_stop_at_contact_keeps_the_skin() -> None:
    world = World([SegmentObstacle([1.0, -1.0], [1.0, 1.0], thickness=0.0)], [0.1], 2, skin=1e-5)
    old = np.array([[[0.0, 0.0]], [[0.0, 0.3]]])
    new = np.array([[[5.0, 0.0]], [[5.0, 0.3 + 5 * 0.2]]])  # straight on, and at an angle
    res = world.resolve(old, new, 0.0, 0.0, [0])
    assert res.collided.all() and np.all(res.obstacle == 0)
    np.testing.assert_allclose(res.pos[:, 0, 0], 1.0 - 0.1 - 1e-5, atol=1e-12)
    np.testing.assert_allclose(res.fraction[0, 0], (1.0 - 0.1 - 1e-5) / 5.0, atol=1e-12)
    np.testing.assert_allclose(world.clearance(res.pos, 0.0), 1e-5, atol=1e-12)


def test_pressing_into_a_wall_never_creeps_and_leaving_is_free() -> None:
    world = World([BoxObstacle([1.5, 0.0], [1.0, 2.0])], [0.2], 1)
    pos = np.array([[[0.0, 0.0]]])
    for step in range(300):
        push = np.array([[[0.5, 0.02 * np.sin(step)]]])  # into the wall, slightly sideways
        res = world.resolve(pos, pos + push, 0.0, 0.0, [0])
        pos = res.pos
        assert world.clearance(pos, 0.0)[0, 0] >= 0.5 * world.skin - 1e-15
    assert res.collided[0, 0] and res.fraction[0, 0] == 0.0
    away = world.resolve(pos, pos + np.array([[[-0.3, 0.1]]]), 0.0, 0.0, [0])
    assert not away.collided.any() and away.fraction[0, 0] == 1.0
    along = world.resolve(
        pos, pos + np.array([[[0.0, 0.4]]]), 0.0, 0.0, [0]
    )  # sliding along the face
    assert along.fraction[0, 0] == 1.0 and world.clearance(along.pos, 0.0)[0, 0] > 0


def _rigid_team() -> tuple[FormationModel, np.ndarray]:
    shape = np.array([[0.0, 0.0], [0.3, 0.0], [0.15, 0.25], [0.0, 0.0], [0.4, 0.0]])
    model = FormationModel(
        mass=np.array([1.0, 2.0, 1.0, 1.0, 0.5]),
        holonomic=(RigidConstraint.from_positions(shape[:3]), DistanceConstraint(3, 4, 0.4)),
    )
    return model, shape


def _rotation(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _place_groups(rng: np.random.Generator, shape: np.ndarray, b: int) -> np.ndarray:
    pos = np.zeros((b, 5, 2))
    for idx in ([0, 1, 2], [3, 4]):
        local = shape[idx] - shape[idx].mean(axis=0)
        pos[:, idx] = np.einsum("bij,nj->bni", _rotation(rng.uniform(0, 2 * np.pi, b)), local)
        pos[:, idx] += rng.uniform(-3.5, 3.5, (b, 1, 2))
    return pos


def test_rigid_groups_stop_together_and_stay_exact() -> None:
    model, shape = _rigid_team()
    radius = np.array([0.05, 0.05, 0.05, 0.04, 0.04])
    b = 40
    world = World(obstacle_course(), radius, b)
    rng = np.random.default_rng(12)
    pos = _place_groups(rng, shape, b)
    for _ in range(100):
        bad = np.any(world.clearance(pos, 0.0) < 0.01, axis=1)
        if not bad.any():
            break
        pos[bad] = _place_groups(rng, shape, b)[bad]
    worst_res, worst_clear, one_member_hits = 0.0, np.inf, 0
    for _ in range(150):
        target = pos.copy()
        for idx in ([0, 1, 2], [3, 4]):
            centre = pos[:, idx].mean(axis=1, keepdims=True)
            turn = _rotation(rng.uniform(-0.6, 0.6, b))
            shift = rng.uniform(0, 2.5, (b, 1)) * np.stack(
                [np.cos(th := rng.uniform(0, 2 * np.pi, b)), np.sin(th)], -1
            )
            target[:, idx] = (
                np.einsum("bij,bnj->bni", turn, pos[:, idx] - centre) + centre + shift[:, None]
            )
        res = world.resolve(pos, target, 0.0, 0.0, model.groups, model.project)
        pos = res.pos
        c, _ = stack_holonomic(model.holonomic, pos)
        worst_res = max(worst_res, float(np.abs(c).max()))
        worst_clear = min(worst_clear, float(world.clearance(pos, 0.0).min()))
        for idx in ([0, 1, 2], [3, 4]):
            frac = res.fraction[:, idx]
            assert np.all(frac == frac[:, :1])  # one fraction per group
            hit = res.collided[:, idx]
            one_member_hits += int(np.sum(hit.any(axis=1) & ~hit.all(axis=1) & (frac[:, 0] > 0)))
    assert worst_res <= 1e-9
    assert worst_clear >= CLEAR_TOL
    assert one_member_hits > 100  # partial stops with re-projection really happened


def test_stopped_group_projection_that_would_touch_is_shrunk() -> None:
    """A bar turning about its centre, one end stopped by a wall: re-projected, never inside."""
    model = FormationModel(mass=np.ones(2), holonomic=(DistanceConstraint(0, 1, 1.0),))
    world = World([SegmentObstacle([0.6, -2.0], [0.6, 2.0], thickness=0.0)], [0.05, 0.05], 1)
    pos = np.array([[[-0.5, 0.0], [0.5, 0.0]]])
    a = 1.2
    target = np.array(
        [[[-0.5 * np.cos(a), -0.5 * np.sin(a)], [0.5 * np.cos(a), 0.5 * np.sin(a)]]]
    ) + [0.4, 0.0]
    res = world.resolve(pos, target, 0.0, 0.0, model.groups, model.project)
    assert res.collided[0, 1] and not res.collided[0, 0]
    assert 0 < res.fraction[0, 0] == res.fraction[0, 1] < 1
    np.testing.assert_allclose(np.linalg.norm(res.pos[0, 1] - res.pos[0, 0]), 1.0, atol=1e-10)
    assert world.clearance(res.pos, 0.0).min() >= 0.0


def test_resolve_backends_agree() -> None:
    obstacles = [
        *obstacle_course(),
        BoxObstacle([0.0, 0.0], [0.3, 0.2], motion=ConstantVelocity([0.7, -0.4])),
    ]
    radius = np.array([0.06, 0.04, 0.1])
    fast = World(obstacles, radius, 30, backend="fast")
    slow = World(obstacles, radius, 30, backend="pymunk")
    rng = np.random.default_rng(13)
    pos = _spawn(fast, rng, -3.5, 3.5)
    t = 0.0
    for _ in range(25):
        target = pos + rng.normal(0.0, 0.8, pos.shape)
        a = fast.resolve(pos, target, t, t + 0.5, [0, 1, 2])
        b = slow.resolve(pos, target, t, t + 0.5, [0, 1, 2])
        np.testing.assert_allclose(a.pos, b.pos, atol=1e-9)
        np.testing.assert_array_equal(a.collided, b.collided)
        np.testing.assert_array_equal(a.obstacle, b.obstacle)
        np.testing.assert_allclose(a.fraction, b.fraction, atol=1e-9)
        pos, t = a.pos, t + 0.5


# ----------------------------------------------------------------------------- moving obstacles


@pytest.mark.parametrize("speed", [0.3, 2.5, 25.0])  # per step: 1.5, 12.5 and 125 robot radii
def test_moving_box_never_penetrates_a_robot_at_rest(speed: float) -> None:
    box = BoxObstacle([-3.0, 0.0], [0.4, 0.6], motion=ConstantVelocity([speed / 0.1, 0.0]))
    world = World([box], [0.2], 3)
    pos = np.array([[[0.0, 0.0]], [[0.0, 0.25]], [[0.0, 0.49]]])  # head on, off centre, grazing
    t, start = 0.0, pos.copy()
    touched = np.zeros(3, dtype=bool)
    for _ in range(int(12 / speed) + 3):
        res = world.resolve(pos, pos, t, t + 0.1, [0])
        t += 0.1
        pos = res.pos
        assert world.clearance(pos, t).min() >= CLEAR_TOL
        assert not res.crushed.any()
        touched |= res.collided[:, 0]
        assert np.array_equal(res.collided, res.pushed)  # at rest: every contact is a push
    assert touched.all()
    moved = pos[:, 0] - start[:, 0]
    assert np.all(moved[:, 0] > 0.5)  # pushed along the box's motion (or run over, then behind it)


def test_a_pushed_robot_rides_in_front_of_the_box() -> None:
    box = BoxObstacle([-2.0, 0.0], [0.4, 0.6], motion=ConstantVelocity([5.0, 0.0]))
    world = World([box], [0.1], 1)
    pos, t = np.array([[[0.0, 0.05]]]), 0.0
    for _ in range(8):
        res = world.resolve(pos, pos, t, t + 0.1, [0])
        pos, t = res.pos, t + 0.1
    # the box front is at x = −2 + 5 t + 0.2; the robot sits one radius plus the skin ahead
    np.testing.assert_allclose(pos[0, 0], [-2.0 + 5 * t + 0.2 + 0.1 + world.skin, 0.05], atol=1e-9)
    assert res.pushed[0, 0] and res.obstacle[0, 0] == 0


def test_fast_thin_moving_wall_and_moving_robots_never_penetrate() -> None:
    """A zero-thickness wall shuttling at 40 length units/s (2 per step) through moving robots."""
    wall = SegmentObstacle(
        [-1.5, -3.0],
        [1.5, -3.0],
        thickness=0.0,
        motion=WaypointPath([[0.0, 3.0]], speed=40.0, loop=True),
    )
    radius = np.array([0.05, 0.03, 0.02])
    world = World([wall], radius, 30)
    rng = np.random.default_rng(14)
    pos = rng.uniform(-1.0, 1.0, (30, 3, 2))
    t = np.zeros(30)
    pushes = 0
    for _ in range(300):
        target = pos + rng.uniform(-1, 1, pos.shape) * rng.uniform(0, 1, (30, 3, 1))
        res = world.resolve(pos, target, t, t + 0.05, np.arange(3))
        pos, t = res.pos, t + 0.05
        assert world.clearance(pos, t).min() >= CLEAR_TOL
        assert not res.crushed.any()
        pushes += int(res.pushed.sum())
    assert pushes > 10


def test_moving_box_pushes_a_rigid_group_rigidly() -> None:
    model, shape = _rigid_team()
    box = BoxObstacle([-2.0, 0.1], [0.3, 1.0], motion=ConstantVelocity([3.0, 0.0]))
    world = World([box], np.full(5, 0.05), 1)
    pos = np.concatenate([shape[:3], shape[3:] + [0.0, 2.0]])[None]  # the bar out of the way
    t = 0.0
    for _ in range(15):
        res = world.resolve(pos, pos, t, t + 0.1, model.groups, model.project)
        pos, t = res.pos, t + 0.1
        c, _ = stack_holonomic(model.holonomic, pos)
        assert np.abs(c).max() <= 1e-9
        assert world.clearance(pos, t).min() >= CLEAR_TOL
    assert res.pushed[0, :3].all() and not res.pushed[0, 3:].any()
    np.testing.assert_allclose(pos[0, 3:], shape[3:] + [0.0, 2.0])  # untouched group


def test_a_robot_pushed_into_a_wall_is_squeezed_out_or_crushed() -> None:
    """Box pushing a robot into a wall: the robot cannot go forward; it leaves sideways (a push
    along the wall) or, where that is further than the box travels, it is crushed. Either way
    it is never pushed through the wall and never ends inside anything."""
    for speed, width in ((5.0, 0.6), (1.0, 2.0)):
        box = BoxObstacle([-2.0, 0.0], [0.4, width], motion=ConstantVelocity([speed, 0.0]))
        wall = SegmentObstacle([1.0, -3.0], [1.0, 3.0], thickness=0.1)
        world = World([box, wall], [0.1], 1)
        pos, t, crushed = np.array([[[0.0, 0.05]]]), 0.0, False
        for _ in range(int(40 / speed)):
            res = world.resolve(pos, pos, t, t + 0.1, [0])
            pos, t = res.pos, t + 0.1
            assert world.clearance(pos, t).min() >= CLEAR_TOL
            assert pos[0, 0, 0] < 0.95 - 0.1 + 1e-9  # never pushed through the wall
            crushed |= bool(res.crushed[0, 0])
        # the narrow, fast box squeezes it out sideways; the wide, slow one crushes it, and it
        # leaves the box by the shortest way: backwards, the box passing over it
        assert crushed == (width > 1.0)
        if crushed:
            assert pos[0, 0, 0] < -2.0 + speed * t - 0.2
        else:
            assert abs(pos[0, 0, 1]) > 0.5 * width


def test_a_pinned_robot_is_reported_crushed() -> None:
    """The box cannot stop and the pin cannot give: the robot is crushed, and it leaves the box
    by the shortest way out (breaking its pin) rather than stay inside it."""
    model = FormationModel(mass=np.ones(1), holonomic=(PinConstraint(0, np.array([0.0, 0.0])),))
    box = BoxObstacle([-2.0, 0.0], [0.4, 0.6], motion=ConstantVelocity([5.0, 0.0]))
    world = World([box], [0.1], 1)
    pos, t, crushed = np.zeros((1, 1, 2)), 0.0, []
    for _ in range(10):
        res = world.resolve(pos, pos, t, t + 0.1, model.groups, model.project)
        pos, t = res.pos, t + 0.1
        crushed.append(bool(res.crushed[0, 0]))
        assert world.clearance(pos, t)[0, 0] >= 0.5 * world.skin - 1e-12  # never inside
        if res.crushed[0, 0]:
            assert res.collided[0, 0] and not res.pushed[0, 0]
            assert np.linalg.norm(pos[0, 0]) > 0.1  # the pin gave way, not the box
        elif not any(crushed):
            np.testing.assert_allclose(pos[0, 0], [0.0, 0.0], atol=1e-12)  # the pin holds
    assert any(crushed) and not crushed[0]


def test_no_obstacles_and_static_robots() -> None:
    world = World([], [0.1, 0.1], 2)
    old = np.zeros((2, 2, 2))
    res = world.resolve(old, old + 1.0, 0.0, 1.0, [0, 0])
    np.testing.assert_array_equal(res.pos, old + 1.0)
    assert not res.collided.any() and np.all(res.fraction == 1.0)
    world = World(
        [CircleObstacle([5, 5], 0.5), PolygonObstacle([[0, 3], [1, 3], [0.5, 4]])], [0.1], 2
    )
    still = np.zeros((2, 1, 2))
    res = world.resolve(still, still, 0.0, 1.0, [0])
    np.testing.assert_array_equal(res.pos, still)
    assert not res.collided.any()


@pytest.mark.parametrize("backend", ["fast", "pymunk"])
def test_a_moving_wall_cannot_pass_over_a_robot_stopped_by_a_static_one(backend: str) -> None:
    """The robot stops at a static wall early in the step; a thin wall moving down then sweeps
    over where it stopped. It must be carried in front of the moving wall, not passed through."""
    static = SegmentObstacle([0.5, -0.3], [0.5, 0.3], thickness=0.0)
    moving = SegmentObstacle(
        [-1.0, 1.0], [1.0, 1.0], thickness=0.0, motion=ConstantVelocity([0.0, -2.0])
    )
    world = World([static, moving], [0.1], 1, backend=backend)
    res = world.resolve(np.zeros((1, 1, 2)), np.array([[[2.0, 0.0]]]), 0.0, 1.0, [0])
    assert res.collided[0, 0] and res.pushed[0, 0] and res.obstacle[0, 0] == 1
    np.testing.assert_allclose(
        res.pos[0, 0], [0.4 - world.skin, -1.0 - 0.1 - world.skin], atol=1e-9
    )
    assert world.clearance(res.pos, 1.0).min() >= CLEAR_TOL
