"""Small timing helpers shared by the benchmark scripts (medians of repeats, tables, loops).

The step loops here are shared by formation_env's rows and its peers' rows (MPE2 through the
same PettingZoo loop), so both sides of a ratio pay the same harness overhead.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def median_time(fn: Callable[[], object], *, repeats: int = 5, min_time: float = 0.2) -> float:
    """Median over ``repeats`` of the mean time of one call, each repeat running ≥ ``min_time`` s."""
    fn()  # warm-up
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t0
        if dt >= min_time / 4 or n >= 1 << 20:
            break
        n *= 2
    n = max(1, int(n * (min_time / max(dt, 1e-9))))
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        samples.append((time.perf_counter() - t0) / n)
    return statistics.median(samples)


def print_table(headers: list[str], rows: list[list[object]], *, left: int = 0) -> None:
    """Print a Markdown table (the first ``left`` columns left-aligned, the others right-aligned)."""
    cells = [[str(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    print("| " + " | ".join(h.ljust(w) for h, w in zip(headers, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in cells:
        print("| " + " | ".join(c.ljust(w) if i < left else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))) + " |")


def timed_loop(
    step: Callable[[int], object],
    steps: int,
    budget: float,
    *,
    min_steps: int = 1,
    chunk: int = 1,
    sync: Callable[[], object] | None = None,
) -> tuple[int, float]:
    """Call ``step(k)`` for k = 0, 1, … until ``steps`` calls or ``budget`` seconds, whichever
    comes first (but at least ``min_steps``); returns (calls made, seconds).

    ``chunk``: check the clock every ``chunk`` calls (after ``sync()``, for asynchronous
    dispatch such as jax's, so the time covers finished work).
    """
    t0 = time.perf_counter()
    k = 0
    while k < steps:
        for _ in range(min(chunk, steps - k)):
            step(k)
            k += 1
        if sync is not None:
            sync()
        if k >= min_steps and time.perf_counter() - t0 > budget:
            break
    return k, time.perf_counter() - t0


def pettingzoo_stepper(env: Any, *, seed: int = 0, num_actions: int = 256) -> Callable[[int], None]:
    """A ``step(k)`` for :func:`timed_loop` over a PettingZoo ``ParallelEnv``: random actions
    (sampled up front from each agent's Box, so sampling is not timed) and auto-reset."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    acts = []
    for _ in range(num_actions):
        row = {}
        for a, sp in spaces.items():
            if hasattr(sp, "low"):
                row[a] = rng.uniform(sp.low, sp.high).astype(sp.dtype)
            else:  # a Discrete space
                row[a] = sp.sample()
        acts.append(row)

    def step(k: int) -> None:
        if not env.agents:
            env.reset()
        a = acts[k % num_actions]
        env.step({ag: a[ag] for ag in env.agents})

    return step


def vec_stepper(venv: Any, *, seed: int = 0, num_actions: int = 8) -> Callable[[int], None]:
    """A ``step(k)`` over an SB3 ``VecEnv`` with random actions in [-1, 1] sampled up front."""
    rng = np.random.default_rng(seed)
    shape = (venv.num_envs, venv.action_space.shape[0])
    acts = [rng.uniform(-1, 1, shape).astype(np.float32) for _ in range(num_actions)]

    def step(k: int) -> None:
        venv.step(acts[k % num_actions])

    return step


def machine_line() -> str:
    """One line on where and under what load a run happened."""
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return (
        f"{time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__}; load average {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} (1 / 5 / 15 min)"
    )


def load_now() -> float:
    """The 1-minute load average (NaN where the OS has none)."""
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
