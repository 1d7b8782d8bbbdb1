"""Procedural layouts batched: RowWorlds' stacked launches against the rows' own ``World`` calls,
in the same process, and what a reset costs.

    python benchmarks/bench_row_worlds.py [--batch 16 1024] [--repeats 5] [--quick]

``procedural_traps`` gives every batch row its own layout, which ``envs/row_worlds.py`` answers
with one single-row ``World`` per row. Its ``geometry``, ``clearance``, ``lidar`` and
``resolve`` run as one launch each over the rows' stacked part tables (``world/_stacked.py``;
the same values: tested in ``tests/envs/test_row_worlds_direct.py``); the baseline is the same
env with that switched off (every query through the row's ``World`` method, as before). Both run
on one VecEnv, taking turns every few steps with random actions, so the machine's load hits both
alike; the table prints medians of the repeats and their ratio.

The last columns are the median time of ``reset()`` divided by B: what each row's new episode
costs (a new layout drawn, its ``World`` built, its start sampled), and of that the layout's
drawing (``LayoutGenerator.generate_many``) and the row's world (``RowWorlds.set_row``). Episodes end after
``episode.max_cycles`` steps, so at steady state a step pays for B / max_cycles row resets; the
second table steps the largest batch over whole stretches of ``max_cycles`` steps, each holding
one burst of resets (the rows started together), and prints the rate with that burst in it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine_line, print_table

import formation_env
from formation_env.envs.row_worlds import RowWorlds


def measure(batch: int, repeats: int, steps: int) -> tuple[float, float]:
    """Median env-steps/s (direct, through the rows' World methods) of one VecEnv."""
    direct = RowWorlds._direct
    venv = formation_env.make_vec_env("procedural_traps", batch, seed=0)
    venv.reset()
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, (venv.num_envs, venv.action_space.shape[0])).astype(np.float32) for _ in range(8)]
    rates: dict[str, list[float]] = {"direct": [], "rows": []}
    try:
        for r in range(repeats):
            for name in ("direct", "rows") if r % 2 == 0 else ("rows", "direct"):
                RowWorlds._direct = direct if name == "direct" else (lambda self, backend: False)
                venv.step(acts[0])  # one untimed step after the switch
                t0 = time.perf_counter()
                for k in range(steps):
                    venv.step(acts[k % len(acts)])
                rates[name].append(batch * steps / (time.perf_counter() - t0))
    finally:
        RowWorlds._direct = direct
    return float(np.median(rates["direct"])), float(np.median(rates["rows"]))


def _timed(fn, spent: dict[str, float], key: str):
    """``fn`` with the seconds of each call added to ``spent[key]``."""

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[key] += time.perf_counter() - t0

    return wrapper


def reset_ms(batch: int, repeats: int) -> tuple[float, float, float]:
    """Median ms per row of one VecEnv ``reset()``, and of its two largest parts: drawing the
    layouts (``LayoutGenerator.generate_many``, timed by a wrapper around it) and building the rows'
    worlds (``RowWorlds.set_row``)."""
    venv = formation_env.make_vec_env("procedural_traps", batch, seed=0)
    venv.reset()
    spent = {"layout": 0.0, "world": 0.0}
    gen, core_rows = venv.core.procedural, venv.core.world
    gen.generate_many = _timed(gen.generate_many, spent, "layout")  # (generate calls it too)
    core_rows.set_row = _timed(core_rows.set_row, spent, "world")
    times, layout, world = [], [], []
    for _ in range(repeats):
        spent["layout"] = spent["world"] = 0.0
        t0 = time.perf_counter()
        venv.reset()
        times.append(time.perf_counter() - t0)
        layout.append(spent["layout"])
        world.append(spent["world"])
    return tuple(1e3 * float(np.median(x)) / batch for x in (times, layout, world))


def episodes(batch: int, repeats: int, quick: bool) -> list[list[str]]:
    """Rows of the episode table: env-steps/s over stretches of ``episode.max_cycles`` steps
    (random actions, auto-reset), each holding one burst of resets, and the time the core's
    ``reset`` took in each stretch."""
    cycles = 5 if quick else None
    overrides = {"episode.max_cycles": cycles} if cycles else None
    venv = formation_env.make_vec_env("procedural_traps", batch, seed=0, overrides=overrides)
    venv.reset()
    core = venv.core
    length = int(core.max_cycles)
    spent = {"reset": 0.0}
    core.reset = _timed(core.reset, spent, "reset")
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, (venv.num_envs, venv.action_space.shape[0])).astype(np.float32) for _ in range(8)]
    for k in range(min(30, length - 1)):  # off the episode boundary
        venv.step(acts[k % len(acts)])
    out = []
    for _ in range(repeats):
        spent["reset"], ended = 0.0, 0
        t0 = time.perf_counter()
        for k in range(length):
            ended += int(np.count_nonzero(venv.step(acts[k % len(acts)])[2]))
        total = time.perf_counter() - t0
        out.append((batch * length / total, total, spent["reset"], ended // venv.num_robots))
    rate, total, spent_reset, rows = (float(np.median([o[i] for o in out])) for i in range(4))
    return [[
        str(batch), str(length), f"{rate:,.0f}", f"{total:.2f}", f"{spent_reset:.2f}", f"{rows:,.0f}",
        f"{spent_reset / total:.0%}",
    ]]  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 16, 256, 1024])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="smoke run: small batches, one short repeat each")
    args = ap.parse_args()
    batches = [1, 4] if args.quick else args.batch
    repeats = 1 if args.quick else args.repeats
    print("## procedural_traps, make_vec_env: RowWorlds' stacked launches vs the rows' World calls\n")
    print(f"- {machine_line()}; medians of {repeats} interleaved repeats\n")
    rows = []
    for b in batches:
        steps = 2 if args.quick else max(20, 2000 // b)
        fast, slow = measure(b, repeats, steps)
        whole, layout, world = reset_ms(b, repeats)
        rows.append([b, f"{fast:,.0f}", f"{slow:,.0f}", f"{fast / slow:.2f}", f"{whole:.3f}", f"{layout:.3f}", f"{world:.3f}"])
    print_table(
        ["B", "stacked env-steps/s", "row World calls env-steps/s", "ratio", "reset ms / row",
         "of which layout", "of which row world"],
        rows,
    )  # fmt: skip
    print(f"\n### Whole episodes at B = {batches[-1]}: each stretch of max_cycles steps holds one reset burst\n")
    print_table(
        ["B", "steps a stretch", "env-steps/s", "s a stretch", "of which reset, s", "rows reset", "reset share"],
        episodes(batches[-1], repeats, args.quick),
    )  # fmt: skip


if __name__ == "__main__":
    main()
