"""The cold start talks: the first compilation of a process prints one line, once, and
nothing when silenced or when every kernel comes from numba's disk cache."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from formation_env import _jit

pytestmark = pytest.mark.skipif(not _jit.enabled(), reason="numba kernels switched off")

# two different kernels compiled in one process (serial builds: small, quick to compile)
_CODE = """
import numpy as np
from formation_env import _jit
from formation_env.law import _kernels
lam = np.empty((1, 2, 2, 2))
_kernels.lambda_kernel[0](np.zeros((1, 2, 2)), 2.0, 1.0, lam)
out = np.empty((1, 2, 2))
_kernels.block_curvature_kernel[0](np.eye(4)[None], np.ones(2), out)
print("done")
"""


def _run(cache_dir, **env_extra):
    env = dict(os.environ)
    env.pop("FORMATION_ENV_QUIET", None)
    env["NUMBA_CACHE_DIR"] = str(cache_dir)
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", _CODE], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return out.stderr.count(_jit.COMPILE_MESSAGE)


def test_compile_notice_once_per_process(tmp_path):
    assert _run(tmp_path / "cold") == 1  # two kernels compiled, one line
    assert _run(tmp_path / "cold") == 0  # same cache, now warm: nothing compiles, nothing said


def test_compile_notice_silenced(tmp_path):
    assert _run(tmp_path / "quiet", FORMATION_ENV_QUIET="1") == 0


def test_set_quiet_switches_the_notice():
    previous = _jit.set_quiet(True)
    try:
        assert _jit.set_quiet(previous) is True
    finally:
        _jit.set_quiet(previous)


def test_warmup_compiles_both_builds_in_two_processes(tmp_path):
    """From an empty cache, warmup(processes=2) leaves every kernel of the scenario cached: a
    second process then compiles nothing (the child's parallel builds reached the disk cache)."""
    env = dict(os.environ)
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "cache")
    env.pop("FORMATION_ENV_QUIET", None)
    code = (
        "import formation_env; from formation_env import _jit;"
        "formation_env.warmup(scenarios=['paper_circle'], processes=%d); print('compiled', _jit.compiles)"
    )
    first = subprocess.run([sys.executable, "-c", code % 2], env=env, capture_output=True, text=True, timeout=900)
    assert first.returncode == 0, first.stderr
    assert int(first.stdout.split()[-1]) > 0
    assert first.stderr.count(_jit.COMPILE_MESSAGE) == 1  # the child is quiet
    again = subprocess.run([sys.executable, "-c", code % 1], env=env, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stderr
    assert int(again.stdout.split()[-1]) == 0, "the second run compiled kernels: the child's builds were not cached"


def test_an_edited_source_drops_every_cached_kernel(tmp_path):
    """numba checks a cached kernel against its own file only, not the helpers it inlined from
    other modules: the package keeps a digest of its compiled sources and clears its caches when
    it changes (here on a stand-in package tree); files with no compiled code do not count."""
    (tmp_path / "sub" / "__pycache__").mkdir(parents=True)
    (tmp_path / "helpers.py").write_text("@inline\ndef f(x):\n    return x\n")
    (tmp_path / "sub" / "kernels.py").write_text("from helpers import f\nk = kernel(f)\n")
    (tmp_path / "plain.py").write_text("X = 1\n")
    cache = tmp_path / "sub" / "__pycache__"
    for name in ("kernels.k-1.py311.nbi", "kernels.k-1.py311.1.nbc", "kernels.cpython-311.pyc"):
        (cache / name).write_text("x")
    assert _jit._drop_stale_caches(str(tmp_path)) == 2  # no digest yet: numba's files go
    assert sorted(p.name for p in cache.iterdir()) == ["kernels.cpython-311.pyc"]
    (cache / "kernels.k-1.py311.nbi").write_text("x")
    assert _jit._drop_stale_caches(str(tmp_path)) == 0  # nothing changed: the cache stays
    (tmp_path / "plain.py").write_text("X = 2\n")
    assert _jit._drop_stale_caches(str(tmp_path)) == 0  # no compiled code there
    (tmp_path / "helpers.py").write_text("@inline\ndef f(x):\n    return 2 * x\n")  # only the helper
    assert _jit._drop_stale_caches(str(tmp_path)) == 1
    assert not (cache / "kernels.k-1.py311.nbi").exists()
    assert isinstance(_jit.stale_caches_dropped, int)
