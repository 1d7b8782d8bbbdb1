"""The law's two schemes against the team's size: where the local scheme takes over.

    python benchmarks/bench_schemes.py [--sizes 10 20 32 48 64 100 150 200] [--budget 2]
        [--large 1000 3000 10000] [--quick]

``parallel_env("swarm")`` with random actions at each size, in ``law.scheme: global`` and
``local`` (interleaved repeats, medians), and the share of the global step spent in its span
(one eigenproblem of size 2N). ``config.LOCAL_SCHEME_FROM`` — the size above which an unset
``law.scheme`` is ``local`` — is chosen from this table: the size where the global span starts
to be most of the step. The two schemes are different laws (the local one solves each robot's
own block), so the choice is about cost, not about equal results.

A second table takes the local scheme to ``--large`` sizes (up to ``config.MAX_ROBOTS``) in an open
field (the swarm without its pillars, the goal 80 m away; its course is laid out for 1,000
robots): ``FormationCore.step`` + ``observe`` with random actions (no PettingZoo dicts), and the
share of it in the world's robot–robot contact count (``World.robot_contacts``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine_line, pettingzoo_stepper, print_table, timed_loop

import formation_env
from formation_env.config import LOCAL_SCHEME_FROM


def _span_share(env, steps: int) -> float:
    """Share of the step spent in the global scheme's span (the T = I eigenproblem)."""
    from formation_env.law import step as law_step_module

    orig = law_step_module._span_compiled
    spent = [0.0]

    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return orig(*args, **kwargs)
        finally:
            spent[0] += time.perf_counter() - t0

    stepper = pettingzoo_stepper(env, seed=1)
    law_step_module._span_compiled = timed
    try:
        _, sec = timed_loop(stepper, steps, 1e9)
    finally:
        law_step_module._span_compiled = orig
    return spent[0] / sec


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 20, 32, 48, 64, 100, 150, 200])
    ap.add_argument("--budget", type=float, default=2.0, help="seconds at most per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--large", type=int, nargs="+", default=[1000, 3000, 10000])
    ap.add_argument("--quick", action="store_true", help="smoke run")
    args = ap.parse_args(argv)
    sizes = [10, 20] if args.quick else args.sizes
    repeats, budget = (1, 0.1) if args.quick else (args.repeats, args.budget)
    print("## The global and the local scheme against the team's size (`parallel_env(\"swarm\")`)\n")
    print(f"- {machine_line()}")
    print(f"- medians of {repeats} interleaved repeats ≤ {budget:g} s; LOCAL_SCHEME_FROM = {LOCAL_SCHEME_FROM}\n")
    rows = []
    for n in sizes:
        steppers = {}
        for scheme in ("global", "local"):
            env = formation_env.parallel_env("swarm", overrides={"robots.count": n, "law.scheme": scheme})
            steppers[scheme] = pettingzoo_stepper(env)
            timed_loop(steppers[scheme], 3, budget)
        rates: dict[str, list[float]] = {"global": [], "local": []}
        for _ in range(repeats):
            for scheme, step in steppers.items():
                done, sec = timed_loop(step, 100_000, budget)
                rates[scheme].append(done / sec)
        g, loc = statistics.median(rates["global"]), statistics.median(rates["local"])
        env = formation_env.parallel_env("swarm", overrides={"robots.count": n, "law.scheme": "global"})
        share = _span_share(env, 5 if args.quick else 50)
        rows.append([n, f"{g:,.0f}", f"{loc:,.0f}", f"{loc / g:.2f}", f"{100 * share:.0f}%"])
    print_table(["N", "global env-steps/s", "local env-steps/s", "local / global", "global step in its span"], rows)
    _large(args.large[:1] if args.quick else args.large, 2 if args.quick else 10)
    return 0


def _large(sizes: list[int], steps: int) -> None:
    import numpy as np

    from formation_env.envs.core import FormationCore
    from formation_env.world import World

    print("\n### The local scheme in an open field: `FormationCore.step` + `observe`, B = 1\n")
    rows = []
    for n in sizes:
        cfg = formation_env.load_config(
            "swarm", {"robots.count": n, "obstacles": [], "goal.region": [80.0, -1.0, 81.0, 1.0]}
        )
        core = FormationCore(cfg, 1)
        state = core.initial_state([np.random.default_rng(0)])
        acts = np.random.default_rng(0).uniform(-1, 1, (1, n, 2))
        for _ in range(2):
            state, _ = core.step(state, acts)
            core.observe(state)
        orig = World.robot_contacts
        spent = [0.0]

        def timed(self, *a, orig=orig, spent=spent, **kw):
            t0 = time.perf_counter()
            try:
                return orig(self, *a, **kw)
            finally:
                spent[0] += time.perf_counter() - t0

        World.robot_contacts = timed
        try:
            t0 = time.perf_counter()
            for _ in range(steps):
                state, _ = core.step(state, acts)
                core.observe(state)
            sec = (time.perf_counter() - t0) / steps
        finally:
            World.robot_contacts = orig
        share = spent[0] / steps / sec
        rows.append([n, f"{sec * 1e3:,.1f}", f"{1 / sec:,.0f}", f"{100 * share:.0f}%", f"{(1 - share) * sec * 1e3:,.1f}"])
    print_table(["N", "ms / step", "steps/s", "in robot contacts (world)", "the rest, ms"], rows)


if __name__ == "__main__":
    main()
