"""formation_env: multi-robot formation environments driven by the scalar-field formation law.

import formation_env
env = formation_env.parallel_env("corridor")          # PettingZoo ParallelEnv
aec = formation_env.env("corridor")                   # PettingZoo AEC form
cfg = formation_env.load_config("corridor", overrides={"law.v_max": 2.0})
gym_env = gymnasium.make("formation_env/corridor-v0")  # one controller for the team
"""

from __future__ import annotations

from collections.abc import Mapping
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
):
    """A batched stable-baselines3 VecEnv (``num_envs`` envs × N robots); see :mod:`formation_env.envs.vec`.

    Needs the ``train`` extra (stable-baselines3); imported lazily so ``import formation_env`` stays light.
    """
    from formation_env.envs.vec import make_vec_env as _make

    return _make(scenario, num_envs, seed=seed, overrides=overrides)


def warmup(*, batch: int = 64) -> float:
    """Compile (or load from numba's disk cache) the kernels every scenario uses; returns seconds.

    The first use of a kernel on a machine compiles it (about a minute for all of them, once:
    the code is cached on disk). Call this to pay that up front, for example before starting
    several processes that would otherwise all compile at once.
    """
    import time

    import numpy as np

    from formation_env.envs.core import FormationCore
    from formation_env.world import contacts

    t0 = time.perf_counter()
    contacts.warmup()  # robot–robot contacts, which scenarios at rest need not reach
    configs = [load_config(name) for name in list_scenarios()]
    configs.append(load_config("corridor", {"observation.lidar.rays": 4}))  # the lidar kernels
    for cfg in configs:
        for b in (1, batch):  # the serial and the parallel builds
            core = FormationCore(cfg, b)
            state = core.initial_state([np.random.default_rng(k) for k in range(b)])
            acts = np.zeros((b, core.num_robots, core.action_dim))
            for _ in range(2):
                state, _ = core.step(state, acts)
                core.observe(state)
    return time.perf_counter() - t0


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
