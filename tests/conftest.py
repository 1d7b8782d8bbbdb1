"""Compile the numba kernels once, in the controlling process, before test workers start.

With ``pytest -n 2`` on a machine without numba's disk cache, both workers would otherwise
compile the same kernels at the same moment and race to write the cache.
"""

from __future__ import annotations


def pytest_configure(config) -> None:
    if hasattr(config, "workerinput"):  # a pytest-xdist worker: the controller has compiled
        return
    from formation_env import _jit, warmup

    if _jit.enabled():
        warmup()
