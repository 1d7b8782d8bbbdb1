"""The span's eigensolver chosen by size: the compiled tred2/tql2 below ``EIG_LAPACK_MIN_N``,
LAPACK (numba's ``np.linalg.eigh``) from there; both equal the numpy reference to rounding, the
serial and parallel builds agree bit for bit, and a batch row equals that row alone."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env import _jit
from formation_env.law import _kernels, span_direction

pytestmark = pytest.mark.skipif(
    not (_jit.enabled() and _kernels.lapack_available()), reason="needs the kernels and SciPy's LAPACK"
)


def _pencil(rng, b, n):
    a = rng.normal(size=(b, n, n))
    return rng.normal(size=(b, n)), a + a.transpose(0, 2, 1), rng.uniform(0.5, 2.0, (b, n // 2))


@pytest.mark.parametrize("n", [_kernels.EIG_LAPACK_MIN_N - 2, _kernels.EIG_LAPACK_MIN_N, 120])
def test_span_matches_numpy_on_both_sides_of_the_crossover(monkeypatch, n):
    g, h, m = _pencil(np.random.default_rng(n), 3, n)
    got = span_direction(g, h, m, mu_floor=0.05, tau=0.7)
    monkeypatch.setattr(_jit, "_enabled", False)
    want = span_direction(g, h, m, mu_floor=0.05, tau=0.7)
    np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-10 * np.abs(want[1]).max())
    np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-9 * np.abs(want[0]).max())


def test_lapack_builds_and_rows_agree_bit_for_bit():
    n = _kernels.EIG_LAPACK_MIN_N
    b = 66
    g, h, m = _pencil(np.random.default_rng(0), b, n)
    mc = np.repeat(m, 2, axis=1)
    outs = []
    for build in _kernels.span_lapack_kernel:
        hh, mu, modes = np.empty((b, n)), np.empty((b, n)), np.empty((b, n, n))
        build(g, h, mc, 0.01, 0.5, g, False, True, hh, mu, modes)
        outs.append((hh, mu, modes))
    assert all(np.array_equal(x, y) for x, y in zip(*outs))
    one = [np.empty((1, n)), np.empty((1, n)), np.empty((1, n, n))]
    _kernels.span_lapack_kernel[0](g[5:6], h[5:6], mc[5:6], 0.01, 0.5, g[5:6], False, True, *one)
    assert all(np.array_equal(x[0], y[5]) for x, y in zip(one, outs[0]))
