"""Time from ``import formation_env`` to a scenario's first ``step()``, with an empty numba cache
(cold: every kernel the scenario uses is compiled) and with the cache that run left (warm).

    python benchmarks/bench_cold_start.py [--scenarios corridor u_trap] [--repeats 1]

Each measurement runs in a fresh Python process with ``NUMBA_CACHE_DIR`` pointing at a new
temporary directory (cold), then again at the same directory (warm), and prints import,
build + reset and first-step seconds. The compile is CPU-bound: other work on the machine
lengthens the cold column.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

_CHILD = """
import json, sys, time
t0 = time.perf_counter()
import formation_env
t1 = time.perf_counter()
env = formation_env.parallel_env(sys.argv[1])
env.reset(seed=0)
t2 = time.perf_counter()
env.step({a: env.action_space(a).sample() for a in env.agents})
t3 = time.perf_counter()
print(json.dumps([t1 - t0, t2 - t1, t3 - t2, t3 - t0]))
"""


def _run(scenario: str, cache: str) -> list[float]:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "FORMATION_ENV_QUIET": "1"}
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, scenario], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenarios", nargs="+", default=["corridor", "u_trap"])
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _util import print_table

    rows = []
    for name in args.scenarios:
        with tempfile.TemporaryDirectory(prefix="numba-cold-") as cache:
            for label in ("cold", "warm"):
                imp, build, first, total = _run(name, cache)
                rows.append([name, label, f"{imp:.1f}", f"{build:.1f}", f"{first:.2f}", f"{total:.1f}"])
    print(f"load average at the end: {os.getloadavg()[0]:.2f} (1 min)\n")
    print_table(["scenario", "cache", "import [s]", "build + reset [s]", "first step [s]", "total [s]"], rows)


if __name__ == "__main__":
    main()
