"""Robots are solid (DESIGN §4 step 9, rule 4 of ``World.resolve``): robot–robot continuous
collision, slides, groups, pushes through robots, and the three paths (numpy reference,
compiled kernels, pymunk) against each other."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formation_env import _jit
from formation_env.errors import ShapeError
from formation_env.law import (
    DistanceConstraint,
    FormationModel,
    PinConstraint,
    RigidConstraint,
    stack_holonomic,
)
from formation_env.world import (
    ArenaWalls,
    BoxObstacle,
    CircleObstacle,
    ConstantVelocity,
    SegmentObstacle,
    WaypointPath,
    World,
    contacts,
)
from formation_env.world import _contact_kernels as ck

SKIN = 1e-5


def _pair_gaps(pos: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(B, N, N) centre distance − (r_i + r_j), inf on the diagonal."""
    n = pos.shape[1]
    gap = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) - (radius[:, None] + radius)
    gap[:, np.arange(n), np.arange(n)] = np.inf
    return gap


def _min_gap_along(old: np.ndarray, new: np.ndarray, radius: np.ndarray, samples=200) -> float:
    """Smallest pair gap over straight-line interpolations old → new (sampled)."""
    return min(
        float(_pair_gaps(old + s * (new - old), radius).min()) for s in np.linspace(0, 1, samples)
    )


def _reference(monkeypatch: pytest.MonkeyPatch, fn):
    monkeypatch.setattr(_jit, "_enabled", False)
    try:
        return fn()
    finally:
        monkeypatch.setattr(_jit, "_enabled", True)


# ----------------------------------------------------------------------------- pairs


@pytest.mark.parametrize("mode", ["stop", "slide"])
@pytest.mark.parametrize("backend", ["fast", "pymunk"])
def test_head_on_pair_at_50_radii_per_step_stops_at_contact(mode: str, backend: str) -> None:
    r = np.array([0.1, 0.05])
    world = World([], r, 1, robot_contact=mode, backend=backend)
    old = np.array([[[0.0, 0.0], [1.0, 0.0]]])
    new = old + np.array([[[5.0, 0.0], [-2.5, 0.0]]])  # 50 radii of robot 0, 50 of robot 1
    # without contacts the robots would swap places (tunnel through each other)
    free = World([], r, 1, robot_contact="off").resolve(old, new, 0.0, 0.0, [0, 1])
    assert _min_gap_along(old, free.pos, r) < -0.1
    res = world.resolve(old, new, 0.0, 0.0, [0, 1])
    gap = _pair_gaps(res.pos, r)[0, 0, 1]
    np.testing.assert_allclose(gap, SKIN, atol=1e-12)  # stopped one skin apart
    # both moved the same fraction of their (head-on) paths: none left to slide
    t_hit = (1.0 - 0.15 - SKIN) / 7.5
    np.testing.assert_allclose(res.fraction[0], [t_hit, t_hit], atol=1e-12)
    np.testing.assert_array_equal(res.contacts, [[1, 1]])
    assert _min_gap_along(old, res.pos, r) >= -1e-12


@pytest.mark.parametrize("backend", ["fast", "pymunk"])
def test_glancing_pair_stops_or_slides_along_the_tangent(backend: str) -> None:
    r = np.array([0.1, 0.1])
    old = np.array([[[0.0, 0.0], [2.0, 0.0]]])
    new = old + np.array([[[4.0, 0.15], [0.0, 0.0]]])  # robot 1 stands; robot 0 grazes it
    stop = World([], r, 1, robot_contact="stop", backend=backend).resolve(old, new, 0, 0, [0, 1])
    slide = World([], r, 1, robot_contact="slide", backend=backend).resolve(old, new, 0, 0, [0, 1])
    for res in (stop, slide):
        assert _pair_gaps(res.pos, r).min() >= 0.5 * SKIN
        np.testing.assert_array_equal(res.pos[0, 1], old[0, 1])  # the standing robot stays
        np.testing.assert_array_equal(res.contacts, [[1, 1]])
    t_hit = stop.fraction[0, 0]
    assert 0.3 < t_hit < 0.5 and stop.fraction[0, 1] == 1.0
    np.testing.assert_allclose(stop.pos[0, 0], old[0, 0] + t_hit * (new - old)[0, 0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(stop.pos[0, 0] - old[0, 1]), 0.2 + SKIN, atol=1e-12)
    # sliding: from the contact point along the tangent with the remaining tangential motion
    contact = stop.pos[0, 0]
    normal = (old[0, 1] - contact) / np.linalg.norm(old[0, 1] - contact)
    v = (new - old)[0, 0]
    tangent = v - np.dot(v, normal) * normal
    np.testing.assert_allclose(slide.pos[0, 0], contact + (1 - t_hit) * tangent, atol=1e-9)
    assert slide.fraction[0, 0] == 1.0
    # it goes on around the standing robot instead of freezing at the contact
    assert np.linalg.norm(slide.pos[0, 0] - contact) > 0.5 and slide.pos[0, 0, 0] > contact[0]


def test_a_robot_at_50_radii_per_step_never_passes_through_a_line_of_robots() -> None:
    n = 12
    r = np.full(n, 0.05)
    pos = np.zeros((1, n, 2))
    pos[0, 1:, 0] = 1.0
    pos[0, 1:, 1] = np.linspace(-0.55, 0.55, n - 1)  # a wall of robots, gaps < one diameter
    for mode in ("stop", "slide"):
        world = World([], r, 1, robot_contact=mode)
        new = pos.copy()
        new[0, 0] = [2.5, 0.02]  # 50 radii, straight through the line
        res = world.resolve(pos, new, 0.0, 0.0, np.arange(n))
        assert res.pos[0, 0, 0] < 1.0 - 0.05  # stopped (or slid) in front of the line
        assert _pair_gaps(res.pos, r).min() >= 0.5 * SKIN
        assert res.contacts[0, 0] >= 1


def test_a_slide_is_swept_against_obstacles_too() -> None:
    """A robot brushing past another slides along the tangent into a wall: it stops there."""
    wall = SegmentObstacle([0.0, -0.2], [4.0, -0.2], thickness=0.0)  # where the slide goes
    world = World([wall], [0.1, 0.1], 1)
    old = np.array([[[0.0, 0.0], [1.0, 0.05]]])
    new = np.array([[[3.0, 0.1], [1.0, 0.05]]])
    res = world.resolve(old, new, 0.0, 0.0, [0, 1])
    assert world.clearance(res.pos, 0.0).min() >= 0.5 * SKIN
    assert res.collided[0, 0] and res.obstacle[0, 0] == 0
    assert res.fraction[0, 0] < 1.0 and res.contacts[0, 0] == 1


# ----------------------------------------------------------------------------- groups


def _triangle_team():
    shape = np.array([[0.0, 0.0], [0.4, 0.0], [0.2, 0.35]])
    model = FormationModel(mass=np.ones(4), holonomic=(RigidConstraint.from_positions(shape),))
    return model, shape


@pytest.mark.parametrize("mode", ["stop", "slide"])
def test_a_group_hitting_a_free_robot_stops_together_and_stays_exact(mode: str) -> None:
    model, shape = _triangle_team()
    r = np.full(4, 0.08)
    world = World([], r, 1, robot_contact=mode)
    free = np.array([False, False, False, True])
    old = np.concatenate([shape, [[1.5, 0.2]]])[None]
    turn = 0.5  # translate by 3 m (37 radii) while turning: the projected path is curved
    c, s = np.cos(turn), np.sin(turn)
    centre = shape.mean(axis=0)
    moved = (shape - centre) @ np.array([[c, s], [-s, c]]) + centre + [3.0, 0.1]
    new = np.concatenate([moved, [[1.5, 0.2]]])[None]
    res = world.resolve(old, new, 0.0, 0.0, model.groups, model.project, free=free)
    frac = res.fraction[0, :3]
    assert np.all(frac == frac[0]) and 0.0 < frac[0] < 1.0  # one fraction for the group
    assert np.abs(stack_holonomic(model.holonomic, res.pos)[0]).max() <= 1e-9
    assert _pair_gaps(res.pos, r).min() >= 0.0
    assert res.contacts[0, 3] >= 1 and res.contacts[0, :3].sum() >= 1
    np.testing.assert_array_equal(res.pos[0, 3], old[0, 3])  # the free robot stood still


def test_a_pinned_robot_never_slides() -> None:
    model = FormationModel(mass=np.ones(2), holonomic=(PinConstraint(1, np.array([1.0, 0.0])),))
    world = World([], [0.1, 0.1], 1)
    old = np.array([[[0.0, 0.0], [1.0, 0.0]]])
    new = np.array([[[2.0, 0.05], [1.0, 0.0]]])
    free = np.array([True, False])
    res = world.resolve(old, new, 0.0, 0.0, model.groups, model.project, free=free)
    np.testing.assert_allclose(res.pos[0, 1], [1.0, 0.0], atol=1e-12)
    assert _pair_gaps(res.pos, np.array([0.1, 0.1])).min() >= 0.5 * SKIN


# ----------------------------------------------------------------------------- pushes


def test_a_box_driven_into_free_robots_pushes_them_all() -> None:
    """The box reaches robot 0, which bulldozes robot 1 in front of it: both ride ahead."""
    box = BoxObstacle([-1.0, 0.0], [0.4, 0.6], motion=ConstantVelocity([2.0, 0.0]))
    r = np.array([0.1, 0.1, 0.1])
    world = World([box], r, 1)
    pos = np.array([[[0.0, 0.0], [0.21, 0.03], [3.0, 2.0]]])
    t = 0.0
    for _ in range(20):
        res = world.resolve(pos, pos, t, t + 0.1, [0, 1, 2])
        pos, t = res.pos, t + 0.1
        assert world.clearance(pos, t).min() >= 0.5 * SKIN - 1e-12
        assert _pair_gaps(pos, r).min() >= 0.0
        assert not res.crushed.any()
    front = -1.0 + 2.0 * t + 0.2
    np.testing.assert_allclose(pos[0, 0, 0], front + 0.1 + SKIN, atol=1e-9)  # riding the box
    assert pos[0, 1, 0] > pos[0, 0, 0] + 0.15  # pushed ahead of robot 0, not run over
    np.testing.assert_array_equal(pos[0, 2], [3.0, 2.0])


def test_a_box_driven_onto_a_pinned_robot_in_a_crowd_crushes_it_and_nobody_overlaps() -> None:
    model = FormationModel(mass=np.ones(4), holonomic=(PinConstraint(0, np.array([0.0, 0.0])),))
    box = BoxObstacle([-2.0, 0.0], [0.6, 0.8], motion=ConstantVelocity([3.0, 0.0]))
    r = np.full(4, 0.1)
    world = World([box, CircleObstacle([0.0, 1.0], 0.3)], r, 1)
    pos = np.array([[[0.0, 0.0], [0.25, 0.05], [0.0, -0.25], [0.3, -0.3]]])
    free = np.array([False, True, True, True])
    t, crushed = 0.0, 0
    for _ in range(25):
        res = world.resolve(pos, pos, t, t + 0.1, model.groups, model.project, free=free)
        pos, t = res.pos, t + 0.1
        crushed += int(res.crushed[0, 0])
        assert world.clearance(pos, t).min() >= -SKIN
        assert _pair_gaps(pos, r).min() >= -SKIN
    assert crushed > 0


# ----------------------------------------------------------------------------- properties


def _spawn_apart(rng, n, radius, lo, hi, world, groups_chain):
    """Random starts outside the obstacles, robots apart; chained robots at their bar length."""
    pos = np.zeros((1, n, 2))
    for _ in range(500):
        k = 0
        for k in range(n):
            for _ in range(200):
                p = rng.uniform(lo, hi, 2)
                if groups_chain[k] is not None:
                    a = rng.uniform(0, 2 * np.pi)
                    p = pos[0, groups_chain[k]] + 0.5 * np.array([np.cos(a), np.sin(a)])
                gap = np.linalg.norm(pos[0, :k] - p, axis=1) - radius[:k] - radius[k]
                trial = pos.copy()
                trial[0, k] = p
                if np.all(gap > 0.02) and world.clearance(trial, 0.0)[0, k] > 0.02:
                    pos[0, k] = p
                    break
            else:
                break
        else:
            return pos
    raise AssertionError("could not spawn")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 9),
    speed=st.floats(0.0, 50.0),
    extreme=st.booleans(),
    chains=st.integers(0, 2),
    mode=st.sampled_from(["stop", "slide"]),
    moving=st.booleans(),
)
def test_property_robots_never_overlap_and_never_enter_obstacles(
    seed, n, speed, extreme, chains, mode, moving
) -> None:
    """Any speed up to 50 radii per step, groups (bars) and free robots, random or extreme
    (±1 per axis, all at full speed) motions: after every step every pair's centre distance
    is ≥ r_i + r_j − skin and every clearance ≥ −skin."""
    rng = np.random.default_rng(seed)
    radius = rng.uniform(0.05, 0.15, n)
    obstacles = [
        ArenaWalls([-2.5, -2.5, 2.5, 2.5], thickness=0.1),
        CircleObstacle([0.0, 0.0], 0.3),
        SegmentObstacle([-1.5, 1.0], [0.5, 1.6], thickness=0.0),
    ]
    if moving:
        obstacles.append(
            BoxObstacle([-1.5, -1.5], [0.5, 0.3], motion=WaypointPath([[1.5, -1.0]], speed=4.0))
        )
    world = World(obstacles, radius, 1, robot_contact=mode)
    chain = [None] * n
    cons = []
    for c in range(min(chains, n // 2)):
        chain[2 * c + 1] = 2 * c
        cons.append(DistanceConstraint(2 * c, 2 * c + 1, 0.5))
    model = FormationModel(mass=np.ones(n), holonomic=tuple(cons))
    free = np.array([chain[k] is None and (k + 1 >= n or chain[k + 1] is None) for k in range(n)])
    pos = _spawn_apart(rng, n, radius, -2.3, 2.3, world, chain)
    t = 0.0
    for _ in range(12):
        if extreme:
            step = rng.choice([-1.0, 1.0], (1, n, 2)) * speed * radius[None, :, None] / np.sqrt(2)
        else:
            step = rng.uniform(-1, 1, (1, n, 2)) * rng.uniform(0, speed) * radius[None, :, None]
        target = model.project(pos + step).pos if cons else pos + step
        res = world.resolve(pos, target, t, t + 0.1, model.groups, model.project, free=free)
        pos, t = res.pos, t + 0.1
        assert _pair_gaps(pos, radius).min() >= -SKIN
        assert world.clearance(pos, t).min() >= -SKIN
        if cons and not res.crushed.any():
            assert np.abs(stack_holonomic(model.holonomic, pos)[0]).max() <= 1e-9


# ----------------------------------------------------------------------------- three paths


def _dense_scene(rng, b, n, moving=False):
    radius = rng.uniform(0.05, 0.15, n)
    obstacles = [
        ArenaWalls([-3, -3, 3, 3], thickness=0.1),
        CircleObstacle([0, 0], 0.4),
        SegmentObstacle([-2, 1], [1, 2], thickness=0.0),
    ]
    if moving:
        obstacles.append(
            BoxObstacle([-2, 0], [0.8, 0.5], motion=WaypointPath([[2, 0]], speed=3.0, loop=True))
        )
    model = FormationModel(
        mass=np.ones(n), holonomic=(DistanceConstraint(0, 1, 0.5), DistanceConstraint(1, 2, 0.5))
    )
    free = np.ones(n, dtype=bool)
    free[:3] = False
    return radius, obstacles, model, free


def _spawn_rows(rng, world, model, radius, b):
    n = len(radius)
    pos = np.zeros((b, n, 2))
    for row in range(b):
        k = 0
        while k < n:
            p = rng.uniform(-2.7, 2.7, 2)
            if k in (1, 2):
                p = pos[row, k - 1] + [0.5, 0.0]
            gap = np.linalg.norm(pos[row, :k] - p, axis=1) - radius[:k] - radius[k]
            trial = np.broadcast_to(p, (b, n, 2)).copy()
            if np.all(gap > 0.01) and world.clearance(trial, 0.0)[0, k] > 0.01:
                pos[row, k] = p
                k += 1
            elif k in (1, 2):
                k = 0
    return model.project(pos).pos


@pytest.mark.parametrize("mode", ["stop", "slide"])
def test_kernel_numpy_and_pymunk_agree(mode: str, monkeypatch) -> None:
    """Dense crowds at up to 30 radii per step among static obstacles: the three paths give the
    same positions, fractions and contact counts, step after step."""
    rng = np.random.default_rng(41)
    b, n = 6, 10
    radius, obstacles, model, free = _dense_scene(rng, b, n)
    world = World(obstacles, radius, b, robot_contact=mode)
    pos = _spawn_rows(rng, world, model, radius, b)
    events = 0
    for _ in range(25):
        step = rng.uniform(0, 30, (b, n, 1)) * radius[None, :, None]
        ang = rng.uniform(0, 2 * np.pi, (b, n))
        target = model.project(pos + step * np.stack([np.cos(ang), np.sin(ang)], axis=-1)).pos

        def run(backend, pos=pos, target=target):
            return world.resolve(
                pos, target, 0.0, 0.0, model.groups, model.project, free=free, backend=backend
            )

        got = run("fast")
        for ref in (_reference(monkeypatch, lambda: run("fast")), run("pymunk")):
            np.testing.assert_allclose(got.pos, ref.pos, atol=1e-9, rtol=0)
            np.testing.assert_allclose(got.fraction, ref.fraction, atol=1e-9, rtol=0)
            np.testing.assert_array_equal(got.contacts, ref.contacts)
            np.testing.assert_array_equal(got.collided, ref.collided)
        events += int(got.contacts.sum())
        pos = got.pos
    assert events > 100  # the robots did meet


def test_kernel_and_numpy_agree_with_moving_obstacles(monkeypatch) -> None:
    rng = np.random.default_rng(42)
    b, n = 6, 10
    radius, obstacles, model, free = _dense_scene(rng, b, n, moving=True)
    world = World(obstacles, radius, b)
    pos = _spawn_rows(rng, world, model, radius, b)
    t, pushed = 0.0, 0
    for _ in range(40):
        step = rng.uniform(0, 5, (b, n, 1)) * radius[None, :, None]
        ang = rng.uniform(0, 2 * np.pi, (b, n))
        target = model.project(pos + step * np.stack([np.cos(ang), np.sin(ang)], axis=-1)).pos

        def run(pos=pos, target=target, t=t):
            return world.resolve(pos, target, t, t + 0.05, model.groups, model.project, free=free)

        got = run()
        ref = _reference(monkeypatch, run)
        np.testing.assert_allclose(got.pos, ref.pos, atol=1e-9, rtol=0)
        np.testing.assert_array_equal(got.contacts, ref.contacts)
        np.testing.assert_array_equal(got.crushed, ref.crushed)
        pushed += int(got.pushed.sum())
        pos, t = got.pos, t + 0.05
    assert pushed > 0


@pytest.mark.skipif(not _jit.enabled(), reason="compiled kernels disabled")
def test_contact_kernels_serial_parallel_and_batch_rows_bit_for_bit() -> None:
    rng = np.random.default_rng(43)
    b, n = 70, 8
    radius, obstacles, model, _ = _dense_scene(rng, b, n)
    world = World(obstacles, radius, b)
    pos = _spawn_rows(rng, world, model, radius, b)
    step = rng.uniform(0, 20, (b, n, 1)) * radius[None, :, None]
    ang = rng.uniform(0, 2 * np.pi, (b, n))
    target = pos + step * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    groups = np.arange(n)
    big = world.resolve(pos, target, 0.0, 0.0, groups)  # B = 70: the parallel builds
    one = World(obstacles, radius, 1)
    for row in (0, 35, 69):
        alone = one.resolve(pos[row : row + 1], target[row : row + 1], 0.0, 0.0, groups)
        np.testing.assert_array_equal(big.pos[row], alone.pos[0])
        np.testing.assert_array_equal(big.contacts[row], alone.contacts[0])
    # the serial and parallel builds of the broad phase directly
    ext = np.ascontiguousarray(rng.uniform(0.05, 0.6, (b, n)))
    o = np.ascontiguousarray(pos)
    counts = [np.empty(b, dtype=np.int64) for _ in range(2)]
    orders = [np.empty((b, n), dtype=np.int64) for _ in range(2)]
    for build, out, order in zip(ck.broad_count_kernel, counts, orders):
        build(o, ext, out, order)
    np.testing.assert_array_equal(counts[0], counts[1])
    np.testing.assert_array_equal(orders[0], orders[1])


def test_broad_phase_finds_every_overlapping_disc_pair(monkeypatch) -> None:
    rng = np.random.default_rng(44)
    b, n = 5, 300
    o = rng.uniform(-10, 10, (b, n, 2))
    o[1, :, 1] = 0.0  # all on one line (the sweep axis chosen per row)
    o[2] = 0.0  # all at one point
    ext = rng.uniform(0.0, 1.0, (b, n))
    want = set()
    for row in range(b):
        d = np.linalg.norm(o[row, :, None] - o[row, None], axis=-1)
        ii, jj = np.nonzero(np.triu(d <= ext[row, :, None] + ext[row, None], 1))
        want |= {(row, int(i), int(j)) for i, j in zip(ii, jj)}
    got = set(zip(*(a.tolist() for a in contacts.broad_pairs(o, ext))))
    assert got == want
    assert set(zip(*(a.tolist() for a in contacts.candidate_pairs(o, ext)))) == want
    if _jit.enabled():
        counts = np.empty(b, dtype=np.int64)
        order = np.empty((b, n), dtype=np.int64)
        ck.broad_count_kernel[0](np.ascontiguousarray(o), np.ascontiguousarray(ext), counts, order)
        offsets = np.r_[0, np.cumsum(counts)].astype(np.int64)
        pi, pj = np.empty(offsets[-1], dtype=np.int64), np.empty(offsets[-1], dtype=np.int64)
        ck.broad_fill_kernel[0](o, ext, order, offsets, pi, pj)
        rows = np.repeat(np.arange(b), counts)
        assert set(zip(rows.tolist(), pi.tolist(), pj.tolist())) == want


def test_pair_time_of_impact_against_dense_sampling() -> None:
    """Random two-piece paths: the contact time is where the sampled distance first reaches R
    while approaching, and no pair that comes closer than R is missed."""
    rng = np.random.default_rng(45)
    m = 1500
    n = 2 * m
    o = rng.normal(size=(1, n, 2))
    e1 = o + rng.normal(size=(1, n, 2)) * 2
    s1 = rng.uniform(0.2, 1.0, (1, n))
    tau = np.minimum(1.0, s1 + rng.uniform(0.0, 0.5, (1, n)))
    v2 = rng.normal(size=(1, n, 2))
    paths = contacts.Paths(o, e1, s1, v2, tau, np.zeros((1, n), dtype=bool))
    b, i, j = np.zeros(m, dtype=np.intp), np.arange(m) * 2, np.arange(m) * 2 + 1
    big_r = np.full(m, 0.6)
    zone = np.zeros(m, dtype=bool)
    start = np.linalg.norm(o[0, i] - o[0, j], axis=1)
    t, _, _, _ = contacts.pair_hits(paths, b, i, j, big_r, zone)
    s = np.linspace(0.0, 1.0, 2001)
    xi = contacts.path_position(
        o[0, i, None], e1[0, i, None], s1[0, i, None], v2[0, i, None], tau[0, i, None], s
    )
    xj = contacts.path_position(
        o[0, j, None], e1[0, j, None], s1[0, j, None], v2[0, j, None], tau[0, j, None], s
    )
    dist = np.linalg.norm(xi - xj, axis=-1)  # (M, S)
    inside = dist < big_r[:, None]
    first = np.where(inside.any(axis=1), s[np.argmax(inside, axis=1)], np.inf)
    apart = start > 0.6
    deep = apart & (dist.min(axis=1) < 0.6 - 1e-3)  # clearly penetrating, not grazing
    assert deep.sum() > 100
    assert np.all(np.isfinite(t[deep]))
    np.testing.assert_allclose(t[deep], first[deep], atol=1.5 / 2000)
    never = apart & ~inside.any(axis=1)
    assert np.all(np.isinf(t[never]))


# ----------------------------------------------------------------------------- options


def test_contact_mode_off_lets_robots_pass_and_bad_options_are_named() -> None:
    old = np.array([[[0.0, 0.0], [1.0, 0.0]]])
    new = np.array([[[2.0, 0.0], [-1.0, 0.0]]])
    res = World([], [0.1, 0.1], 1, robot_contact="off").resolve(old, new, 0.0, 0.0, [0, 1])
    np.testing.assert_array_equal(res.pos, new)
    np.testing.assert_array_equal(res.contacts, 0)
    with pytest.raises(ShapeError, match="robot_contact"):
        World([], [0.1], 1, robot_contact="bounce")
    world = World([], [0.1, 0.1], 1)
    with pytest.raises(ShapeError, match="robot_contact"):
        world.resolve(old, new, 0.0, 0.0, [0, 1], robot_contact="solid")
    with pytest.raises(ShapeError, match="free"):
        world.resolve(old, new, 0.0, 0.0, [0, 1], free=[1, 0])
