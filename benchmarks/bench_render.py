"""Frames per second of the renderer (rgb_array, 512 × 512), with and without overlays.

    python benchmarks/bench_render.py [--quick] [--size W H]

For ``corridor`` (4 robots) and ``swarm`` (20 robots) it rolls the pure law forward 60 steps,
then times ``Renderer.render(state, last)`` cycling through those states (trails full):

* ``base``: obstacles, robots, formation graph, constraints, goal, trails, plus the default
  overlays (collision / residual markers, text panel);
* ``+ arrows, lidar``: also the h and velocity arrows and 16 lidar rays per robot;
* ``+ heat map``: also the φ_ext heat map and contours of these static fields, cached after
  the first frame (its one-off cost is the ``first frame`` column);
* ``moving_goal`` with the heat map, for contrast: its obstacles and goal move, so the map
  is recomputed every frame.

Each number is the median of repeats (``benchmarks/_util.median_time``), frame to ndarray
included.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import median_time, print_table

import formation_env
from formation_env.render import Renderer

VARIANTS = {
    "base": ("markers", "text"),
    "+ arrows, lidar": ("markers", "text", "span", "velocity", "lidar"),
    "+ heat map": ("markers", "text", "heatmap", "contours"),
}


def states(name: str, steps: int = 60):
    env = formation_env.parallel_env(name)
    env.reset(seed=0)
    zero = {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.possible_agents}
    out = []
    for _ in range(steps):
        if not env.agents:
            break
        env.step({a: zero[a] for a in env.agents})
        out.append((env.core_state, dict(env._last)))
    return env, out


def measure(env, trace, overlays, size, repeats: int, min_time: float) -> tuple[float, float]:
    """(first frame [ms], frames/s afterwards) of a fresh renderer."""
    r = Renderer(env.core, size=size, overlays=overlays)
    t0 = time.perf_counter()
    r.render(*trace[0])
    first = 1e3 * (time.perf_counter() - t0)
    k = [0]

    def one() -> None:
        k[0] = (k[0] + 1) % len(trace)
        r.render(*trace[k[0]])

    for s in trace:  # fill the trails
        r.render(*s)
    return first, 1.0 / median_time(one, repeats=repeats, min_time=min_time)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="fewer, shorter repeats")
    ap.add_argument("--size", type=int, nargs=2, default=(512, 512), metavar=("W", "H"))
    args = ap.parse_args()
    repeats, min_time = (3, 0.1) if args.quick else (7, 0.4)
    size = tuple(args.size)
    rows = []
    cases = [(n, v) for n in ("corridor", "swarm") for v in VARIANTS] + [
        ("moving_goal", "+ heat map")
    ]
    traces = {}
    for name, variant in cases:
        if name not in traces:
            traces[name] = states(name)
        env, trace = traces[name]
        first, fps = measure(env, trace, VARIANTS[variant], size, repeats, min_time)
        rows.append(
            [name, env.core.num_robots, variant, f"{first:.1f}", f"{fps:.0f}", f"{1e3 / fps:.2f}"]
        )
    print(f"Renderer, rgb_array {size[0]}x{size[1]}, median of {repeats} repeats\n")
    print_table(
        ["scenario", "robots", "overlays", "first frame [ms]", "frames/s", "ms/frame"], rows
    )


if __name__ == "__main__":
    main()
