"""PettingZoo ``parallel_env`` throughput beside MPE2's ``simple_spread`` in the same run.

    python benchmarks/bench_env.py [--steps 2000] [--repeats 3] [--quick] [--robot-contact off stop slide]

Steps each env with random actions (sampled up front, so sampling is not timed) and
auto-reset, and prints env-steps/s (one step = all agents acting once), the median of
repeats, with the ratio against MPE2 at the same agent count. MPE2 is measured only if
installed (``pip install mpe2``), as ``simple_spread_v4`` (mpe2 ≥ 1.2) or ``simple_spread_v3``
(before), whichever it has; the table says which. ``benchmarks/bench_peers.py`` has the full
set of issue 15's rows. ``--robot-contact`` runs every formation_env row once per
``world.robot_contact`` mode given (``off``: robots pass through each other, the behaviour
before they were solid), for before/after comparisons in one run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import formation_env


def _throughput(make, steps: int, repeats: int, seed: int = 0) -> float:
    env = make()
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    acts = [
        {a: rng.uniform(sp.low, sp.high).astype(sp.dtype) for a, sp in spaces.items()} for _ in range(256)
    ]
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for k in range(steps):
            if not env.agents:
                env.reset()
            a = acts[k % len(acts)]
            env.step({ag: a[ag] for ag in env.agents})
        rates.append(steps / (time.perf_counter() - t0))
    env.close()
    return statistics.median(rates)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="smoke run: a few steps, one repeat")
    ap.add_argument("--robot-contact", nargs="+", default=[None], choices=["off", "stop", "slide"])
    ap.add_argument("--swarm100", action="store_true", help="add swarm at robots.count 100")
    args = ap.parse_args()
    if args.quick:
        args.steps, args.repeats = 20, 1
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _peers import INSTALL, _mpe2_spread
    from _util import print_table

    rows = []
    mpe = {}
    try:
        spread = _mpe2_spread()
    except ImportError:
        rows.append(["mpe2 simple_spread", "–", f"not installed ({INSTALL['mpe2']})", "–"])
    else:
        version = spread.__name__.split(".")[-1]
        for n in (3, 4, 10, 20):
            mpe[n] = _throughput(
                lambda n=n: spread.parallel_env(N=n, max_cycles=25, continuous_actions=True),
                args.steps, args.repeats,
            )
            rows.append([f"mpe2 {version}", n, f"{mpe[n]:,.0f}", "1.00"])
    runs = (
        ("corridor", 4, None),
        ("corridor", 3, {"robots.count": 3}),
        ("paper_circle", 3, None),
        ("unicycle_line", 3, None),
        ("swarm", 10, {"robots.count": 10}),
        ("swarm", 20, None),
    )
    if args.swarm100:
        runs = (*runs, ("swarm", 100, {"robots.count": 100}))
    for name, n, ov in runs:
        for mode in args.robot_contact:
            full = dict(ov or {})
            if mode is not None:
                full["world.robot_contact"] = mode
            steps = args.steps if n < 100 else max(50, args.steps // 20)
            rate = _throughput(
                lambda name=name, full=full: formation_env.parallel_env(name, overrides=full), steps, args.repeats
            )
            ratio = f"{rate / mpe[n]:.2f}" if n in mpe else "n/a"
            label = f"formation_env {name}" + (f" ({n} robots)" if ov else "")
            label += f" [robot_contact {mode}]" if mode is not None else ""
            rows.append([label, n, f"{rate:,.0f}", ratio])
    print_table(["env", "agents", "env-steps/s", "ratio vs MPE2 at the same agent count"], rows)


if __name__ == "__main__":
    main()
