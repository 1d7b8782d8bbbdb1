"""Procedural layouts: a free path and a clear spawn in every layout, layouts reproducible from
their seed, training and held-out layout seeds disjoint, per-row worlds equal to single envs."""

import math

import numpy as np
import pytest
from scipy import ndimage

import formation_env
from formation_env import _jit
from formation_env.config import load_config
from formation_env.envs.core import FormationCore
from formation_env.envs.geodesic import geodesic_field, grid_dijkstra, grid_reachable
from formation_env.envs.procedural import (
    HELDOUT,
    TRAIN,
    LayoutGenerator,
    draw_layout_seed,
    layout_split,
)
from formation_env.errors import ConfigError
from formation_env.scenario import Scenario, obstacle_specs
from formation_env.world import CircleObstacle, SegmentObstacle

MIXED = {  # every family at once, denser than the shipped scenario
    "layout.traps.count": [1, 2],
    "layout.pillars.count": [2, 6],
    "layout.walls.count": [0, 1],
    "layout.density": 1.5,
}


def _generator(overrides=None):
    cfg = load_config("procedural_traps", overrides)
    sc = Scenario.from_config(cfg)
    return cfg, sc, LayoutGenerator(cfg, sc.slots, sc.nominal_spawn, sc.radius, obstacle_specs(cfg))


def _spawn_points(cfg, sc):
    """Every robot's extreme spawn positions: its nominal position moved by the corners (and
    the middle of the sides) of the centre-jitter box plus the per-robot jitter box."""
    sp = cfg.robots.spawn
    half = np.asarray(sp.center_jitter) + sp.jitter
    grid = np.stack(np.meshgrid(*(np.linspace(-1, 1, 5),) * 2), -1).reshape(-1, 2) * half
    return (sc.nominal_spawn[:, None, :] + grid[None]).reshape(-1, 2)


def _capsules(specs):
    """Every convex part of ``specs`` as a capsule: axis ends (P, 2), (P, 2) and radius (P,)
    (a circle is a capsule of zero length; these layouts have no polygons)."""
    parts = [p for s in specs for p in s.parts()]
    assert all(p.kind in ("circle", "segment") for p in parts)
    a = np.array([p.vertices[0] for p in parts], dtype=np.float64)
    b = np.array([p.vertices[-1] for p in parts], dtype=np.float64)
    return a, b, np.array([p.radius for p in parts], dtype=np.float64)


def _within(points, caps, gap):
    """(L, G) bool: whether each point (G, 2) lies within ``gap`` of one of each layout's
    capsules — a plain numpy oracle over every point, part by part for all layouts at once
    (not the generator's rasteriser)."""
    p = max(len(c[2]) for c in caps)
    a = np.zeros((len(caps), p, 2), dtype=np.float32)
    e = np.zeros((len(caps), p, 2), dtype=np.float32)
    reach2 = np.full((len(caps), p), -1.0, dtype=np.float32)  # padding: never within
    for k, (ca, cb, cr) in enumerate(caps):
        a[k, : len(cr)], e[k, : len(cr)], reach2[k, : len(cr)] = ca, cb - ca, (cr + gap) ** 2
    x, y = points[:, 0].astype(np.float32)[None], points[:, 1].astype(np.float32)[None]
    out = np.zeros((len(caps), len(points)), dtype=bool)
    for q in range(p):
        ex, ey = e[:, q, 0:1], e[:, q, 1:2]
        wx, wy = x - a[:, q, 0:1], y - a[:, q, 1:2]
        len2 = ex * ex + ey * ey
        t = np.clip((wx * ex + wy * ey) / np.where(len2 > 0, len2, 1.0), 0.0, 1.0)
        qx, qy = wx - t * ex, wy - t * ey
        out |= qx * qx + qy * qy < reach2[:, q : q + 1]
    return out


def _path(free, start, goal):
    """Cell centres (index pairs) of a shortest 8-connected path from ``start`` to ``goal``."""
    dist = grid_dijkstra(free, goal[0], goal[1], 1.0)
    path = [tuple(start)]
    while path[-1] != tuple(goal):
        i, j = path[-1]
        nb = [
            (dist[a, b] + math.hypot(a - i, b - j), (a, b))
            for a in range(max(i - 1, 0), min(i + 2, free.shape[0]))
            for b in range(max(j - 1, 0), min(j + 2, free.shape[1]))
            if (a, b) != (i, j) and np.isfinite(dist[a, b])
        ]
        path.append(min(nb)[1])
    return np.array(path)


@pytest.mark.slow
@pytest.mark.parametrize("overrides", [None, MIXED], ids=["procedural_traps", "mixed"])
def test_ten_thousand_layouts_have_a_free_path_and_a_clear_spawn(overrides):
    """Checked apart from the generator's own test: a plain numpy distance test on every cell, connectivity by scipy's connected components, the robots' extreme spawn positions and
    the goal slots; and on every 100th layout a concrete path, followed in the world's own
    distance field, that keeps a robot clear of every obstacle all along."""
    from formation_env.world import World

    n = 10_000 if overrides is None else 1_000
    cfg, sc, gen = _generator(overrides)
    seeds = [draw_layout_seed(np.random.default_rng(k), HELDOUT) for k in range(n)]
    layouts = gen.generate_many(seeds)
    assert [lay.seed for lay in layouts] == seeds
    radius = float(sc.radius.max())
    h, w = gen._shape
    cells, res = gen._points, gen._res
    start = (int(round((cfg.robots.spawn.center[1] - cells[0, 1]) / res)), int(round((cfg.robots.spawn.center[0] - cells[0, 0]) / res)))
    goal = (int(round((cfg.goal.point[1] - cells[0, 1]) / res)), int(round((cfg.goal.point[0] - cells[0, 0]) / res)))
    probes = np.concatenate([_spawn_points(cfg, sc), np.asarray(cfg.goal.point) + sc.slots])
    eight = np.ones((3, 3), dtype=bool)
    kinds = set()
    for lo in range(0, n, 50):
        chunk = layouts[lo : lo + 50]
        caps = [_capsules(gen.base + lay.specs) for lay in chunk]
        # a cell is free where a robot a radius clear of everything can stand with half a cell
        # diagonal to spare, so a path between cell centres keeps it clear
        free = ~_within(cells, caps, radius + res * math.sqrt(0.5)).reshape(-1, h, w)
        touch = _within(probes, caps, radius)
        for k, lay in enumerate(chunk):
            labels, _ = ndimage.label(free[k], structure=eight)
            assert labels[start] > 0 and labels[start] == labels[goal], f"layout {lay.seed}: no free path"
            assert not touch[k].any(), f"layout {lay.seed}: a spawn position or goal slot overlaps"
            kinds.update(lay.labels)
            if (lo + k) % 100 == 0:
                path = cells.reshape(h, w, 2)[tuple(_path(free[k], start, goal).T)]
                along = np.concatenate([path[:-1] + f * np.diff(path, axis=0) for f in np.linspace(0, 1, 6)])
                world = World(gen.base + lay.specs, np.full(len(along), radius), 1)  # a probe per point
                assert world.clearance(along[None], 0.0).min() > 0.0, f"layout {lay.seed}: path touches"
    # the layouts are not trivially empty: every family shows up
    want = {"trap_u", "trap_l", "trap_v", "pillar"} | ({"wall"} if overrides else set())
    assert want <= kinds
    assert sum(lay.dropped for lay in layouts) < 0.01 * n


def test_layouts_are_reproducible_from_their_seed():
    gen = _generator(MIXED)[2]
    other = _generator(MIXED)[2]
    seeds = [3, 4, 2**40 + 1]
    a, b = gen.generate_many(seeds), [other.generate(s) for s in seeds]

    def geometry(lay):
        return [np.concatenate([np.asarray(p.vertices).ravel(), [p.radius]]) for s in lay.specs for p in s.parts()]

    for x, y in zip(a, b):
        assert x.labels == y.labels and len(x.specs) > 0
        assert all(np.array_equal(u, v) for u, v in zip(geometry(x), geometry(y)))
    assert geometry(a[0]) != geometry(a[1])
    # the seed offset draws another family of layouts
    _, _, shifted = _generator({**MIXED, "layout.seed_offset": 1})
    assert geometry(shifted.generate(3)) != geometry(a[0])
    # an env reset with the same seed meets the same layout; another seed, another one
    env = formation_env.parallel_env("procedural_traps")
    env.reset(seed=11)
    first = (int(env.core.layout_seeds[0]), env.core.row_layouts[0].labels)
    env.reset(seed=12)
    env.reset(seed=11)
    assert (int(env.core.layout_seeds[0]), env.core.row_layouts[0].labels) == first
    assert layout_split(first[0]) == HELDOUT


def test_train_and_heldout_layout_seeds_never_overlap():
    from formation_env.agents.evaluate import evaluate
    from formation_env.agents.train import evaluation_config, load_recipe, training_config

    rng = np.random.default_rng(0)
    train = {draw_layout_seed(rng, TRAIN) for _ in range(20_000)}
    held = {draw_layout_seed(rng, HELDOUT) for _ in range(20_000)}
    assert not train & held
    assert all(layout_split(s) == TRAIN for s in train) and all(s % 2 == 0 for s in train)
    assert all(layout_split(s) == HELDOUT for s in held) and all(s % 2 == 1 for s in held)
    with pytest.raises(ConfigError, match=r"layout\.split"):
        draw_layout_seed(rng, "test")
    # what training really draws: the recipe's training envs, episode after episode
    recipe = load_recipe("procedural_traps_lambda")
    cfg = load_config(recipe.scenario, {**recipe.scenario_overrides(), "episode.max_cycles": 3})
    assert cfg.layout.split == HELDOUT  # the scenario's default, and the saved model config's
    assert training_config(cfg).layout.split == TRAIN
    assert evaluation_config(training_config(cfg)).layout.split == HELDOUT
    venv = formation_env.make_vec_env(training_config(cfg), 4, seed=recipe.seed)
    venv.reset()
    drawn = set(venv.core.layout_seeds.tolist())
    for _ in range(30):  # an episode ends every 3 steps: 40 resets
        venv.step(np.zeros((venv.num_envs, 2), np.float32))
        drawn |= set(venv.core.layout_seeds.tolist())
    assert len(drawn) >= 40 and all(layout_split(s) == TRAIN for s in drawn)
    # ... and what evaluation on the results' seeds draws
    from formation_env.envs.vec import FormationVecEnv

    ev = FormationVecEnv(cfg, 16, seed=1000)
    ev.reset()
    assert all(layout_split(int(s)) == HELDOUT for s in ev.core.layout_seeds)
    assert not drawn & set(ev.core.layout_seeds.tolist())
    assert len(evaluate(cfg, "pure", episodes=2, seed=1000)) == 2


def test_rows_of_a_batch_equal_single_envs_and_get_their_own_layouts():
    b, seed = 3, 70
    venv = formation_env.make_vec_env("procedural_traps", b, seed=seed, overrides={"episode.max_cycles": 30})
    envs = [formation_env.parallel_env("procedural_traps", max_cycles=30) for _ in range(b)]
    vobs = venv.reset()
    pobs = [e.reset(seed=seed + k)[0] for k, e in enumerate(envs)]
    assert len(set(venv.core.layout_seeds.tolist())) == b
    rng = np.random.default_rng(1)
    n = venv.num_robots
    for _ in range(70):  # two resets per row on the way
        acts = rng.uniform(-1, 1, (b * n, 2)).astype(np.float32)
        for k, e in enumerate(envs):
            np.testing.assert_array_equal(vobs[k * n : (k + 1) * n], np.stack([pobs[k][a] for a in e.possible_agents]))
            assert venv.core.layout_seeds[k] == e.core.layout_seeds[0]
        vobs, vrew, vdone, _ = venv.step(acts)
        for k, e in enumerate(envs):
            pobs_k, prew, pterm, ptrunc, _ = e.step({f"robot_{i}": acts[k * n + i] for i in range(n)})
            np.testing.assert_array_equal(vrew[k * n : (k + 1) * n], np.array([prew[f"robot_{i}"] for i in range(n)], np.float32))
            done = pterm["robot_0"] or ptrunc["robot_0"]
            assert bool(vdone[k * n]) == done
            pobs[k] = e.reset()[0] if done else pobs_k


def test_a_batched_reset_draws_what_each_row_draws_alone():
    """A reset draws the rows' layouts in one batch (the free-path checks of 70 rows in one
    parallel launch) and then each row's start: the same seeds, layouts, starts and goals, bit
    for bit, as drawing each row's layout alone (``_draw_layout``: its seed, then
    ``generate``) from the same generators."""
    b = 70
    cfg = load_config("procedural_traps", {**MIXED, "layout.density": 3.0})
    together, alone = FormationCore(cfg, b), FormationCore(cfg, b)
    alone._draw_layouts = lambda idx, rngs: [alone._draw_layout(r, rngs[r]) for r in idx]
    s1 = together.initial_state([np.random.default_rng(s) for s in range(b)])
    s2 = alone.initial_state([np.random.default_rng(s) for s in range(b)])
    rngs1 = [np.random.default_rng(100 + s) for s in range(b)]
    rngs2 = [np.random.default_rng(100 + s) for s in range(b)]
    s1 = together.reset(s1, np.ones(b, dtype=bool), rngs1)
    s2 = alone.reset(s2, np.ones(b, dtype=bool), rngs2)
    np.testing.assert_array_equal(together.layout_seeds, alone.layout_seeds)
    for r in range(b):
        l1, l2 = together.row_layouts[r], alone.row_layouts[r]
        assert (l1.labels, l1.attempts, l1.dropped) == (l2.labels, l2.attempts, l2.dropped)
        for a, c in zip(l1.specs, l2.specs, strict=True):
            for p, q in zip(a.parts(), c.parts(), strict=True):
                np.testing.assert_array_equal(p.vertices, q.vertices)
                assert p.radius == q.radius
    for name in ("pos", "heading"):
        np.testing.assert_array_equal(getattr(s1.law, name), getattr(s2.law, name))
    np.testing.assert_array_equal(s1.goal, s2.goal)
    assert max(together.row_layouts[r].attempts for r in range(b)) > 1  # some rows redrew


def test_row_worlds_answer_like_each_rows_own_world():
    core = FormationCore(load_config("procedural_traps"), 4)
    state = core.initial_state([np.random.default_rng(s) for s in range(4)])
    pos, t = state.law.pos, state.law.t
    for b in range(4):
        w = core.world.row(b)
        assert len(w.obstacles) == len(core.procedural.base) + len(core.row_layouts[b].specs)
        np.testing.assert_array_equal(core.world.clearance(pos, t)[b], w.clearance(pos[b : b + 1], t[b : b + 1])[0])
        np.testing.assert_array_equal(
            core.world.lidar(pos, state.law.heading, t, 8, 5.0)[b],
            w.lidar(pos[b : b + 1], state.law.heading[b : b + 1], t[b : b + 1], 8, 5.0)[0],
        )
        g, gb = core.world.geometry(pos, t, 1.0), w.geometry(pos[b : b + 1], t[b : b + 1], 1.0)
        k = gb.distance.shape[2]
        np.testing.assert_array_equal(g.distance[b, :, :k], gb.distance[0])
        assert not g.mask[b, :, k:].any()
    target = pos + np.array([0.4, 0.0])
    res = core.world.resolve(pos, target, t, t + 0.05, core.model.groups, core.model.project)
    for b in range(4):
        rb = core.world.row(b).resolve(pos[b : b + 1], target[b : b + 1], t[b : b + 1], t[b : b + 1] + 0.05, core.model.groups, core.model.project)
        np.testing.assert_array_equal(res.pos[b], rb.pos[0])


def test_geodesic_reward_follows_each_rows_layout():
    cfg = load_config("procedural_traps", {"reward.progress_metric": "geodesic", "reward.geodesic_resolution": 0.1})
    core = FormationCore(cfg, 2)
    core.initial_state([np.random.default_rng(s) for s in (5, 6)])
    pts = np.random.default_rng(0).uniform([-1, -4], [9.5, 4], (2, 50, 2))
    d = core._geodesic.distance(pts)
    for b in range(2):
        own = geodesic_field(core.world.row(b).table, np.asarray(cfg.goal.point), tuple(cfg.layout.arena), 0.1, 0.075)
        np.testing.assert_allclose(d[b], own.distance(pts[b]), rtol=0, atol=1e-12)
        # around the trap the way is longer than the straight line
        assert np.all(d[b] >= np.linalg.norm(pts[b] - np.asarray(cfg.goal.point), axis=-1) - 0.15)


def test_grid_kernels_equal_the_numpy_reference():
    if not _jit.enabled():
        pytest.skip("kernels off (FORMATION_ENV_JIT=0): nothing to compare")
    rng = np.random.default_rng(3)
    free = rng.random((200, 30, 41)) > 0.38
    start = rng.integers(0, [30, 41], (200, 2))
    goal = rng.integers(0, [30, 41], (200, 2))
    free[np.arange(200), start[:, 0], start[:, 1]] = True
    got = grid_reachable(free, start, goal)
    prev = _jit.set_enabled(False)
    try:
        want = grid_reachable(free, start, goal)
        ref = [grid_dijkstra(free[k], *start[k], 0.1) for k in range(10)]
    finally:
        _jit.set_enabled(prev)
    assert np.array_equal(got, want) and 0.2 < got.mean() < 0.8
    for k in range(10):
        assert np.array_equal(grid_dijkstra(free[k], *start[k], 0.1), ref[k])


def test_the_compiled_free_grid_equals_the_numpy_reference():
    """``free_grid`` clears each capsule's cells in one compiled launch per layout; cell for cell
    it gives what its numpy code gives, on the shipped families, a dense mix of every family and
    capsules hanging over the grid's edge."""
    if not _jit.enabled():
        pytest.skip("kernels off (FORMATION_ENV_JIT=0): nothing to compare")
    lists = []
    for overrides in (None, MIXED):
        _, _, gen = _generator(overrides)
        lists += [[gen.generate(s).specs, gen] for s in range(60)]
    x0, y0, x1, y1 = gen.config.arena
    edge = [  # past the arena on every side, and a circle half off the grid
        SegmentObstacle([x0 - 1.0, y0 + 0.5], [x1 + 1.0, y0 + 0.2], 0.1),
        SegmentObstacle([x1 - 0.3, y0 - 2.0], [x1 - 0.1, y1 + 2.0], 0.3),
        CircleObstacle([x0, 0.5 * (y0 + y1)], 0.7),
    ]
    lists.append([tuple(edge), gen])
    blocked = []
    for specs, g in lists:
        got = g.free_grid([specs])
        prev = _jit.set_enabled(False)
        try:
            want = g.free_grid([specs])
        finally:
            _jit.set_enabled(prev)
        assert np.array_equal(got, want)
        base = (g._base_distance > g._threshold).reshape(got.shape[1:])
        blocked.append(int((base & ~got[0]).sum()))
    assert min(blocked) > 0  # every layout blocks cells the fixed obstacles leave free


def test_reachability_on_hand_made_grids():
    free = np.ones((1, 5, 7), dtype=bool)
    free[0, :, 3] = False  # a wall across
    s, g = np.array([[2, 0]]), np.array([[2, 6]])
    assert not grid_reachable(free, s, g)[0]
    free[0, 4, 3] = True  # a gap at the edge
    assert grid_reachable(free, s, g)[0]
    free[0, 4, 3], free[0, 3, 3] = False, False
    free[0, 4, 3] = True
    diag = np.ones((1, 3, 3), dtype=bool)
    diag[0, 0, 1] = diag[0, 1, 0] = False  # only a diagonal step joins the corners
    assert grid_reachable(diag, np.array([[0, 0]]), np.array([[1, 1]]))[0]
    assert not grid_reachable(free, np.array([[2, 3]]), g)[0]  # a blocked start
    with pytest.raises(ValueError, match="inside the grid"):
        grid_reachable(free, np.array([[9, 0]]), g)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"layout.traps.width": [3.0, 2.0]}, r"layout\.traps\.width: width must be \[min, max\]"),
        ({"layout.arena": [1.0, -4.0, 9.0, 4.0]}, r"robots\.spawn\.center \[0\.0, 0\.0\] lies outside the arena"),
        ({"layout.traps.kinds": ["w"]}, r"layout\.traps\.kinds\.0"),
        ({"layout.density": -1.0}, r"layout\.density"),
        ({"layout.split": "test"}, r"layout\.split"),
        ({"goal.type": "region", "goal.region": [7.0, -1.0, 8.0, 1.0]}, "procedural layouts need a fixed goal"),
        ({"layout.check_resolution": 0.001}, r"layout\.check_resolution"),
    ],
)
def test_bad_layout_configs_name_the_field(overrides, match):
    with pytest.raises(ConfigError, match=match):
        load_config("procedural_traps", overrides)


def test_a_spawn_walled_in_by_fixed_obstacles_is_a_config_error():
    box = {"type": "box", "center": [0.0, 0.0], "size": [3.0, 3.0]}
    ring = [{**box, "center": [c, 0.0], "size": [0.2, 6.0]} for c in (-1.2, 1.2)]
    ring += [{**box, "center": [0.0, c], "size": [2.6, 0.2]} for c in (-1.4, 1.4)]
    with pytest.raises(ConfigError, match="no free path from the spawn to the goal"):
        formation_env.parallel_env(load_config("procedural_traps", {"obstacles": ring}))
