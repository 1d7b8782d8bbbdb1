"""formation_env: multi-robot formation environments driven by the scalar-field formation law.

import formation_env
env = formation_env.parallel_env("corridor")          # PettingZoo ParallelEnv
aec = formation_env.env("corridor")                   # PettingZoo AEC form
cfg = formation_env.load_config("corridor", overrides={"law.v_max": 2.0})
gym_env = gymnasium.make("formation_env/corridor-v0")  # one controller for the team
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from formation_env.config import ScenarioConfig, list_scenarios, load_config
from formation_env.envs import (
    CentralizedFormationEnv,
    FormationParallelEnv,
    parallel_env,
    register_envs,
)

__version__ = "0.1.0"


def env(
    scenario: str | Path | Mapping[str, Any] | ScenarioConfig = "paper_circle",
    *,
    render_mode: str | None = None,
    max_cycles: int | None = None,
    overrides: Mapping[str, Any] | None = None,
):
    """The AEC form of :func:`parallel_env` (PettingZoo's converter, with order enforcing)."""
    from pettingzoo.utils.conversions import parallel_to_aec

    return parallel_to_aec(
        parallel_env(scenario, render_mode=render_mode, max_cycles=max_cycles, overrides=overrides)
    )


def make_vec_env(
    scenario: str | Path | Mapping[str, Any] | ScenarioConfig,
    num_envs: int,
    *,
    seed: int | None = None,
    overrides: Mapping[str, Any] | None = None,
    render_mode: str | None = None,
):
    """A batched stable-baselines3 VecEnv (``num_envs`` envs × N robots); see :mod:`formation_env.envs.vec`.

    Needs the ``train`` extra (stable-baselines3); imported lazily so ``import formation_env`` stays light.
    ``render_mode="rgb_array"`` gives frames (``get_images``, SB3's ``VecVideoRecorder``).
    """
    from formation_env.envs.vec import make_vec_env as _make

    return _make(scenario, num_envs, seed=seed, overrides=overrides, render_mode=render_mode)


def warmup(
    *,
    batch: int = 64,
    scenarios: Sequence[str | Path | Mapping[str, Any] | ScenarioConfig] | None = None,
    processes: int | None = None,
) -> float:
    """Compile (or load from numba's disk cache) the kernels every scenario uses; returns seconds.

    The first use of a kernel on a machine compiles it (about a minute for all of them, once:
    the code is cached on disk). Call this to pay that up front, for example before starting
    several processes that would otherwise all compile at once (RLlib's env runners, pytest
    workers). ``scenarios`` limits it to the kernels those scenarios use (default: all shipped
    scenarios, plus lidar).

    ``processes`` (default: 2 where the machine has 2 cores or more): the serial builds (one env)
    are compiled here while a child process compiles the parallel builds (``batch`` envs) into the
    same disk cache — two disjoint sets of kernels, so on 2 cores the cold compile takes about half
    the time. Nothing is compiled twice except a few small helpers both builds inline.
    """
    import time

    t0 = time.perf_counter()
    if scenarios is not None:
        configs = [load_config(s) for s in scenarios]
    else:
        configs = [load_config(name) for name in list_scenarios()]
        configs.append(load_config("corridor", {"observation.lidar.rays": 4}))  # the lidar kernels
        configs.append(load_config("swarm", {"robots.count": 40}))  # large teams' neighbour grid
    from formation_env import _jit

    if processes is None:
        processes = min(2, os.cpu_count() or 1)
    before = _jit.compiles
    if processes >= 2 and _jit.enabled():
        _warm(configs[:1], 1)  # a warm cache compiles nothing here: no child process needed then
    if processes >= 2 and _jit.enabled() and _jit.compiles > before:
        import json
        import subprocess
        import sys

        payload = json.dumps([c.model_dump(mode="json") for c in configs])
        code = f"import sys, json, formation_env; formation_env._warm(json.loads(sys.stdin.read()), {batch})"
        env = {**os.environ, "FORMATION_ENV_QUIET": "1"}  # this process has said it compiles
        child = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, text=True, env=env)
        try:
            child.stdin.write(payload)
            child.stdin.close()
            _warm(configs[1:], 1)
        finally:
            rc = child.wait()
        if rc != 0:  # the child's failure is not fatal: compile its share here
            _warm(configs, batch)
    elif processes >= 2 and _jit.enabled():
        _warm(configs[1:], 1)
        _warm(configs, batch)
    else:
        for b in (1, batch):  # the serial and the parallel builds
            _warm(configs, b)
    return time.perf_counter() - t0


def _warm(configs: Sequence[Any], batch: int) -> None:
    """Run two steps and observations of each scenario at batch size ``batch`` (compiles its kernels)."""
    import numpy as np

    from formation_env.envs import row_worlds
    from formation_env.envs.core import FormationCore
    from formation_env.world import contacts

    contacts.warmup(rows=(batch,))  # robot–robot contacts, which scenarios at rest need not reach
    row_worlds.warmup(rows=(batch,))  # procedural layouts' stacked rows, likewise
    for cfg in configs:
        cfg = load_config(cfg) if not isinstance(cfg, ScenarioConfig) else cfg
        core = FormationCore(cfg, batch)
        state = core.initial_state([np.random.default_rng(k) for k in range(batch)])
        acts = np.zeros((batch, core.num_robots, core.action_dim))
        for _ in range(2):
            state, out = core.step(state, acts)
            core.observe(state)
        _ = out.multipliers  # computed on first read (law.step._hol_multipliers): compile it too


def runtime_info() -> dict[str, Any]:
    """What runs the compiled kernels: on or off, numba's version, the threading layer (``tbb``
    where the ``tbb`` wheel is installed), whether parallel launches are thread-safe, threads."""
    from formation_env import _jit

    return _jit.runtime_info()


register_envs()

__all__ = [
    "CentralizedFormationEnv",
    "FormationParallelEnv",
    "ScenarioConfig",
    "__version__",
    "env",
    "list_scenarios",
    "load_config",
    "make_vec_env",
    "parallel_env",
    "runtime_info",
    "warmup",
]
