"""Compiled kernels (numba) for the hot loops of the law, with the numpy code as reference.

The numpy implementations in :mod:`formation_env.law` are the definition; the kernels here
compute the same quantities row by row (one batch row per loop iteration, so a batch of k
rows equals k runs of one, bit for bit) and the tests compare the two on random inputs.
Set ``FORMATION_ENV_JIT=0`` before import (or call :func:`set_enabled`) to run the numpy
reference everywhere, for example to debug; without numba it is used automatically.

Each kernel exists in a serial and a parallel (``prange`` over rows, numba's thread pool)
build; :func:`pick` chooses the parallel one from :data:`PARALLEL_MIN_ROWS` rows up, where
waking the threads pays. Both builds run the same per-row code without fast-math, so their
results agree bit for bit.
"""

from __future__ import annotations

import os
import types

try:  # numba is a dependency; the guard keeps the package importable without it
    import numba as _nb
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _nb = None

PARALLEL_MIN_ROWS = 64

if _nb is not None and "NUMBA_THREADING_LAYER" not in os.environ:
    # RL code forks (SubprocVecEnv, multiprocessing): GNU OpenMP kills a child forked after
    # the parent ran a parallel kernel, so ask numba for a fork-safe layer (TBB, a dependency
    # where wheels exist, which is thread-safe as well; else its own workqueue). Setting
    # NUMBA_THREADING_LAYER yourself takes precedence.
    _nb.config.THREADING_LAYER = "forksafe"


_enabled = _nb is not None and os.environ.get("FORMATION_ENV_JIT", "1") != "0"


def enabled() -> bool:
    """True when the compiled kernels are used: numba importable and ``FORMATION_ENV_JIT`` not
    ``0`` when the package was imported (or as last set by :func:`set_enabled`)."""
    return _enabled


def set_enabled(flag: bool) -> bool:
    """Switch the compiled kernels on or off at run time (off: the numpy reference); returns the
    previous setting. Switching on without numba raises ``ImportError``."""
    global _enabled
    if flag and _nb is None:
        raise ImportError("formation_env: the compiled kernels need numba (pip install numba)")
    previous, _enabled = _enabled, bool(flag)
    return previous


def kernel(fn):
    """Compile ``fn`` (an outer loop written with :func:`prange`) as a (serial, parallel) pair.

    The parallel build compiles a copy of ``fn`` under another qualified name: numba's disk
    cache is keyed by the function's name and signature, not by the ``parallel`` flag, so two
    builds of one function would load each other's cached code.
    """
    if _nb is None:  # pragma: no cover
        return (fn, fn)
    twin = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
    twin.__qualname__ = fn.__qualname__ + "__parallel"
    twin.__doc__ = fn.__doc__
    return (
        _nb.njit(cache=True, nogil=True)(fn),
        _nb.njit(cache=True, nogil=True, parallel=True)(twin),
    )


def inline(fn):
    """Compile a per-row helper called from kernels."""
    if _nb is None:  # pragma: no cover
        return fn
    return _nb.njit(cache=True, nogil=True, inline="never")(fn)


def pick(pair, rows: int):
    return pair[1] if rows >= PARALLEL_MIN_ROWS else pair[0]


prange = _nb.prange if _nb is not None else range
