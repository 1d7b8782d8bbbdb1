"""World query cost per env-step beside the law step and raw pymunk call costs.

Scenario: N = 4 robots (a swarm: goal attraction, obstacle and robot repulsion, speed
limit 2 m/s, no constraints) crossing 8 obstacles (arena walls, 2 circles, 2 boxes, a
concave polygon, a segment and a box shuttling across the arena) from random starts to a
goal, B ∈ {1, 64, 1024} envs. Each env-step is

    law_step (calls World.geometry once)  +  World.resolve  [+ World.lidar, 16 rays]

rolled out for real (robots move, hit things, get pushed), timing every piece; the table
shows medians over the rollout of the best of a few calls per step (every query is a pure
function, so repeating it on the same inputs is fair and filters out a busy machine).
"geom share" is the fraction of the step spent in World.geometry, "world share" in all world
queries (geometry + resolve [+ lidar]). Rows for the pymunk backend show what the fast path
saves.

A second table compares the numpy reference of the fast backend (kernels off) with
the compiled numba kernels (formation_env.world._kernels) query by query on corridor-like
geometry (4 robots between two thick segment walls, 3 circles; configs/corridor.yaml):
median of repeated calls on the same inputs, and the speed-up.

A third table measures the robot–robot contact pass (rule 4 of World.resolve) where it costs
most: ``swarm`` at N = 100 and N = 1000 robots (the 1000-robot config is built past the
``robots.count`` cap, for this benchmark only, without the pillars its grid would cover)
stepped through the batched env core with
random actions, once per ``world.robot_contact`` mode in the same run: env-step time, the
time in World.resolve, and the contact pass's share of the step, (resolve − resolve with
contacts off) / step; ``off`` is the behaviour before robots were solid. Run:

    python benchmarks/bench_world.py [--steps 20] [--repeats 3] [--batches 1 64 1024] [--no-pymunk]
        [--jit-batches 1 1024] [--jit-only] [--contacts-only] [--swarm 100 1000]
"""

from __future__ import annotations

import argparse
import functools
import time
import timeit

import numpy as np
from _util import median_time

from formation_env import _jit
from formation_env.law import (
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    ObstacleRepulsion,
    RobotRepulsion,
    StaticTarget,
    VehicleSpec,
    law_step,
)
from formation_env.world import (
    ArenaWalls,
    BoxObstacle,
    CircleObstacle,
    PolygonObstacle,
    SegmentObstacle,
    WaypointPath,
    World,
)

N = 4
RADIUS = np.full(N, 0.15)
D0 = 0.6
V_MAX = 2.0  # m/s: at dt = 0.1 s a robot moves at most 0.2 m (1.3 radii) per step
OBSTACLES = [
    ArenaWalls([-5, -5, 5, 5], thickness=0.2),
    CircleObstacle([-1.5, 1.0], 0.6),
    CircleObstacle([2.0, -2.0], 0.4),
    BoxObstacle([1.0, 1.5], [1.2, 0.5], angle=0.5),
    BoxObstacle([-2.5, -1.5], [0.6, 1.4], radius=0.1),
    PolygonObstacle(
        [[0, 0], [1.5, 0], [1.5, 1.5], [1.0, 1.5], [1.0, 0.5], [0.5, 0.5], [0.5, 1.5], [0, 1.5]]
    ),
    SegmentObstacle([-4.0, 3.0], [-1.0, 4.0], thickness=0.1),
    BoxObstacle([3.5, -0.5], [0.5, 0.5], motion=WaypointPath([[-3.5, -0.5]], speed=0.5, loop=True)),
]


def _model() -> FormationModel:
    offsets = np.array([[-0.4, -0.4], [0.4, -0.4], [0.4, 0.4], [-0.4, 0.4]])
    return FormationModel(
        mass=np.ones(N),
        fields=(
            GoalAttraction(1.0, StaticTarget(np.array([3.0, 3.0])), offsets, huber_radius=1.0),
            ObstacleRepulsion(eta=0.3, d0=D0, radius=RADIUS),
            RobotRepulsion(RADIUS, eta=0.05, d0=0.3),
        ),
        vehicles=VehicleSpec.uniform(N, v_max=V_MAX),
        params=LawParams(dt=0.1, tau=0.5),
    )


def _spawn(world: World, rng: np.random.Generator) -> np.ndarray:
    pos = rng.uniform(-4.5, 4.5, (world.num_envs, N, 2))
    for _ in range(200):
        bad = (world.clearance(pos, 0.0) < 0.2) | (world.robot_contacts(pos) > 0)
        if not bad.any():
            return pos
        pos[bad] = rng.uniform(-4.5, 4.5, (int(bad.sum()), 2))
    raise RuntimeError("could not spawn")


def _best(fn, repeats: int) -> tuple[float, object]:
    """Best wall time [s] of ``repeats`` calls of the pure function ``fn``, and its result."""
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def bench_batch(
    b: int, steps: int, repeats: int, backend: str, rng: np.random.Generator
) -> dict[str, float]:
    """Roll B envs out for ``steps`` steps; at every step time each query (best of ``repeats``
    calls on the same inputs: every query is a pure function) and return the medians [ms]."""
    world = World(OBSTACLES, RADIUS, b, backend=backend)
    model = _model()
    state = LawState.at_rest(_spawn(world, rng))
    geo_fn = world.geometry_fn(D0)
    rows: dict[str, list[float]] = {"geometry": [], "law": [], "resolve": [], "lidar": []}
    for _ in range(steps):
        t_geo, _ = _best(functools.partial(geo_fn, state.pos, state.t), repeats)
        t_law, (new, _) = _best(
            functools.partial(law_step, model, state, geometry_fn=geo_fn), repeats
        )
        resolve = functools.partial(world.resolve, state.pos, new.pos, state.t, new.t, model.groups)
        t_res, res = _best(resolve, repeats)
        t_lid, _ = _best(
            functools.partial(world.lidar, res.pos, new.heading, new.t, 16, 3.0), repeats
        )
        for key, val in zip(rows, (t_geo, t_law, t_res, t_lid)):
            rows[key].append(1e3 * val)
        state = LawState(res.pos, new.heading, new.t, new.vel)
    return {key: float(np.median(val)) for key, val in rows.items()}


CORRIDOR = [
    SegmentObstacle([-1.5, 1.8], [13.5, 1.8], thickness=0.1),
    SegmentObstacle([-1.5, -1.8], [13.5, -1.8], thickness=0.1),
    CircleObstacle([3.5, 1.0], 0.3),
    CircleObstacle([6.0, -1.0], 0.3),
    CircleObstacle([8.5, 1.0], 0.3),
]


def bench_jit(b: int, repeats: int, min_time: float) -> dict[str, tuple[float, float]]:
    """(numpy, compiled) µs per call of each fast-backend query on the corridor, B = ``b``."""
    world = World(CORRIDOR, RADIUS, b)
    rng = np.random.default_rng(1)
    pos = np.stack([rng.uniform(-1.0, 13.0, (b, N)), rng.uniform(-1.5, 1.5, (b, N))], axis=-1)
    for _ in range(200):  # spawn outside the obstacles and apart
        bad = (world.clearance(pos, 0.0) < 0.05) | (world.robot_contacts(pos) > 0)
        if not bad.any():
            break
        pos[bad] = np.stack(
            [rng.uniform(-1.0, 13.0, bad.sum()), rng.uniform(-1.5, 1.5, bad.sum())], axis=-1
        )
    new = pos + rng.normal(scale=0.05, size=pos.shape)  # v_max · dt = 0.05 in the corridor
    heading = rng.uniform(-np.pi, np.pi, (b, N))
    groups = np.arange(N)
    queries = {
        "geometry": lambda: world.geometry(pos, 0.0, 0.8),
        "clearance": lambda: world.clearance(pos, 0.0),
        "robot_contacts": lambda: world.robot_contacts(pos),
        "resolve": lambda: world.resolve(pos, new, 0.0, 0.05, groups),
        # the same call with the serial fast path's two kernels launched separately, as before
        # the fused resolve_quick_kernel (world.collision._QUICK; equal results, tested)
        "resolve 2-launch": lambda: _two_launches(world.resolve, pos, new, 0.0, 0.05, groups),
        "lidar16": lambda: world.lidar(pos, heading, 0.0, 16, 3.0),
    }
    out = {}
    saved = _jit.enabled()
    try:
        for name, fn in queries.items():
            times = []
            for flag in (False, True):
                _jit.set_enabled(flag)
                times.append(1e6 * median_time(fn, repeats=repeats, min_time=min_time))
            out[name] = (times[0], times[1])
    finally:
        _jit.set_enabled(saved)
    return out


def _two_launches(fn, *args):
    from formation_env.world import collision

    collision._QUICK = False
    try:
        return fn(*args)
    finally:
        collision._QUICK = True


def print_jit(batches: list[int], repeats: int, min_time: float) -> None:
    print(
        f"fast backend, numpy reference vs compiled kernels: corridor (N = {N}, 2 segment walls "
        f"+ 3 circles), µs per call, median of {repeats} repeats"
    )
    if not _jit.enabled():
        print("  (numba missing or FORMATION_ENV_JIT=0: compiled kernels unavailable)\n")
        return
    head = f"{'query':>16} {'B':>5} | {'numpy':>9} {'compiled':>9} | {'speed-up':>8}"
    print(head)
    print("-" * len(head))
    for b in batches:
        for name, (t_np, t_jit) in bench_jit(b, repeats, min_time).items():
            print(f"{name:>16} {b:>5} | {t_np:>9.1f} {t_jit:>9.1f} | {t_np / t_jit:>7.1f}x")
    print()


def raw_pymunk_costs() -> dict[str, float]:
    """µs per pymunk call on one row's Space (8 obstacles, robots present)."""
    world = World(OBSTACLES, RADIUS, 1)
    space = world.space(0, 0.0)
    from formation_env.world.spaces import OBSTACLES as ONLY_OBSTACLES  # the query filter

    world._pymunk.place_robots(0, np.array([[[0.2, -0.8], [0.5, -0.8], [3.0, -3.0], [-3.0, 3.0]]]))
    robot = world._pymunk.robot_shapes[0][0]
    n = 20000

    def per_call(fn) -> float:
        return 1e6 * min(timeit.repeat(fn, number=n, repeat=3)) / n

    return {
        "point_query (r = 0.75)": per_call(
            lambda: space.point_query((0.7, -0.4), 0.75, ONLY_OBSTACLES)
        ),
        "segment_query_first, hit": per_call(
            lambda: space.segment_query_first((0.7, -1.0), (0.7, 0.5), 0.15, ONLY_OBSTACLES)
        ),
        "segment_query_first, miss": per_call(
            lambda: space.segment_query_first((3.0, -3.5), (3.1, -3.4), 0.15, ONLY_OBSTACLES)
        ),
        "shape_query (robot circle)": per_call(lambda: space.shape_query(robot)),
    }


def bench_contacts(
    n: int, steps: int, repeats: int = 3, batch: int = 1
) -> dict[str, dict[str, float]]:
    """ms per env-step and in World.resolve for swarm at ``n`` robots, per contact mode: the
    median over a random-action rollout of the best of ``repeats`` calls per step (the core's
    step and the world's resolve are pure functions, so repeating them on the same inputs is
    fair and filters out a busy machine)."""
    from formation_env import load_config
    from formation_env.envs.core import FormationCore

    base = load_config("swarm")
    robots = base.robots.model_copy(update={"count": n})  # past the config's cap: benchmark only
    # a 1000-robot grid covers the pillars of the shipped swarm: no obstacles there
    cfg = base.model_copy(update={"robots": robots, **({"obstacles": []} if n > 200 else {})})
    out = {}
    for mode in ("off", "stop", "slide"):
        world_cfg = cfg.world.model_copy(update={"robot_contact": mode})
        core = FormationCore(cfg.model_copy(update={"world": world_cfg}), batch)
        state = core.initial_state([np.random.default_rng(b) for b in range(batch)])
        act_rng = np.random.default_rng(1)
        resolve = core.world.resolve
        last: list = []

        def grab(*a, _resolve=resolve, _last=last, **k):
            _last[:] = [a, k]
            return _resolve(*a, **k)

        core.world.resolve = grab
        t_step, t_res, events = [], [], 0
        warm = 2 if n <= 200 else 1
        for k in range(steps + warm):
            acts = act_rng.uniform(-1, 1, (batch, n, core.action_dim))
            dt, (new, res) = _best(functools.partial(core.step, state, acts), repeats)
            a, kw = last
            dr, _ = _best(functools.partial(resolve, *a, **kw), max(repeats, 3))
            if k >= warm:  # after the warm-up steps
                t_step.append(1e3 * dt)
                t_res.append(1e3 * dr)
                events += int(res.contacts.sum()) // 2
            state = new
        out[mode] = {
            "step": float(np.median(t_step)),
            "resolve": float(np.median(t_res)),
            "contacts": events / steps,
        }
    return out


def bench_crowd(n: int, steps: int, repeats: int = 5) -> dict[str, dict[str, float]]:
    """ms per World.resolve on a packed crowd (robots of radius 0.12 on a jittered grid of
    spacing 0.27, each moving up to 0.05 per step in a random direction, two pillars), rolled
    out per contact mode: best of ``repeats`` calls per step, median over the steps."""
    rng = np.random.default_rng(5)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n] * 0.27
    start = (grid + rng.uniform(-0.01, 0.01, grid.shape))[None]
    extent = 0.27 * side
    obstacles = [
        CircleObstacle([0.3 * extent, 0.5 * extent], 0.4),
        CircleObstacle([0.7 * extent, 0.4 * extent], 0.4),
    ]
    out = {}
    for mode in ("off", "stop", "slide"):
        world = World(obstacles, np.full(n, 0.12), 1, robot_contact=mode)
        pos = start.copy()
        bad = world.clearance(pos, 0.0) < 0.01
        pos[bad] += 2 * extent  # robots on a pillar start elsewhere
        groups = np.arange(n)
        move_rng = np.random.default_rng(6)
        times, met = [], 0
        for _ in range(steps):
            ang = move_rng.uniform(0, 2 * np.pi, n)
            step = move_rng.uniform(0, 0.05, n)[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
            target = pos + step[None]
            dt, res = _best(
                functools.partial(world.resolve, pos, target, 0.0, 0.05, groups), repeats
            )
            times.append(1e3 * dt)
            met += int(res.contacts.sum()) // 2
            pos = res.pos
        out[mode] = {"resolve": float(np.median(times)), "contacts": met / steps}
    return out


def print_contacts(sizes: list[int], steps: int) -> None:
    print(
        "robot–robot contacts: swarm, random actions, B = 1, ms per env-step: median over "
        f"{steps} steps of the best of 3 calls (N > 200: a few steps, one call each; resolve "
        "always best of 3), same run"
    )
    head = (
        f"{'N':>5} {'mode':>6} | {'step':>9} {'resolve':>8} {'contact pass':>12} "
        f"{'share':>6} | {'pairs met/step':>14}"
    )
    print(head)
    print("-" * len(head))
    for n in sizes:
        # the global law's eigenproblem makes a 1000-robot step take seconds: fewer, single calls
        big = n > 200
        r = bench_contacts(n, max(2, steps // 50) if big else steps, 1 if big else 3)
        off = r["off"]["resolve"]
        for mode, v in r.items():
            extra = v["resolve"] - off
            print(
                f"{n:>5} {mode:>6} | {v['step']:>9.2f} {v['resolve']:>8.3f} {extra:>12.3f} "
                f"{100 * extra / v['step']:>5.1f}% | {v['contacts']:>14.1f}"
            )
    print()
    print(
        "the contact pass alone on a packed crowd (World.resolve, B = 1, spacing 0.27 for radius "
        f"0.12, up to 0.05 per step; median over {steps} steps of the best of 5 calls), same run"
    )
    head = f"{'N':>5} {'mode':>6} | {'resolve':>8} {'contact pass':>12} | {'pairs met/step':>14}"
    print(head)
    print("-" * len(head))
    for n in sizes:
        r = bench_crowd(n, steps)
        off = r["off"]["resolve"]
        for mode, v in r.items():
            print(
                f"{n:>5} {mode:>6} | {v['resolve']:>8.3f} {v['resolve'] - off:>12.3f} | "
                f"{v['contacts']:>14.1f}"
            )
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--no-pymunk", action="store_true", help="skip the pymunk-backend rows")
    ap.add_argument("--jit-batches", type=int, nargs="+", default=[1, 1024])
    ap.add_argument("--jit-only", action="store_true", help="only the numpy-vs-compiled table")
    ap.add_argument("--contacts-only", action="store_true", help="only the contact-pass table")
    ap.add_argument("--swarm", type=int, nargs="+", default=[100, 1000])
    ap.add_argument("--contact-steps", type=int, default=100)
    args = ap.parse_args()
    print_contacts(args.swarm, args.contact_steps)
    if args.contacts_only:
        return
    print_jit(args.jit_batches, max(args.repeats, 5), 0.2)
    if args.jit_only:
        return
    print(
        f"N = {N} robots, {len(OBSTACLES)} obstacles ({sum(len(o.elements(0)) for o in OBSTACLES)} "
        f"distance-field terms); ms per env-step for the whole batch: median over a {args.steps}-step "
        f"rollout of the best of {args.repeats} calls.\nstep = law_step (which calls geometry once) + "
        f"resolve [+ 16-ray lidar]; 'geom share' = geometry / step, 'world share' = (geometry + "
        f"resolve [+ lidar]) / step\n"
    )
    head = (
        f"{'backend':>7} {'B':>5} | {'geometry':>8} {'resolve':>8} {'lidar16':>8} {'law rest':>8} | "
        f"{'step':>7} {'geom share':>10} {'world share':>11} | {'+lidar step':>11} {'world share':>11}"
    )
    print(head)
    print("-" * len(head))
    results = {}
    for backend in ("fast",) if args.no_pymunk else ("fast", "pymunk"):
        for b in args.batches:
            r = bench_batch(b, args.steps, args.repeats, backend, np.random.default_rng(0))
            results[backend, b] = r
            step = r["law"] + r["resolve"]
            world_ms = r["geometry"] + r["resolve"]
            step_l = step + r["lidar"]
            print(
                f"{backend:>7} {b:>5} | {r['geometry']:>8.2f} {r['resolve']:>8.2f} {r['lidar']:>8.2f} "
                f"{r['law'] - r['geometry']:>8.2f} | {step:>7.2f} {100 * r['geometry'] / step:>9.0f}% "
                f"{100 * world_ms / step:>10.0f}% | {step_l:>11.2f} {100 * (world_ms + r['lidar']) / step_l:>10.0f}%"
            )
    print("\nraw pymunk calls (µs per call, same run):")
    for name, us in raw_pymunk_costs().items():
        print(f"  {name:<30} {us:6.2f}")


if __name__ == "__main__":
    main()
