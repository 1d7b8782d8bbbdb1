"""World query cost per env-step beside the law step and raw pymunk call costs.

Scenario: N = 4 robots (a swarm: goal attraction, obstacle and robot repulsion, speed
limit 2 m/s, no constraints) crossing 8 obstacles (arena walls, 2 circles, 2 boxes, a
concave polygon, a segment and a box shuttling across the arena) from random starts to a
goal, B ∈ {1, 64, 1024} envs. Each env-step is

    law_step (calls World.geometry once)  +  World.resolve  [+ World.lidar, 16 rays]

rolled out for real (robots move, hit things, get pushed), timing every piece; the table
shows medians over the steps. "world share" is the fraction of the step spent in world
queries (geometry + resolve [+ lidar]). Run:

    python benchmarks/bench_world.py [--steps 20] [--batches 1 64 1024]
"""

from __future__ import annotations

import argparse
import time
import timeit

import numpy as np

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


def _median_ms(samples: list[float]) -> float:
    return 1e3 * float(np.median(samples))


def bench_batch(b: int, steps: int, lidar: bool, rng: np.random.Generator) -> dict[str, float]:
    world = World(OBSTACLES, RADIUS, b)
    model = _model()
    state = LawState.at_rest(_spawn(world, rng))
    geo_fn = world.geometry_fn(D0)
    t_geo: list[float] = []

    def timed_geometry(pos: np.ndarray, t: np.ndarray):
        t0 = time.perf_counter()
        out = geo_fn(pos, t)
        t_geo.append(time.perf_counter() - t0)
        return out

    t_law, t_res, t_lid = [], [], []
    for _ in range(steps):
        t0 = time.perf_counter()
        new, _ = law_step(model, state, geometry_fn=timed_geometry)
        t1 = time.perf_counter()
        res = world.resolve(state.pos, new.pos, state.t, new.t, model.groups, None)
        t2 = time.perf_counter()
        if lidar:
            world.lidar(res.pos, new.heading, new.t, 16, 3.0)
        t3 = time.perf_counter()
        t_law.append(t1 - t0)
        t_res.append(t2 - t1)
        t_lid.append(t3 - t2)
        state = LawState(res.pos, new.heading, new.t, new.vel)
    geo, law, resolve, lid = (_median_ms(x) for x in (t_geo, t_law, t_res, t_lid))
    total = law + resolve + (lid if lidar else 0.0)
    world_ms = geo + resolve + (lid if lidar else 0.0)
    return {
        "geometry": geo,
        "law_rest": law - geo,
        "resolve": resolve,
        "lidar": lid if lidar else 0.0,
        "step": total,
        "world": world_ms,
        "share": world_ms / total,
    }


def raw_pymunk_costs() -> dict[str, float]:
    """µs per pymunk call on one row's Space (8 obstacles, robots present)."""
    world = World(OBSTACLES, RADIUS, 1)
    space = world.space(0, 0.0)
    from formation_env.world.world import _OBSTACLES  # the obstacle-only query filter

    world._place_robots(0, np.array([[[0.2, -0.8], [0.5, -0.8], [3.0, -3.0], [-3.0, 3.0]]]))
    robot = world._robot_shapes[0][0]
    n = 20000

    def per_call(fn) -> float:
        return 1e6 * min(timeit.repeat(fn, number=n, repeat=3)) / n

    return {
        "point_query (r = 0.75)": per_call(
            lambda: space.point_query((0.7, -0.4), 0.75, _OBSTACLES)
        ),
        "segment_query_first, hit": per_call(
            lambda: space.segment_query_first((0.7, -1.0), (0.7, 0.5), 0.15, _OBSTACLES)
        ),
        "segment_query_first, miss": per_call(
            lambda: space.segment_query_first((3.0, -3.5), (3.1, -3.4), 0.15, _OBSTACLES)
        ),
        "shape_query (robot circle)": per_call(lambda: space.shape_query(robot)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(
        f"N = {N} robots, {len(OBSTACLES)} obstacles ({sum(len(o.elements(0)) for o in OBSTACLES)} "
        f"distance-field terms), median over {args.steps} steps, times in ms per env-step (whole batch)\n"
    )
    head = (
        f"{'B':>5} {'lidar':>5} | {'geometry':>9} {'resolve':>8} {'lidar':>7} {'law rest':>9} | "
        f"{'step':>8} {'world':>8} {'world share':>11} | {'µs/env':>7}"
    )
    print(head)
    print("-" * len(head))
    for b in args.batches:
        for lidar in (False, True):
            r = bench_batch(b, args.steps, lidar, rng)
            print(
                f"{b:>5} {'16' if lidar else '-':>5} | {r['geometry']:>9.2f} {r['resolve']:>8.2f} "
                f"{r['lidar']:>7.2f} {r['law_rest']:>9.2f} | {r['step']:>8.2f} {r['world']:>8.2f} "
                f"{100 * r['share']:>10.0f}% | {1e3 * r['step'] / b:>7.1f}"
            )
    print("\nraw pymunk calls (µs per call, same run):")
    for name, us in raw_pymunk_costs().items():
        print(f"  {name:<30} {us:6.2f}")


if __name__ == "__main__":
    main()
