"""Compiled (numba) world kernels against the numpy reference (FORMATION_ENV_JIT=0).

Every query of the fast backend is run twice on the same random inputs — once with the
kernels of :mod:`formation_env.world._kernels`, once with the numpy code — for every shape
kind of the fixtures (static and moving), and the results must agree to round-off
(distances, normals, ρ, fractions) or exactly (masks, K, slots, hit parts, counts). The
serial and parallel builds of each kernel must agree bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from formation_env import _jit
from formation_env.world import World, fast
from formation_env.world import _kernels as wk

from .conftest import every_kind, obstacle_course

pytestmark = pytest.mark.skipif(not _jit.enabled(), reason="compiled kernels disabled")

B, N = 4, 800  # 3200 random points per shape kind
TIMES = np.array([0.0, 0.7, 2.3, 5.1])
TOL = 1e-12


def _points(rng: np.random.Generator, world: World, t: np.ndarray, n: int = N) -> np.ndarray:
    """Points over a box around each row's (possibly moved) obstacles, many near a surface."""
    disp = world.element_displacement(t).mean(axis=1)  # (B, 2)
    lo = world.table.center - world.table.bound[:, None]
    hi = world.table.center + world.table.bound[:, None]
    lo, hi = lo.min(axis=0) - 0.8, hi.max(axis=0) + 0.8
    return rng.uniform(lo, hi, (len(t), n, 2)) + disp[:, None, :]


def _reference(monkeypatch: pytest.MonkeyPatch, fn):
    """``fn()`` with the numpy reference (kernels off), then with the kernels back on."""
    monkeypatch.setattr(_jit, "_enabled", False)
    assert not _jit.enabled()
    try:
        return fn()
    finally:
        monkeypatch.setattr(_jit, "_enabled", True)


def _close(a, b, atol=TOL) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    assert np.array_equal(np.isinf(a), np.isinf(b))
    fin = np.isfinite(a)
    np.testing.assert_allclose(a[fin], b[fin], atol=atol, rtol=0)


def _world(name: str, n: int = N, b: int = B) -> World:
    return World([every_kind()[name]], np.full(n, 0.1), b)


def _all_kinds(n: int = N, b: int = B) -> World:
    return World(list(every_kind().values()), np.linspace(0.05, 0.2, n), b)


def test_constants_match_the_numpy_module() -> None:
    assert (wk.CIRCLE, wk.CAPSULE, wk.POLY) == (fast.CIRCLE, fast.CAPSULE, fast.POLY)
    assert wk.TINY == fast._TINY


def test_part_distances_and_pair_query(kind_name: str, monkeypatch) -> None:
    world = _world(kind_name)
    rng = np.random.default_rng(11)
    pos = _points(rng, world, TIMES)
    disp = world.part_displacement(TIMES)
    cut = rng.uniform(0.0, 1.0, (B, N))
    tab = world.table
    got = [fast.part_distances(tab, pos, disp), fast.part_distances(tab, pos, disp, cut)]
    got.append(fast.part_distances(tab, pos, disp, 0.3))
    ref = _reference(
        monkeypatch,
        lambda: [
            fast.part_distances(tab, pos, disp),
            fast.part_distances(tab, pos, disp, cut),
            fast.part_distances(tab, pos, disp, 0.3),
        ],
    )
    for a, b in zip(got, ref):
        _close(a, b)
    # flat pair lists, every part, rest frame; with points right at the core (the fallbacks)
    m = 20000
    part = rng.integers(0, tab.num_parts, m)
    x = rng.uniform(-2.5, 2.5, (m, 2))
    x[:50] = tab.center[part[:50]]
    k = tab.kind[part[50:100]] == fast.CIRCLE
    x[50:100][k] = tab.circ_c[tab.slot[part[50:100][k]]]
    got = fast.pair_query(tab, part, x, normals=True)
    ref = _reference(monkeypatch, lambda: fast.pair_query(tab, part, x, normals=True))
    for a, b in zip(got, ref):
        _close(a, b)
    assert fast.pair_query(tab, part, x)[1] is None


@pytest.mark.parametrize("influence", [0.2, 0.6, 3.0])
def test_geometry(kind_name: str, influence: float, monkeypatch) -> None:
    world = _world(kind_name)
    pos = _points(np.random.default_rng(12), world, TIMES)
    got = world.geometry(pos, TIMES, influence)
    ref = _reference(monkeypatch, lambda: world.geometry(pos, TIMES, influence))
    assert got.mask.shape == ref.mask.shape  # the same K
    assert np.array_equal(got.mask, ref.mask)  # the same slots
    if influence < 1.0 and kind_name != "arena":
        assert got.mask.any() and not got.mask.all()
    _close(got.distance, ref.distance)
    np.testing.assert_allclose(got.normal, ref.normal, atol=TOL, rtol=0)
    _close(got.rho, ref.rho)


def test_geometry_many_elements(monkeypatch) -> None:
    """Every kind in one world (overlapping elements, an arena of four, two movers): K > 1."""
    world = _all_kinds()
    pos = _points(np.random.default_rng(13), world, TIMES)
    for influence in (0.05, 0.4, 1.5):
        got = world.geometry(pos, TIMES, influence)
        ref = _reference(monkeypatch, lambda i=influence: world.geometry(pos, TIMES, i))
        assert got.mask.shape == ref.mask.shape and got.mask.shape[-1] > 1
        assert np.array_equal(got.mask, ref.mask)
        _close(got.distance, ref.distance)
        np.testing.assert_allclose(got.normal, ref.normal, atol=TOL, rtol=0)
        _close(got.rho, ref.rho)
    d = world.element_distances(pos, TIMES)
    d_ref = _reference(monkeypatch, lambda: world.element_distances(pos, TIMES))
    for a, b in zip(d, d_ref):
        _close(a, b)


def test_geometry_empty_and_far() -> None:
    world = _world("circle", n=3, b=2)
    geo = world.geometry(np.full((2, 3, 2), 50.0), 0.0, 0.5)
    assert geo.mask.shape == (2, 3, 0) and geo.normal.shape == (2, 3, 0, 2)


def test_clearance_and_contacts(kind_name: str, monkeypatch) -> None:
    world = _world(kind_name)
    rng = np.random.default_rng(14)
    pos = _points(rng, world, TIMES)
    got = world.clearance(pos, TIMES)
    ref = _reference(monkeypatch, lambda: world.clearance(pos, TIMES))
    _close(got, ref)
    world = World([every_kind()[kind_name]], rng.uniform(0.05, 0.4, 30), B)
    pos = rng.uniform(-1.5, 1.5, (B, 30, 2))
    got = world.robot_contacts(pos)
    ref = _reference(monkeypatch, lambda: world.robot_contacts(pos))
    assert got.dtype == ref.dtype and np.array_equal(got, ref) and got.any()


def test_clearance_many_elements(monkeypatch) -> None:
    world = _all_kinds()
    pos = _points(np.random.default_rng(15), world, TIMES)
    _close(
        world.clearance(pos, TIMES), _reference(monkeypatch, lambda: world.clearance(pos, TIMES))
    )


def test_pair_toi(kind_name: str, monkeypatch) -> None:
    world = _world(kind_name)
    tab = world.table
    rng = np.random.default_rng(16)
    m = 20000
    part = rng.integers(0, tab.num_parts, m)
    origin = tab.center[part] + rng.uniform(-2.0, 2.0, (m, 2))
    direction = rng.normal(size=(m, 2)) * rng.uniform(0.0, 3.0, (m, 1))
    for inflate in (0.0, rng.uniform(0.0, 0.3, m)):
        got = fast.pair_toi(tab, part, origin, direction, inflate)
        ref = _reference(
            monkeypatch, lambda r=inflate: fast.pair_toi(tab, part, origin, direction, r)
        )
        _close(got, ref)
        assert np.isfinite(got).any() and np.isinf(got).any()


@pytest.mark.parametrize("fov", [2 * np.pi, 1.5])
def test_lidar(kind_name: str, fov: float, monkeypatch) -> None:
    world = _world(kind_name, n=200)
    rng = np.random.default_rng(17)
    pos = _points(rng, world, TIMES, n=200)
    heading = rng.uniform(-np.pi, np.pi, (B, 200))
    for k in (1, 7, 32):
        got = world.lidar(pos, heading, TIMES, k, 2.0, fov)
        ref = _reference(monkeypatch, lambda k=k: world.lidar(pos, heading, TIMES, k, 2.0, fov))
        # ray directions come from the kernel's own cos/sin: equal to round-off
        np.testing.assert_allclose(got, ref, atol=1e-9, rtol=0)
        assert np.array_equal(got == 1.0, ref == 1.0) and np.array_equal(got == 0.0, ref == 0.0)


def _moves(rng, world: World, n: int, t0: np.ndarray, scale: float):
    """Start positions outside every obstacle (many close to one) and random steps."""
    old = _points(rng, world, t0, n=n)
    clear = world.clearance(old, t0)
    old = np.where((clear > 0.0)[..., None], old, old + 5.0)  # out of the way
    step = rng.normal(size=old.shape) * rng.uniform(0.0, scale, (*old.shape[:2], 1))
    return old, old + step


@pytest.mark.parametrize("scale", [0.05, 0.5])
def test_resolve_rule_one_and_sweep(kind_name: str, scale: float, monkeypatch) -> None:
    """Contact zone, swept radii and the sweep of resolve; the re-sweep of stopped groups."""
    # obstacles only: 600 robots in a small box would meet each other all the time, and the
    # robot–robot contacts have their own comparisons (tests/world/test_world_contacts.py)
    world = World([every_kind()[kind_name]], np.full(600, 0.1), B, robot_contact="off")
    rng = np.random.default_rng(18)
    old, new = _moves(rng, world, 600, TIMES, scale)
    # robots touching a surface (within the skin) moving in and out
    d, u, _ = world.element_distances(old, TIMES)
    e = np.argmin(d, axis=-1)
    un = np.take_along_axis(u, e[..., None, None], axis=2)[:, :, 0]
    dn = np.take_along_axis(d, e[..., None], axis=2)[..., 0]
    touch = rng.random(old.shape[:2]) < 0.3
    gap = rng.uniform(-0.5, 1.5, old.shape[:2]) * world.skin
    old = np.where(touch[..., None], old + (0.1 + gap - dn)[..., None] * un, old)
    new = np.where(touch[..., None], old + rng.normal(size=old.shape) * scale, new)
    t1 = TIMES + 0.1
    d0, d1 = world.part_displacement(TIMES), world.part_displacement(t1)
    d0k, moving = fast._disp_arg(d0)
    d1k, _ = fast._disp_arg(d1)
    c0, radius, alpha, part, _, _ = _jit.pick(wk.resolve_start_kernel, B)(
        *wk.pack(world.table), world._part_moves, old, new, d0k, d1k, moving,
        world.robot_radius, world.skin, 1.001,
    )  # fmt: skip
    ref = _reference(monkeypatch, lambda: world._resolve_start(old, new, d0, d1, "fast"))
    _close(c0, ref[0])
    np.testing.assert_allclose(radius, ref[1], atol=TOL, rtol=0)
    np.testing.assert_allclose(alpha, ref[2], atol=1e-10, rtol=0)
    assert np.array_equal(part, ref[3])
    assert (alpha == 0).any() and ((alpha > 0) & (alpha < 1)).any() and (alpha == 1).any()
    active = rng.random(old.shape[:2]) < 0.8
    got = world._sweep(old, new, d0, d1, radius, active, "fast")
    ref = _reference(monkeypatch, lambda: world._sweep(old, new, d0, d1, radius, active, "fast"))
    np.testing.assert_allclose(got[0], ref[0], atol=1e-10, rtol=0)
    assert np.array_equal(got[1], ref[1])
    # the whole resolve, robots one group each and in pairs
    for groups in (np.arange(600), np.arange(600) // 2):
        res = world.resolve(old, new, TIMES, t1, groups)
        r_ref = _reference(monkeypatch, lambda g=groups: world.resolve(old, new, TIMES, t1, g))
        np.testing.assert_allclose(res.pos, r_ref.pos, atol=1e-10, rtol=0)
        np.testing.assert_allclose(res.fraction, r_ref.fraction, atol=1e-10, rtol=0)
        for name in ("collided", "obstacle", "pushed", "crushed"):
            assert np.array_equal(getattr(res, name), getattr(r_ref, name)), name


def test_resolve_obstacle_course(monkeypatch) -> None:
    """Thin walls and small polygons: long steps that tunnel without a sweep."""
    n = 400
    world = World(obstacle_course(), np.full(n, 0.05), B)
    rng = np.random.default_rng(19)
    old = rng.uniform(-3.9, 3.9, (B, n, 2))
    old[world.clearance(old, 0.0) <= 0.0] = 3.8
    new = old + rng.normal(size=old.shape) * 1.5
    res = world.resolve(old, new, 0.0, 0.1, np.arange(n))
    r_ref = _reference(monkeypatch, lambda: world.resolve(old, new, 0.0, 0.1, np.arange(n)))
    np.testing.assert_allclose(res.pos, r_ref.pos, atol=1e-10, rtol=0)
    assert np.array_equal(res.obstacle, r_ref.obstacle) and res.collided.any()


def _random_args(world: World, rng, b: int):
    """Inputs for every batched kernel, ``b`` rows (parallel build from PARALLEL_MIN_ROWS)."""
    t = rng.uniform(0, 5, b)
    n = world.num_robots
    pos = _points(rng, world, t, n=n)
    d0, moving = fast._disp_arg(world.part_displacement(t))
    d1, _ = fast._disp_arg(world.part_displacement(t + 0.1))
    new = pos + rng.normal(size=pos.shape) * 0.3
    return pos, new, t, d0, d1, moving


def test_serial_and_parallel_builds_agree_bit_for_bit() -> None:
    world = _all_kinds(n=20, b=70)
    rng = np.random.default_rng(20)
    pos, new, _, d0, d1, moving = _random_args(world, rng, 70)
    assert 70 >= _jit.PARALLEL_MIN_ROWS
    tab = wk.pack(world.table)
    rr = world.robot_radius
    b, n, p = 70, 20, world.num_parts

    def run(pair, make_out, *args):
        outs = []
        for build in pair:
            out = make_out()
            res = build(*args, *out)
            outs.append(res if res is not None else out)
        return outs

    cases = [
        run(
            wk.part_distances_kernel,
            lambda: (np.empty((b, n, p)),),
            *tab, pos, d0, moving, rng.uniform(0, 1, (b, n)),
        ),
        run(wk.clearance_kernel, lambda: (np.empty((b, n)),), *tab, pos, d0, moving, rr),
        run(wk.contacts_kernel, lambda: (np.empty((b, n), dtype=np.int64),), pos, rr),
        run(wk.geometry_kernel, lambda: (), *tab, world._element_parts, pos, d0, moving, rr, 0.5),
        run(
            wk.resolve_start_kernel,
            lambda: (),
            *tab, world._part_moves, pos, new, d0, d1, moving, rr, world.skin, 1.001,
        ),
        run(
            wk.sweep_kernel,
            lambda: (),
            *tab, world._part_moves, pos, new, d0, d1, moving, rr, world.skin,
            rr[None, :] + np.zeros((b, 1)), rng.random((b, n)) < 0.7,
        ),
        run(
            wk.rays_kernel,
            lambda: (np.ones((b, n, 12)),),
            *tab, pos, rng.uniform(-3, 3, (b, n)), 2 * np.pi / 12, 2.0, d0, moving,
        ),
    ]  # fmt: skip
    m = 5000
    part = rng.integers(0, p, m)
    x = rng.uniform(-2, 2, (m, 2))
    cases.append(
        run(wk.pairs_kernel, lambda: (np.empty(m), np.empty((m, 2)), np.empty(m)), *tab, part, x)
    )
    cases.append(
        run(
            wk.pair_toi_kernel,
            lambda: (np.empty(m),),
            *tab, part, x, rng.normal(size=(m, 2)), rng.uniform(0, 0.2, m),
        )
    )  # fmt: skip
    for serial, parallel in cases:
        for a, c in zip(serial, parallel):
            assert np.array_equal(a, c, equal_nan=True)


def test_batch_rows_equal_single_rows() -> None:
    """One batch row of the compiled geometry equals the same row run alone (bit for bit)."""
    big = _all_kinds(n=6, b=70)
    one = _all_kinds(n=6, b=1)
    rng = np.random.default_rng(21)
    t = rng.uniform(0, 5, 70)
    pos = _points(rng, big, t, n=6)
    geo = big.geometry(pos, t, 0.7)
    for b in (0, 33, 69):
        g1 = one.geometry(pos[b : b + 1], t[b : b + 1], 0.7)
        k = g1.mask.shape[-1]
        assert np.array_equal(geo.mask[b, :, :k], g1.mask[0]) and not geo.mask[b, :, k:].any()
        assert np.array_equal(geo.distance[b, :, :k], g1.distance[0])
        assert np.array_equal(geo.normal[b, :, :k], g1.normal[0])
        assert np.array_equal(geo.rho[b, :, :k], g1.rho[0])
