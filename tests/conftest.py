"""Compile the numba kernels once, in the controlling process, before test workers start.

With ``pytest -n 2`` on a machine without numba's disk cache, both workers would otherwise
compile the same kernels at the same moment and race to write the cache. The controller says
so when it compiles (the one-line notice of :mod:`formation_env._jit`), and the summary names
the threading layer the parallel kernels ran on and how long the warm-up took (pytest's own
duration starts after it).
"""

from __future__ import annotations

import sys
import time

_WARMUP: dict[str, float] = {}


def pytest_configure(config) -> None:
    if hasattr(config, "workerinput"):  # a pytest-xdist worker: the controller has compiled
        return
    from formation_env import _jit, warmup

    if _jit.enabled():
        t0 = time.perf_counter()
        # the notice goes to the real stderr: pytest's capture is not yet showing output here
        _jit._announce_stream = sys.__stderr__
        warmup()
        _WARMUP["seconds"] = time.perf_counter() - t0


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    if hasattr(config, "workerinput"):
        return
    from formation_env import _jit

    info = _jit.runtime_info()
    if not info["jit"]:
        terminalreporter.write_line("formation_env: compiled kernels off (numpy reference)")
        return
    line = (
        f"formation_env: numba {info['numba']}, threading layer {info['threading_layer']!r} "
        f"({'thread-safe' if info['thread_safe'] else 'parallel launches serialised'}), "
        f"{info['threads']} threads"
    )
    if "seconds" in _WARMUP:
        line += f"; kernel warm-up before the tests took {_WARMUP['seconds']:.0f} s"
    terminalreporter.write_line(line)
