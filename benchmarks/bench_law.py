"""Throughput of one law step (DESIGN §4 steps 1–8) beside the irreducible linear algebra.

    python benchmarks/bench_law.py [--quick]

For N robots and B envs it times ``law_step`` on a team with slot goals, a ring displacement
formation and robot–robot repulsion, with and without rigid bars between neighbours, and in
the same run one batched ``eigh`` and one batched ``solve`` of the matching size (2N×2N).
The ratio column is step time / (eigh + solve).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import median_time, print_table

from formation_env.law import (
    DisplacementFormation,
    DistanceConstraint,
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    RobotRepulsion,
    StaticTarget,
    VehicleSpec,
    lambda_blocks,
    law_step,
)


def make(num_robots: int, batch: int, constrained: bool, seed: int = 0):
    rng = np.random.default_rng(seed)
    ang = 2 * np.pi * np.arange(num_robots) / num_robots
    radius = 0.5 * num_robots / np.pi + 0.5
    slots = radius * np.stack([np.cos(ang), np.sin(ang)], -1)
    edges = np.stack([np.arange(num_robots), (np.arange(num_robots) + 1) % num_robots], 1)
    fields = (
        GoalAttraction(1.0, StaticTarget(np.array([5.0, 5.0])), slots),
        DisplacementFormation(num_robots, edges, slots[edges[:, 1]] - slots[edges[:, 0]], weights=2.0),
        RobotRepulsion(np.full(num_robots, 0.1), 0.05, 0.4),
    )
    cons = ()
    if constrained:
        cons = tuple(
            DistanceConstraint(i, i + 1, float(np.linalg.norm(slots[i + 1] - slots[i]))) for i in range(num_robots - 1)
        )
    model = FormationModel(
        rng.uniform(0.5, 2.0, num_robots), fields, cons, vehicles=VehicleSpec.uniform(num_robots, v_max=1.0),
        params=LawParams(dt=0.05),
    )
    pos = np.broadcast_to(slots, (batch, num_robots, 2)).copy()
    state = LawState.at_rest(pos + 0.0)
    lam = lambda_blocks(rng.uniform(0.5, 1.5, (batch, num_robots)), rng.uniform(-0.5, 0.5, (batch, num_robots)))
    return model, state, lam


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer repeats (for a smoke run)")
    args = ap.parse_args()
    rep = 3 if args.quick else 5
    mt = 0.05 if args.quick else 0.3
    rows = []
    for n_rob in (3, 4, 10, 30):
        for batch in (1, 64, 1024):
            if n_rob == 30 and batch == 1024 and args.quick:
                continue
            n = 2 * n_rob
            rng = np.random.default_rng(1)
            a = rng.normal(size=(batch, n, n))
            spd = a @ a.transpose(0, 2, 1) + n * np.eye(n)
            rhs = rng.normal(size=(batch, n, 1))
            t_eigh = median_time(lambda spd=spd: np.linalg.eigh(spd), repeats=rep, min_time=mt)
            t_solve = median_time(lambda spd=spd, rhs=rhs: np.linalg.solve(spd, rhs), repeats=rep, min_time=mt)
            for constrained in (False, True):
                model, state, lam = make(n_rob, batch, constrained)
                t_step = median_time(lambda m=model, s=state, lam=lam: law_step(m, s, lam=lam), repeats=rep, min_time=mt)
                rows.append([
                    n_rob, batch, "bars" if constrained else "free", f"{batch / t_step:,.0f}",
                    f"{t_step * 1e6:,.0f}", f"{t_eigh * 1e6:,.1f}", f"{t_solve * 1e6:,.1f}",
                    f"{t_step / (t_eigh + t_solve):.1f}",
                ])
    print_table(
        ["N", "B", "constraints", "env-steps/s", "step µs", "eigh µs", "solve µs", "step/(eigh+solve)"], rows
    )


if __name__ == "__main__":
    main()
