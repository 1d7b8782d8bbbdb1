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


@_jit.inline
def _gt_factor(sub, dia, sup, sup2, piv, tiny):  # pragma: no cover - compiled
    """LU with partial pivoting of the tridiagonal (``sub``, ``dia``, ``sup``) in place, as
    LAPACK's dgttrf (``sup2`` the second superdiagonal of U, ``piv[i]`` ∈ {i, i + 1}); an
    exactly zero pivot becomes ``tiny`` (inverse iteration wants the near-singular solve)."""
    n = dia.shape[0]
    for i in range(n - 2):
        sup2[i] = 0.0
    for i in range(n - 1):
        piv[i] = i
        if abs(dia[i]) >= abs(sub[i]):
            if dia[i] != 0.0:
                f = sub[i] / dia[i]
                sub[i] = f
                dia[i + 1] -= f * sup[i]
        else:
            f = dia[i] / sub[i]
            dia[i] = sub[i]
            sub[i] = f
            tmp = sup[i]
            sup[i] = dia[i + 1]
            dia[i + 1] = tmp - f * dia[i + 1]
            if i < n - 2:
                sup2[i] = sup[i + 1]
                sup[i + 1] = -f * sup[i + 1]
            piv[i] = i + 1
    for i in range(n):
        if dia[i] == 0.0:
            dia[i] = tiny


@_jit.inline
def _gt_solve(sub, dia, sup, sup2, piv, x):  # pragma: no cover - compiled
    """x ← A⁻¹x with A's factors from :func:`_gt_factor` (LAPACK's dgtts2)."""
    n = dia.shape[0]
    for i in range(n - 1):
        if piv[i] == i:
            x[i + 1] -= sub[i] * x[i]
        else:
            tmp = x[i] - sub[i] * x[i + 1]
            x[i] = x[i + 1]
            x[i + 1] = tmp
    x[n - 1] /= dia[n - 1]
    if n > 1:
        x[n - 2] = (x[n - 2] - sup[n - 2] * x[n - 1]) / dia[n - 2]
    for i in range(n - 3, -1, -1):
        x[i] = (x[i] - sup[i] * x[i + 1] - sup2[i] * x[i + 2]) / dia[i]


@_jit.inline
def _gt_factor_shifted(d, e, shift, sub, dia, sup, sup2, piv, tiny):  # pragma: no cover - compiled
    n = d.shape[0]
    for i in range(n):
        dia[i] = d[i] - shift
    for i in range(n - 1):
        sub[i] = e[i]
        sup[i] = e[i]
    _gt_factor(sub, dia, sup, sup2, piv, tiny)


@_jit.inline
def _tri_apply(d, e, x, out):  # pragma: no cover - compiled
    """out ← T x for the symmetric tridiagonal T (diagonal d, off-diagonal e)."""
    n = d.shape[0]
    for i in range(n):
        s = d[i] * x[i]
        if i > 0:
            s += e[i - 1] * x[i - 1]
        if i < n - 1:
            s += e[i] * x[i + 1]
        out[i] = s


def _tridiagonal_direction(d, e, w, floor, y, x):  # pragma: no cover - compiled
    """x ← −Z diag(1/max(|w|, floor)) Zᵀ y for the symmetric tridiagonal T = (d, e) with
    eigenvalues ``w`` (ascending, from dsterf) and orthonormal eigenvectors Z, computing only the
    eigenvectors of the k eigenvalues below ``floor``: on their complement the weights are 1/w,
    so that part is T⁻¹ applied to y with the k modes projected out (one tridiagonal solve).
    The k modes come from inverse iteration at their eigenvalues, re-orthogonalised within
    clusters of close eigenvalues (as LAPACK's dstein). O(n k) against dstevd's O(n²) and up.

    Returns False (x undefined) when a residual check fails — an eigenvector with
    ‖Tz − wz‖∞ or a solve with ‖Tx − y⊥‖∞ above 1e-9 of the scale — so the caller can fall
    back to the full eigendecomposition."""
    n = d.shape[0]
    tnorm = 0.0
    for i in range(n):
        s = abs(d[i])
        if i > 0:
            s += abs(e[i - 1])
        if i < n - 1:
            s += abs(e[i])
        tnorm = max(tnorm, s)
    if tnorm == 0.0:
        for i in range(n):
            x[i] = -y[i] / floor
        return True
    eps = 2.220446049250313e-16
    tiny = eps * tnorm
    k = 0
    while k < n and w[k] < floor:
        k += 1
    # The split between the modes taken one by one and the solved complement costs accuracy in
    # proportion to eps‖T‖ / (the gap across it): move it up (at most 8 modes, whose weight 1/w
    # is the same either way) to the widest gap, so close modes stay on one side.
    best, kk = -1.0, k
    for c in range(k, min(n, k + 8) + 1):
        gap = np.inf if c == 0 or c == n else w[c] - w[c - 1]
        if gap > best:
            best, kk = gap, c
    k = kk
    z = np.empty((k, n))
    sub, dia, sup = np.empty(max(n - 1, 1)), np.empty(n), np.empty(max(n - 1, 1))
    sup2, piv = np.empty(max(n - 2, 1)), np.empty(max(n - 1, 1), dtype=np.int64)
    r = np.empty(n)
    cluster = 1e-5 * tnorm  # eigenvalues closer than this are orthogonalised against each other
    start = 0
    seed = 12345
    for j in range(k):
        if j > 0 and w[j] - w[j - 1] > cluster:
            start = j
        _gt_factor_shifted(d, e, w[j], sub, dia, sup, sup2, piv, tiny)
        v = z[j]
        for i in range(n):  # a fixed pseudo-random start (LCG), never orthogonal to the mode
            seed = (seed * 1103515245 + 12345) % 2147483648
            v[i] = seed / 2147483648.0 - 0.5
        for _ in range(3):
            _gt_solve(sub, dia, sup, sup2, piv, v)
            for _twice in range(2):
                for c in range(start, j):
                    s = 0.0
                    for i in range(n):
                        s += z[c, i] * v[i]
                    for i in range(n):
                        v[i] -= s * z[c, i]
            nv = 0.0
            for i in range(n):
                nv += v[i] * v[i]
            nv = np.sqrt(nv)
            if not nv > 0.0 or not np.isfinite(nv):
                return False
            for i in range(n):
                v[i] /= nv
        _tri_apply(d, e, v, r)
        for i in range(n):
            if abs(r[i] - w[j] * v[i]) > 1e-9 * tnorm:
                return False
    # y = y⊥ + Σ c_j z_j; x = −(T⁻¹ y⊥ with the modes projected out + Σ f_j c_j z_j)
    coef = np.zeros(k)
    yp = y.copy()
    for _twice in range(2):
        for j in range(k):
            s = 0.0
            for i in range(n):
                s += z[j, i] * yp[i]
            coef[j] += s
            for i in range(n):
                yp[i] -= s * z[j, i]
    for i in range(n):
        x[i] = yp[i]
    for i in range(n):
        dia[i] = d[i]
    for i in range(n - 1):
        sub[i] = e[i]
        sup[i] = e[i]
    _gt_factor(sub, dia, sup, sup2, piv, tiny)
    _gt_solve(sub, dia, sup, sup2, piv, x)
    _tri_apply(d, e, x, r)
    xmax, ymax, rmax = 0.0, 0.0, 0.0
    for i in range(n):
        xmax = max(xmax, abs(x[i]))
        ymax = max(ymax, abs(yp[i]))
        rmax = max(rmax, abs(r[i] - yp[i]))
    if not rmax <= 1e-9 * (tnorm * xmax + ymax):
        return False
    for _twice in range(2):
        for j in range(k):
            s = 0.0
            for i in range(n):
                s += z[j, i] * x[i]
            for i in range(n):
                x[i] -= s * z[j, i]
    for j in range(k):
        f = coef[j] / max(abs(w[j]), floor)
        for i in range(n):
            x[i] += f * z[j, i]
    for i in range(n):
        x[i] = -x[i]
    return True


_tridiagonal_direction_kernel = _jit.kernel(_tridiagonal_direction)[0]

#: the tridiagonal step of :func:`newton_direction` by :func:`_tridiagonal_direction` (only the
#: modes below the floor); off, every row takes dstevd's full eigenpairs (tests compare the two)
_FEW_MODES = True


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
    Householder tridiagonalisation C = Q T Qᵀ (LAPACK dsytrd), T's eigenvalues (dsterf), the
    eigenvectors of only the modes below ``floor`` and one solve for the rest
    (:func:`_tridiagonal_direction`), and Q applied to two vectors — against dsyevd's n
    eigenvectors and their back-transformation through Q. Where a residual check of that step
    fails (or :data:`_FEW_MODES` is off), T's every eigenpair by divide and conquer (dstevd); a
    row where LAPACK reports a failure falls back to :func:`lapack_eigh`. ``python
    benchmarks/bench_eig.py`` prints the span both ways beside ``eigh``'s, and ``--swarm`` the
    global scheme at 100 robots with either tridiagonal step.
    """
    from scipy.linalg import lapack

    setter = _scipy_one_thread_setter()
    b, n = q.shape
    mu, out = np.empty((b, n)), np.empty((b, n))
    lwork = _dsytrd_lwork(n)
    few = _FEW_MODES and _jit.enabled()  # (interpreted, its loops are slow: dstevd then)
    before = setter(1) if setter is not None else None
    try:
        for r in range(b):
            t, d, e, tau, info = lapack.dsytrd(c[r], lower=1, lwork=lwork)
            if info == 0:
                w, info = lapack.dsterf(d, e)
            if info != 0:  # pragma: no cover - LAPACK failures are not reproducible on purpose
                w, u = lapack_eigh(c[r : r + 1])
                mu[r] = w[0]
                out[r] = -u[0] @ ((u[0].T @ q[r]) / np.maximum(np.abs(w[0]), floor))
                continue
            y = np.array(q[r], dtype=np.float64)
            _reflect_kernel(t, tau, y, True)
            x = np.empty(n)
            if not (few and _tridiagonal_direction_kernel(d, e, w, float(floor), y, x)):
                # a residual check failed (or the switch is off): the tridiagonal's eigenpairs
                w, z, info = lapack.dstevd(d, e, compute_v=1)
                if info != 0:  # pragma: no cover
                    w, u = lapack_eigh(c[r : r + 1])
                    mu[r] = w[0]
                    out[r] = -u[0] @ ((u[0].T @ q[r]) / np.maximum(np.abs(w[0]), floor))
                    continue
                x = -(z @ ((z.T @ y) / np.maximum(np.abs(w), floor)))
            _reflect_kernel(t, tau, x, False)
            mu[r], out[r] = w, x
    finally:
        if setter is not None:
            setter(before)
    return mu, out
