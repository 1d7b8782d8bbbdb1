"""The parallel kernels survive what RL code does with processes and threads.

A child forked after the parent ran a parallel kernel (SB3's SubprocVecEnv, multiprocessing)
must work — GNU OpenMP would kill it — and batched cores stepped from several Python threads
at once must not abort (numba's workqueue layer would: there the package serialises parallel
launches). In a virtual environment with the ``tbb`` wheel the layer must be TBB: the package
loads the wheel's ``libtbb`` itself, which the loader would not find in ``<venv>/lib``.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import subprocess
import sys
import textwrap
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


def _tbb_wheel_installed() -> bool:
    from importlib import metadata

    try:
        metadata.version("tbb")
    except metadata.PackageNotFoundError:
        return False
    return True


def test_threading_layer_is_reported():
    info = formation_env.runtime_info()
    print(f"threading layer: {info['threading_layer']} ({info})")  # shown with -rP
    assert info["threading_layer"] in ("tbb", "workqueue", "omp")
    assert info["thread_safe"] == (info["threading_layer"] in ("tbb", "omp"))
    if _tbb_wheel_installed():
        assert info["tbb_library"] is not None and os.path.exists(info["tbb_library"])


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


def test_tbb_layer_in_a_venv_without_library_path():
    """The ``tbb`` wheel's library is found without LD_LIBRARY_PATH (a fresh venv's situation)."""
    if not _tbb_wheel_installed():
        pytest.skip("no TBB wheel for this platform: parallel launches are serialised instead")
    env = {k: v for k, v in os.environ.items() if k not in ("LD_LIBRARY_PATH", "NUMBA_THREADING_LAYER")}
    code = "import formation_env; print(formation_env.runtime_info()['threading_layer'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "tbb", out.stdout + out.stderr


def test_parallel_kernels_from_several_threads():
    _rollout(1)
    if _tbb_wheel_installed():
        assert _jit.threading_layer() == "tbb", f"TBB is installed but numba uses {_jit.threading_layer()!r}"
    out: list[float] = []
    threads = [threading.Thread(target=lambda: out.append(_rollout())) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(out) == 3 and len(set(out)) == 1


_THREADED_VECS = textwrap.dedent(
    """
    import threading, numpy as np, formation_env
    from formation_env import _jit
    print("layer", _jit.threading_layer(), "safe", _jit.thread_safe(), flush=True)
    def run(k, out):
        venv = formation_env.make_vec_env("corridor", num_envs=64, seed=k)
        venv.reset()
        acts = np.full((venv.num_envs, 2), 0.3, dtype=np.float32)
        for _ in range(20):
            obs, rew, done, infos = venv.step(acts)
        out[k] = float(np.abs(obs).sum())
    out = {}
    ts = [threading.Thread(target=run, args=(k, out)) for k in range(3)]
    [t.start() for t in ts]; [t.join() for t in ts]
    assert len(out) == 3, out
    print("ok", out, flush=True)
    """
)


@pytest.mark.parametrize("layer", [None, "workqueue"])
def test_one_vec_env_per_thread(layer):
    """Three threads each step their own batched VecEnv: no abort under TBB, nor under the
    thread-unsafe workqueue layer (the package serialises parallel launches there)."""
    env = dict(os.environ)
    env.pop("NUMBA_THREADING_LAYER", None)
    if layer is not None:
        env["NUMBA_THREADING_LAYER"] = layer
    out = subprocess.run(
        [sys.executable, "-c", _THREADED_VECS], env=env, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, f"rc {out.returncode}\n{out.stdout}\n{out.stderr[-3000:]}"
    assert "ok" in out.stdout
    if layer == "workqueue":
        assert "layer workqueue safe False" in out.stdout
