"""Distance field: the fast path against pymunk's own point queries and against finite differences."""

from __future__ import annotations

import numpy as np
import pymunk
import pytest

from formation_env.law import FieldContext, ObstacleRepulsion
from formation_env.world import (
    ArenaWalls,
    BoxObstacle,
    CircleObstacle,
    PolygonObstacle,
    SegmentObstacle,
    World,
)

from .conftest import U_SHAPE, every_kind

B, N = 4, 800  # 3200 random points per shape kind
TIMES = np.array([0.0, 0.7, 2.3, 5.1])


def _points(rng: np.random.Generator, world: World, t: np.ndarray) -> np.ndarray:
    """Points spread over a box around each row's (possibly moved) obstacle, many near its surface."""
    disp = world.element_displacement(t).mean(axis=1)  # (B, 2)
    lo = world.table.center - world.table.bound[:, None]
    hi = world.table.center + world.table.bound[:, None]
    lo, hi = lo.min(axis=0) - 0.8, hi.max(axis=0) + 0.8
    return rng.uniform(lo, hi, (B, N, 2)) + disp[:, None, :]


def _pymunk_reference(world: World, pos: np.ndarray, t: np.ndarray):
    """Union distance, gradient and ρ per element from each raw pymunk shape's point_query."""
    e_ = world.num_elements
    dist = np.full((B, N, e_), np.inf)
    grad = np.zeros((B, N, e_, 2))
    rho = np.full((B, N, e_), np.inf)
    for b in range(B):
        world.space(b, float(t[b]))  # places the moving bodies at t
        for p, shape in enumerate(world.part_shapes(b)):
            e = int(world.part_element[p])
            body = shape.body
            if isinstance(shape, pymunk.Circle):
                corners = None
                centre = np.array(tuple(body.local_to_world(shape.offset)))
            elif isinstance(shape, pymunk.Segment):
                corners = np.array([tuple(body.local_to_world(v)) for v in (shape.a, shape.b)])
            else:
                corners = np.array([tuple(body.local_to_world(v)) for v in shape.get_vertices()])
            for i in range(N):
                x = pos[b, i]
                info = shape.point_query((float(x[0]), float(x[1])))
                if info.distance >= dist[b, i, e]:
                    continue
                g = np.array(tuple(info.gradient))
                core = np.array(tuple(info.point)) - shape.radius * g
                if corners is None:
                    r = np.linalg.norm(x - centre)
                else:
                    gap = np.linalg.norm(corners - core, axis=1)
                    at_corner = gap.min() < 1e-9 and info.distance + shape.radius >= 0
                    r = np.linalg.norm(x - corners[np.argmin(gap)]) if at_corner else np.inf
                dist[b, i, e], grad[b, i, e], rho[b, i, e] = info.distance, g, r
    return dist, grad, rho


def _world(name: str) -> World:
    return World([every_kind()[name]], np.full(N, 0.1), B)


def test_fast_path_matches_pymunk_point_query(kind_name: str) -> None:
    world = _world(kind_name)
    pos = _points(np.random.default_rng(1), world, TIMES)
    d, n, r = world.element_distances(pos, TIMES, backend="fast")
    d_ref, g_ref, r_ref = _pymunk_reference(world, pos, TIMES)
    np.testing.assert_allclose(d, d_ref, atol=1e-10, rtol=0)
    core = d + world.table.radius.max()
    far = np.abs(core) > 1e-6  # pymunk switches to the face normal right at the core
    np.testing.assert_allclose(n[far], g_ref[far], atol=1e-8)
    assert np.array_equal(np.isfinite(r), np.isfinite(r_ref))
    np.testing.assert_allclose(r[np.isfinite(r)], r_ref[np.isfinite(r_ref)], atol=1e-9)
    if kind_name not in ("circle",):
        # corners and flat faces both sampled, so ρ's two branches are exercised
        assert 0.02 < np.mean(np.isfinite(r)) < 0.98


def test_pymunk_backend_matches_fast_path(kind_name: str) -> None:
    world = _world(kind_name)
    pos = _points(np.random.default_rng(2), world, TIMES)
    fast = world.geometry(pos, TIMES, 0.5, backend="fast")
    slow = world.geometry(pos, TIMES, 0.5, backend="pymunk")
    assert np.array_equal(fast.mask, slow.mask)
    assert fast.mask.any() and not fast.mask.all()
    m = fast.mask
    np.testing.assert_allclose(fast.distance[m], slow.distance[m], atol=1e-10)
    core = np.abs(fast.distance + world.table.radius.max()) > 1e-6
    np.testing.assert_allclose(fast.normal[m & core], slow.normal[m & core], atol=1e-8)
    assert np.array_equal(np.isinf(fast.rho[m]), np.isinf(slow.rho[m]))
    np.testing.assert_allclose(
        fast.rho[m & np.isfinite(fast.rho)], slow.rho[m & np.isfinite(slow.rho)], atol=1e-9
    )


def test_normal_and_curvature_match_finite_differences(kind_name: str) -> None:
    """∇d = u (central differences of the distance), ∇²d = (I − u uᵀ)/ρ (differences of u)."""
    world = _world(kind_name)
    pos = _points(np.random.default_rng(3), world, TIMES)
    h = 1e-6
    d, u, rho = world.element_distances(pos, TIMES)
    grad = np.zeros(u.shape)
    jac = np.zeros((*u.shape, 2))
    same = np.ones(d.shape, dtype=bool)
    for k in range(2):
        step = np.zeros(2)
        step[k] = h
        dp, up, rp = world.element_distances(pos + step, TIMES)
        dm, um, rm = world.element_distances(pos - step, TIMES)
        grad[..., k] = (dp - dm) / (2 * h)
        jac[..., k] = (up - um) / (2 * h)
        # skip stencils straddling a change of nearest feature (corner ↔ face, medial axis)
        same &= (np.isfinite(rp) == np.isfinite(rho)) & (np.isfinite(rm) == np.isfinite(rho))
        same &= (np.linalg.norm(up - u, axis=-1) < 1e-3) & (np.linalg.norm(um - u, axis=-1) < 1e-3)
    same &= np.abs(d + world.table.radius.max()) > 1e-4
    assert same.mean() > 0.97
    np.testing.assert_allclose(grad[same], u[same], atol=1e-6)
    inv_rho = np.where(np.isfinite(rho), 1.0 / rho, 0.0)
    hess = inv_rho[..., None, None] * (np.eye(2) - u[..., :, None] * u[..., None, :])
    ok = same & (rho > 0.05)
    np.testing.assert_allclose(jac[ok], hess[ok], atol=2e-5, rtol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(u, axis=-1), 1.0, atol=1e-12)


def test_repulsion_from_world_geometry_matches_finite_differences() -> None:
    """End to end: the law's FIRAS term fed by World.geometry has consistent value, gradient, Hessian."""
    obstacles = [
        ArenaWalls([-3, -3, 3, 3], thickness=0.1),
        BoxObstacle([0.5, 0.5], [1.0, 0.6], angle=0.4, radius=0.1),
        CircleObstacle([-1.2, 0.8], 0.4),
        PolygonObstacle([[x * 0.5 - 1.0, y * 0.5 - 2.0] for x, y in U_SHAPE], radius=0.05),
        SegmentObstacle([1.5, -1.5], [2.5, -0.5], thickness=0.05),
    ]
    n_rob, b_ = 3, 64
    radius = np.array([0.1, 0.15, 0.12])
    world = World(obstacles, radius, b_)
    rng = np.random.default_rng(4)
    pos = rng.uniform(-2.8, 2.8, (b_, n_rob, 2))
    keep = np.all(world.clearance(pos, 0.0) > 0.05, axis=1)
    pos = pos[keep][:32]
    pos = np.concatenate([pos, np.broadcast_to(pos[:1], (b_ - len(pos), n_rob, 2))])
    term = ObstacleRepulsion(eta=0.3, d0=0.8, radius=radius)
    geo_fn = world.geometry_fn(0.8)
    t = np.zeros(b_)

    def ev(x: np.ndarray):
        return term.evaluate(x, FieldContext(t, geo_fn(x, t)))

    base = ev(pos)
    assert np.all(np.abs(base.grad).max(axis=1)[: len(pos)] > 0)
    h = 1e-6
    x0 = pos.reshape(b_, -1)
    fd_g = np.zeros_like(base.grad)
    fd_h = np.zeros_like(base.hess)
    for k in range(2 * n_rob):
        e = np.zeros(2 * n_rob)
        e[k] = h
        fp, fm = ev((x0 + e).reshape(pos.shape)), ev((x0 - e).reshape(pos.shape))
        fd_g[:, k] = (fp.value - fm.value) / (2 * h)
        fd_h[:, :, k] = (fp.grad - fm.grad) / (2 * h)
    np.testing.assert_allclose(fd_g, base.grad, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(fd_h, base.hess, rtol=1e-4, atol=1e-3)


def test_corridor_is_a_valley_and_a_concave_obstacle_is_one_term() -> None:
    walls = [SegmentObstacle([-2, 0.5], [2, 0.5], 0.1), SegmentObstacle([-2, -0.5], [2, -0.5], 0.1)]
    world = World(walls, [0.1], 2)
    pos = np.array([[[0.0, 0.0]], [[0.0, 0.1]]])
    geo = world.geometry(pos, 0.0, 1.0)
    assert geo.distance.shape == (2, 1, 2) and geo.mask.all()  # both walls, summed by the law
    term = ObstacleRepulsion(eta=1.0, d0=1.0, radius=np.array([0.1]))
    f = term.evaluate(pos, FieldContext(np.zeros(2), geo))
    np.testing.assert_allclose(f.grad[0], 0.0, atol=1e-12)  # centre line: forces cancel
    assert f.hess[0, 1, 1] > 0 and f.grad[1, 1] > 0  # off centre: −∇φ points back to the centre
    one = World(walls[:1], [0.1], 2).geometry(pos, 0.0, 1.0)
    assert one.distance.shape == (2, 1, 1)

    u_world = World([PolygonObstacle(U_SHAPE)], [0.1], 1)
    notch = u_world.geometry(np.array([[[1.5, 2.0]]]), 0.0, 1.0)  # between the U's arms
    assert notch.distance.shape == (1, 1, 1)  # three convex parts, one obstacle, one FIRAS term
    np.testing.assert_allclose(notch.distance[0, 0, 0], 0.5)


def test_far_robots_get_no_entries_and_no_obstacles_give_inf() -> None:
    world = World([CircleObstacle([0, 0], 1.0)], [0.1, 0.1], 1)
    geo = world.geometry(np.array([[[5.0, 0.0], [1.5, 0.0]]]), 0.0, 0.5)
    assert geo.distance.shape == (1, 2, 1)
    assert not geo.mask[0, 0, 0] and geo.mask[0, 1, 0]
    empty = World([], [0.1], 3)
    np.testing.assert_array_equal(empty.clearance(np.zeros((3, 1, 2)), 0.0), np.inf)
    assert empty.geometry(np.zeros((3, 1, 2)), 0.0, 1.0).distance.shape == (3, 1, 0)


@pytest.mark.parametrize("backend", ["fast", "pymunk"])
def test_poses_are_a_pure_function_of_time(backend: str) -> None:
    """Querying other times in between never changes an answer (no state advanced by stepping)."""
    obstacle = every_kind()["path_polygon"]
    world = World([obstacle, every_kind()["moving_box"]], [0.1, 0.2], 3)
    pos = np.random.default_rng(5).uniform(-3, 3, (3, 2, 2))
    t = np.array([0.3, 4.0, 1.7])
    first = world.element_distances(pos, t, backend=backend)[0]
    for other in (np.array([9.0, 0.0, 2.0]), np.zeros(3), np.array([100.0, 3.0, 0.5])):
        world.element_distances(pos, other, backend=backend)
    np.testing.assert_array_equal(world.element_distances(pos, t, backend=backend)[0], first)
    fresh = World([obstacle, every_kind()["moving_box"]], [0.1, 0.2], 3)
    np.testing.assert_array_equal(fresh.element_distances(pos, t, backend=backend)[0], first)


def test_waypoint_path_and_velocity_motion() -> None:
    from formation_env.world import ConstantVelocity, WaypointPath

    loop = CircleObstacle([1, 0], 0.1, motion=WaypointPath([[1, 2], [3, 2]], speed=1.0, loop=True))
    stop = CircleObstacle([0, 0], 0.1, motion=WaypointPath([[0, 1]], speed=0.5, start_time=1.0))
    lin = CircleObstacle([0, 0], 0.1, motion=ConstantVelocity([1.0, -2.0]))
    world = World([loop, stop, lin], [0.1], 5)
    t = np.array([0.0, 1.0, 3.0, 6.5, 20.0])
    disp = world.element_displacement(t)
    # loop: (1,0) -> (1,2) -> (3,2) -> back, perimeter 2 + 2 + sqrt(8)
    per = 4 + np.sqrt(8)
    expect_loop = {0.0: [0, 0], 1.0: [0, 1], 3.0: [1, 2], 6.5: None, 20.0: None}
    for k, tk in enumerate(t):
        if expect_loop[tk] is not None:
            np.testing.assert_allclose(disp[k, 0], expect_loop[tk], atol=1e-12)
    s = 6.5 - 4.0  # on the way back along the diagonal (3,2) -> (1,0)
    np.testing.assert_allclose(
        disp[3, 0], np.array([3, 2]) - s / np.sqrt(2) - np.array([1, 0]), atol=1e-12
    )
    s20 = 20.0 % per - 4.0  # third lap leg, on the diagonal again
    assert 0 < s20 < np.sqrt(8)
    np.testing.assert_allclose(
        disp[4, 0], np.array([3, 2]) - s20 / np.sqrt(2) - np.array([1, 0]), atol=1e-9
    )
    np.testing.assert_allclose(disp[:, 1], [[0, 0], [0, 0], [0, 1], [0, 1], [0, 1]], atol=1e-12)
    np.testing.assert_allclose(disp[:, 2], t[:, None] * np.array([1.0, -2.0]))


def test_part_table_bounding_circles_are_each_parts_own():
    """PartTable.build computes the centres and bounding radii of parts with the same vertex
    count together; each equals its part's own mean vertex and farthest vertex + rounding."""
    from formation_env.world import fast

    rng = np.random.default_rng(0)
    for _ in range(100):
        k = int(rng.integers(1, 12))
        verts = [rng.normal(size=(int(rng.choice([1, 2, 3, 4, 5, 8, 12])), 2)) * 10 for _ in range(k)]
        kinds = [fast.CIRCLE if len(v) == 1 else fast.CAPSULE if len(v) == 2 else fast.POLY for v in verts]
        radii = list(rng.uniform(0.0, 1.0, k))
        table = fast.PartTable.build(kinds, verts, radii, list(range(k)))
        for p, v in enumerate(verts):
            c = v.mean(axis=0)
            np.testing.assert_array_equal(table.center[p], c)
            assert table.bound[p] == float(np.max(np.linalg.norm(v - c, axis=1))) + radii[p]


def _tables_equal(a, b) -> None:
    for f in ("kind", "radius", "element", "center", "bound", "circ", "circ_c", "cap", "cap_a", "cap_b",
              "cap_n", "poly", "poly_v", "poly_e", "poly_inv", "poly_n", "slot"):  # fmt: skip
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert len(a.boxes) == len(b.boxes)
    for (ba, ia), (bb, ib) in zip(a.boxes, b.boxes):
        np.testing.assert_array_equal(ba, bb)
        np.testing.assert_array_equal(ia, ib)


def test_the_table_without_a_space_is_the_one_pymunk_reads_back():
    """World builds its part table without a space (polygons through body-less pymunk shapes,
    circles and segments as pymunk keeps them) and its pymunk spaces only on first use; the table
    equals the one read back from the spaces' shapes, bit for bit, for every shape kind, every
    shipped scenario's obstacles and procedural layouts, and the spaces are built lazily."""
    import formation_env
    from formation_env.scenario import obstacle_specs

    worlds = [World(list(every_kind().values()), [0.1, 0.2], 2)]
    for name in formation_env.list_scenarios():
        worlds.append(World(obstacle_specs(formation_env.load_config(name)), [0.1], 1))
    venv = formation_env.make_vec_env("procedural_traps", 6, seed=3)
    venv.reset()
    worlds += [venv.core.world.row(b) for b in range(6)]
    for w in worlds:
        assert w._spaces is None  # nothing asked pymunk yet
        table = w.table
        _tables_equal(table, w._pymunk.table(w._part_obstacle, w._arenas))
        np.testing.assert_array_equal(w._part_element, w._pymunk.part_element)
        np.testing.assert_array_equal(w._part_mover, w._pymunk.part_mover)
        assert w._spaces is not None and w.table is table
        # element → its parts (one indexed assignment): each element's parts in order, −1 after
        for e in range(w.num_elements):
            ids = np.flatnonzero(w._part_element == e)
            np.testing.assert_array_equal(w._element_parts[e, : len(ids)], ids)
            assert np.all(w._element_parts[e, len(ids) :] == -1)
    assert max(w._element_parts.shape[1] for w in worlds) > 1  # some element has several parts
