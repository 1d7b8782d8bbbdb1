"""Which symmetric eigensolver for which size (issue 15 item 2).

The package's own solver (:func:`formation_env.law._kernels._sym_eig`, EISPACK's tred2/tql2
compiled per batch row) beats LAPACK on the small matrices of a team: no workspace queries, no
copies, nothing to dispatch. Its O(n³) loops are scalar, though, and from a few dozen
coordinates LAPACK (``numpy.linalg.eigh``: blocked Householder reduction and divide and conquer)
is faster: measured on a 2-core machine, 2.7 against 7.8 µs at n = 6, 143 against 130 µs at
n = 40, 33 against 7 ms at n = 200 (``benchmarks/bench_eig.py`` prints the table and the
crossover). :data:`EIG_CROSSOVER` is that crossover; :func:`sym_eig_auto` and the span's T = I
path (:func:`formation_env.law.span._span_compiled`) dispatch on it, so the compiled path and the
large-matrix path share one rule. Code that needs an eigensolver inside a compiled kernel (small
constrained blocks) calls ``_sym_eig`` directly and should keep below the crossover.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os

import numpy as np

from formation_env import _jit
from formation_env.law import _kernels

__all__ = ["EIG_CROSSOVER", "lapack_eigh", "newton_direction", "sym_eig_auto", "use_lapack"]

#: matrices of more rows than this go to LAPACK (numpy.linalg.eigh); re-measure with
#: ``python benchmarks/bench_eig.py`` when either solver changes
EIG_CROSSOVER = 40


def _openblas_local_threads(package: str = "numpy"):
    """``package``'s OpenBLAS ``openblas_set_num_threads_local`` (OpenBLAS ≥ 0.3.27: per calling
    thread, returns the previous count), or ``None`` where it links another BLAS (numpy's wheel
    and SciPy's each bundle their own OpenBLAS)."""
    try:
        mod = __import__(package)
    except ImportError:  # pragma: no cover - scipy is a dependency
        return None
    libs = os.path.join(os.path.dirname(mod.__file__), os.pardir, f"{package}.libs")
    for path in sorted(glob.glob(os.path.join(libs, "*openblas*"))):
        try:
            fn = ctypes.CDLL(path).openblas_set_num_threads_local
        except (OSError, AttributeError):
            continue
        fn.argtypes, fn.restype = [ctypes.c_int], ctypes.c_int
        return fn
    return None


_set_local_threads = _openblas_local_threads()


def lapack_eigh(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``numpy.linalg.eigh`` with numpy's BLAS on one thread for the call (where it can be told so).

    The package's parallelism is numba's; BLAS threads beside it (or beside other processes on a
    shared machine) oversubscribe the cores: measured on a loaded 2-core machine, n = 30 took
    32 ms with OpenBLAS's default threads and 0.1 ms on one.
    """
    if _set_local_threads is None:
        return np.linalg.eigh(a)
    before = _set_local_threads(1)
    try:
        return np.linalg.eigh(a)
    finally:
        _set_local_threads(before)


def use_lapack(n: int) -> bool:
    """Whether an n × n symmetric eigenproblem goes to LAPACK (else the compiled tred2/tql2)."""
    return n > EIG_CROSSOVER or not _jit.enabled()


def _eig_rows(a, w, v):  # pragma: no cover - compiled
    nb, n = a.shape[0], a.shape[1]
    for b in _jit.prange(nb):
        _kernels._sym_eig(a[b], w[b], v[b], np.empty(n))


_eig_kernel = _jit.kernel(_eig_rows)


def sym_eig_auto(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (B, n) ascending and orthonormal eigenvectors (B, n, n) (columns) of the
    symmetric matrices ``a`` (B, n, n), by the solver that is faster at this size."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    b, n = a.shape[0], a.shape[-1]
    if use_lapack(n):
        return lapack_eigh(a)
    w, v = np.empty((b, n)), np.empty((b, n, n))
    _jit.pick(_eig_kernel, b)(a, w, v)
    return w, v


# ----------------------------------------------------------------------------- the span direction without the modes


def _reflect(c, tau, x, transpose):  # pragma: no cover - compiled
    """x ← Qᵀx (``transpose``) or Qx in place, Q = H(1)⋯H(n−1) from LAPACK's dsytrd (lower):
    H(i) = I − τ_i v vᵀ, v = (0, …, 0, 1, c[i+2:, i]) with the 1 at i + 1."""
    n = x.shape[0]
    for k in range(n - 1):
        i = k if transpose else n - 2 - k
        s = x[i + 1]
        for r in range(i + 2, n):
            s += c[r, i] * x[r]
        s *= tau[i]
        x[i + 1] -= s
        for r in range(i + 2, n):
            x[r] -= s * c[r, i]


_reflect_kernel = _jit.kernel(_reflect)[0]  # one vector: the serial build


@functools.cache
def _scipy_one_thread_setter():
    """SciPy's OpenBLAS thread setter (looked up once), or ``None``."""
    return _openblas_local_threads("scipy")


@functools.cache
def _dsytrd_lwork(n: int) -> int:
    from scipy.linalg import lapack

    return int(lapack.dsytrd_lwork(n)[0])


def newton_direction(c: np.ndarray, q: np.ndarray, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues μ (B, n) ascending of the symmetric ``c`` (B, n, n) (its lower triangle is
    read) and −U diag(1/max(|μ|, floor)) Uᵀ q (B, n), U its orthonormal eigenvectors, without
    forming U.

    The span direction of a large free team needs its modes only through this one vector:
    Householder tridiagonalisation C = Q T Qᵀ (LAPACK dsytrd), the eigenpairs of the
    tridiagonal T by divide and conquer (dstevd), and Q applied to two vectors, O(n²) — against
    dsyevd's back-transformation of all n eigenvectors through Q. The span at n = 100–200 takes
    0.7–0.8× the time of the span through ``numpy.linalg.eigh`` (one core; two runs of
    ``benchmarks/bench_eig.py``, which prints both: 3.2 against 4.6 ms at n = 200). A row where LAPACK reports a failure falls back
    to :func:`lapack_eigh`.
    """
    from scipy.linalg import lapack

    setter = _scipy_one_thread_setter()
    b, n = q.shape
    mu, out = np.empty((b, n)), np.empty((b, n))
    lwork = _dsytrd_lwork(n)
    before = setter(1) if setter is not None else None
    try:
        for r in range(b):
            t, d, e, tau, info = lapack.dsytrd(c[r], lower=1, lwork=lwork)
            if info == 0:
                w, z, info = lapack.dstevd(d, e, compute_v=1)
            if info != 0:  # pragma: no cover - LAPACK failures are not reproducible on purpose
                w, u = lapack_eigh(c[r : r + 1])
                mu[r] = w[0]
                out[r] = -u[0] @ ((u[0].T @ q[r]) / np.maximum(np.abs(w[0]), floor))
                continue
            y = np.array(q[r], dtype=np.float64)
            _reflect_kernel(t, tau, y, True)
            x = -(z @ ((z.T @ y) / np.maximum(np.abs(w), floor)))
            _reflect_kernel(t, tau, x, False)
            mu[r], out[r] = w, x
    finally:
        if setter is not None:
            setter(before)
    return mu, out
