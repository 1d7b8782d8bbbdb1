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

Threading layer. RL code forks (SubprocVecEnv, multiprocessing) and steps envs from several
threads, so the parallel builds need a layer that is fork-safe *and* thread-safe: TBB. The
``tbb`` wheel installs ``libtbb.so.12`` into ``<prefix>/lib``, where the dynamic loader does
not look inside a virtual environment, and numba would then fall back silently to its
``workqueue`` layer (fork-safe, but it aborts the process when two threads launch parallel
kernels at once). This module therefore loads the wheel's library itself before numba picks a
layer. Where no TBB can be had, parallel launches are serialised by a lock, so concurrent
threads wait for each other instead of crashing. :func:`runtime_info` says what runs.

Cold start. numba compiles a kernel at its first call and caches the machine code on disk;
the first use on a machine therefore pauses (about a minute for every kernel). The first
compilation in a process prints one line to stderr saying so, unless
``FORMATION_ENV_QUIET=1`` is set or :func:`set_quiet` was called.
"""

from __future__ import annotations

import ctypes
import os
import sys
import threading
import types
from typing import Any

import numpy as np

try:  # numba is a dependency; the guard keeps the package importable without it
    import numba as _nb
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _nb = None

PARALLEL_MIN_ROWS = 64

#: what the first compilation of a process prints (to stderr, once)
COMPILE_MESSAGE = (
    "formation_env: compiling numba kernels on first use (about 4 minutes for all of them on "
    "a 2-core machine, under a minute for one scenario); the code is cached on disk, so this "
    "happens once. "
    "Set FORMATION_ENV_QUIET=1 to hide this line."
)


def _tbb_library() -> str | None:
    """Path of the TBB runtime that the ``tbb`` wheel installed, or ``None``."""
    try:
        from importlib import metadata

        dist = metadata.distribution("tbb")
    except Exception:
        return None
    wanted = {"linux": "libtbb.so.12", "darwin": "libtbb.12.dylib", "win32": "tbb12.dll"}
    name = wanted.get(sys.platform, "libtbb.so.12")
    for f in dist.files or ():
        if f.name == name:
            path = str(dist.locate_file(f))
            if os.path.exists(path):
                return os.path.realpath(path)
    return None


_tbb_loaded: str | None = None
_tbb_error: str | None = None


def _preload_tbb() -> None:
    """Load the wheel's TBB runtime (RTLD_GLOBAL) so that numba's tbbpool extension finds it."""
    global _tbb_loaded, _tbb_error
    path = _tbb_library()
    if path is None:
        _tbb_error = "the tbb package is not installed"
        return
    try:
        ctypes.CDLL(path, mode=getattr(ctypes, "RTLD_GLOBAL", 0))
        _tbb_loaded = path
    except OSError as exc:  # pragma: no cover - a broken wheel
        _tbb_error = f"{path}: {exc}"


if _nb is not None and "NUMBA_THREADING_LAYER" not in os.environ:
    # fork-safe layers only (tbb, else workqueue): GNU OpenMP kills a child forked after the
    # parent ran a parallel kernel. Setting NUMBA_THREADING_LAYER yourself takes precedence.
    _nb.config.THREADING_LAYER = "forksafe"
if _nb is not None:
    _preload_tbb()


_enabled = _nb is not None and os.environ.get("FORMATION_ENV_JIT", "1") != "0"
_quiet = os.environ.get("FORMATION_ENV_QUIET", "0") not in ("", "0")
_announced = False
_announce_lock = threading.Lock()
_announce_stream = None  # where the notice goes (None: sys.stderr at the time)
#: kernels of this package compiled in this process (disk-cache misses)
compiles = 0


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


def set_quiet(flag: bool = True) -> bool:
    """Silence (or restore) the one-line compile notice; returns the previous setting."""
    global _quiet
    previous, _quiet = _quiet, bool(flag)
    return previous


def _announce(stream=None) -> None:
    """Print :data:`COMPILE_MESSAGE` once per process (not when quiet)."""
    global _announced
    with _announce_lock:
        if _announced or _quiet:
            return
        _announced = True
    out = stream or _announce_stream or sys.stderr
    try:
        print(COMPILE_MESSAGE, file=out, flush=True)
    except Exception:  # pragma: no cover - a closed stream must not break a step
        pass


# ----------------------------------------------------------------------------- stale disk caches

#: where the digest of the kernels' sources is kept, beside numba's own cache files
_DIGEST_FILE = "kernel_sources.sha256"


#: what marks a source that defines compiled code (``_jit.kernel`` / ``inline`` or numba itself)
_COMPILED_MARKS = (b"@inline", b"kernel(", b"njit", b"numba")


def _package_sources(root: str) -> list[tuple[str, bytes]]:
    """(path, text) of every ``.py`` file under ``root`` that defines compiled code, sorted:
    kernels inline helpers from other modules, and only these files can change machine code."""
    out = []
    for base, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for f in sorted(files):
            if f.endswith(".py"):
                path = os.path.join(base, f)
                with open(path, "rb") as fh:
                    text = fh.read()
                if any(mark in text for mark in _COMPILED_MARKS):
                    out.append((path, text))
    return out


def _drop_stale_caches(root: str | None = None) -> int:
    """Delete this package's (or ``root``'s) numba cache files when any of its sources that define
    compiled code changed since they were written; returns how many were deleted.

    numba checks a cached kernel against its own source file only, not against the helpers it
    inlined from other modules: after an edit to, say, ``law/_kernels.py`` (or an upgrade that
    changes only that file), kernels of ``law/_constrained.py`` would load the old helper's
    machine code. So the digest of every source of the package is kept beside the caches and a
    different digest clears them all. Caches numba keeps outside the package (a read-only
    install) are not seen; there ``NUMBA_CACHE_DIR`` per version, or its removal, does it.
    """
    import hashlib

    root = root or os.path.dirname(os.path.abspath(__file__))
    digest = hashlib.sha256()
    for path, text in _package_sources(root):
        digest.update(os.path.relpath(path, root).encode())
        digest.update(text)
    want = digest.hexdigest()
    stamp = os.path.join(root, "__pycache__", _DIGEST_FILE)
    try:
        with open(stamp) as fh:
            if fh.read().strip() == want:
                return 0
    except OSError:
        pass
    dropped = 0
    for base, _dirs, files in os.walk(root):
        if os.path.basename(base) != "__pycache__":
            continue
        for f in files:
            if f.endswith((".nbi", ".nbc")):
                try:
                    os.remove(os.path.join(base, f))
                    dropped += 1
                except OSError:
                    pass
    try:
        os.makedirs(os.path.dirname(stamp), exist_ok=True)
        tmp = f"{stamp}.{os.getpid()}"
        with open(tmp, "w") as fh:
            fh.write(want + "\n")
        os.replace(tmp, stamp)
    except OSError:  # a read-only install: numba caches elsewhere (or not at all)
        pass
    return dropped


if _nb is not None:
    #: numba cache files of this package deleted at import because a source had changed
    stale_caches_dropped = _drop_stale_caches()

if _nb is not None:
    from numba.core import event as _event

    class _CompileNotice(_event.Listener):
        """Announces the first compilation (a disk-cache miss) of one of this package's kernels."""

        def on_start(self, event) -> None:
            global compiles
            data = event.data or {}
            disp = data.get("dispatcher")
            mod = getattr(getattr(disp, "py_func", None), "__module__", "") or ""
            if mod.startswith("formation_env"):
                compiles += 1
                _announce()

        def on_end(self, event) -> None:
            pass

    _event.register("numba:compile", _CompileNotice())


# ----------------------------------------------------------------------------- threading layer

_layer: str | None = None
_layer_lock = threading.Lock()
_launch_lock = threading.RLock()


def _probe(out):  # pragma: no cover - compiled
    for i in _nb.prange(out.shape[0]):
        out[i] = i


_probe_kernel = _nb.njit(cache=True, parallel=True)(_probe) if _nb is not None else None


def threading_layer() -> str:
    """The threading layer numba runs the parallel kernels on (``"tbb"``, ``"workqueue"``,
    ``"omp"``), initialising it if no parallel kernel has run yet; ``"none"`` without numba."""
    global _layer
    if _nb is None:
        return "none"
    if _layer is None:
        with _layer_lock:
            if _layer is None:
                _probe_kernel(np.empty(4))
                _layer = str(_nb.threading_layer())
    return _layer


def thread_safe() -> bool:
    """Whether two Python threads may launch parallel kernels at the same time (TBB, OpenMP).

    Under ``workqueue`` they may not: :func:`pick` then serialises parallel launches."""
    return threading_layer() in ("tbb", "omp")


def runtime_info() -> dict[str, Any]:
    """What runs the kernels: whether they are on, numba's version, its threading layer, the
    TBB runtime loaded (or why none), whether parallel launches are thread-safe, and the
    thread count."""
    info: dict[str, Any] = {
        "jit": enabled(),
        "numba": None if _nb is None else _nb.__version__,
        "threading_layer": threading_layer(),
        "tbb_library": _tbb_loaded,
        "thread_safe": False,
        "threads": 1 if _nb is None else int(_nb.get_num_threads()),
    }
    if _tbb_loaded is None:
        info["tbb_missing_because"] = _tbb_error
    if _nb is not None:
        info["thread_safe"] = thread_safe()
    return info


class _Serialised:
    """A parallel build called under a process-wide lock (for thread-unsafe layers)."""

    __slots__ = ("fn",)

    def __init__(self, fn) -> None:
        self.fn = fn

    def __call__(self, *args):
        with _launch_lock:
            return self.fn(*args)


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
    twin.__module__ = fn.__module__
    return (
        _nb.njit(cache=True, nogil=True)(fn),
        _nb.njit(cache=True, nogil=True, parallel=True)(twin),
    )


_safe: bool | None = None


def pick(pair, rows: int):
    """The serial build below :data:`PARALLEL_MIN_ROWS` rows, else the parallel one (behind a
    lock when the threading layer is not thread-safe)."""
    global _safe
    if rows < PARALLEL_MIN_ROWS:
        return pair[0]
    if _safe is None:
        _safe = thread_safe()
    return pair[1] if _safe else _Serialised(pair[1])


def inline(fn):
    """Compile a per-row helper called from kernels."""
    if _nb is None:  # pragma: no cover
        return fn
    return _nb.njit(cache=True, nogil=True, inline="never")(fn)


prange = _nb.prange if _nb is not None else range


def nchunk(rows: int) -> int:
    """Chunks of ``rows`` for a kernel that loops ``for c in prange(nchunk)`` over contiguous
    chunks of rows with one set of scratch buffers per chunk: one for the serial build (below
    :data:`PARALLEL_MIN_ROWS`), a few per thread for the parallel one. Scratch allocated per row
    inside a ``prange`` loop costs the parallel builds a third of their time on small rows
    (measured: the free span at B = 1024, 8 coordinates, 2.77 ms against 1.97 ms chunked); the
    per-row arithmetic, and so the result, is the same however the rows are chunked."""
    if rows < PARALLEL_MIN_ROWS:
        return 1
    threads = _nb.get_num_threads() if _nb is not None else 1
    return min(rows, 8 * threads)


@inline
def chunk(c, nchunk, nb):  # pragma: no cover - compiled
    """Rows [lo, hi) of chunk ``c`` of ``nchunk`` over ``nb`` rows (int64 whatever the loop
    index type)."""
    ci = np.int64(c)
    return (ci * nb) // nchunk, ((ci + 1) * nb) // nchunk
