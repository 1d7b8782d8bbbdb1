"""The parallel kernels survive what RL code does with processes and threads.

A child forked after the parent ran a parallel kernel (SB3's SubprocVecEnv, multiprocessing)
must work — GNU OpenMP would kill it — and batched cores stepped from several Python threads
at once must not abort (numba's workqueue layer would).
"""

from __future__ import annotations

import multiprocessing as mp
import threading

import numpy as np
import pytest

import formation_env
from formation_env import _jit
from formation_env.envs.core import FormationCore

pytestmark = pytest.mark.skipif(not _jit.enabled(), reason="numba kernels switched off")
B = 2 * _jit.PARALLEL_MIN_ROWS  # large enough for the parallel builds


def _rollout(steps: int = 5) -> float:
    core = FormationCore(formation_env.load_config("corridor"), B)
    state = core.initial_state([np.random.default_rng(k) for k in range(B)])
    for _ in range(steps):
        state, _ = core.step(state, np.full((B, core.num_robots, 2), 0.2))
    return float(state.law.pos.sum())


def _child(q) -> None:
    q.put(_rollout())


def test_forked_child_after_parallel_kernels():
    import numba

    want = _rollout()  # the parent has launched the thread pool
    assert numba.threading_layer() in ("tbb", "workqueue", "omp")
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(q,))
    p.start()
    p.join(120)
    assert p.exitcode == 0, f"forked child died (exit code {p.exitcode}, layer {numba.threading_layer()})"
    assert q.get(timeout=5) == want


def test_parallel_kernels_from_several_threads():
    import numba

    _rollout(1)
    if numba.threading_layer() != "tbb":
        from importlib import metadata

        try:
            metadata.version("tbb")
        except metadata.PackageNotFoundError:
            pytest.skip("no TBB wheel for this platform: parallel kernels are fork-safe, not thread-safe")
        pytest.fail(f"TBB is installed but numba uses {numba.threading_layer()!r}")
    out: list[float] = []
    threads = [threading.Thread(target=lambda: out.append(_rollout())) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(out) == 3 and len(set(out)) == 1
