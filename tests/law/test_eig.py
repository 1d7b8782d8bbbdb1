"""The eigensolver chosen by size (``formation_env.law._eig``): the compiled tred2/tql2 below the
crossover, LAPACK above, one BLAS thread per LAPACK call; the span's T = I path on either side
equals the numpy reference."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env import _jit
from formation_env.law import _eig, span_direction

RNG = np.random.default_rng(3)


@pytest.mark.parametrize("n", [3, _eig.EIG_CROSSOVER, _eig.EIG_CROSSOVER + 1, 90])
@pytest.mark.parametrize("b", [1, 70])
def test_sym_eig_auto_is_an_eigendecomposition(n, b):
    a = RNG.normal(size=(b, n, n))
    a = a + a.transpose(0, 2, 1)
    w, v = _eig.sym_eig_auto(a)
    np.testing.assert_allclose(w, np.linalg.eigvalsh(a), rtol=1e-11, atol=1e-11)
    assert np.all(np.diff(w, axis=1) >= 0)
    np.testing.assert_allclose(v.transpose(0, 2, 1) @ v, np.broadcast_to(np.eye(n), (b, n, n)), atol=1e-11)
    np.testing.assert_allclose(a @ v, v * w[:, None, :], atol=1e-10 * (1 + np.abs(w).max()))


def test_the_crossover_picks_the_solver(monkeypatch):
    assert not _eig.use_lapack(_eig.EIG_CROSSOVER) or not _jit.enabled()
    assert _eig.use_lapack(_eig.EIG_CROSSOVER + 1)
    monkeypatch.setattr(_jit, "_enabled", False)
    assert _eig.use_lapack(4)  # the numpy reference is LAPACK at every size


@pytest.mark.skipif(_eig._set_local_threads is None, reason="numpy's BLAS is not OpenBLAS")
def test_lapack_runs_on_one_blas_thread_and_restores_the_count():
    seen = []
    real = _eig._set_local_threads

    def spy(k):
        prev = real(k)
        seen.append((k, prev))
        return prev

    outer = real(3)  # this thread's count before: 3
    try:
        _eig._set_local_threads = spy
        _eig.lapack_eigh(np.eye(5)[None])
    finally:
        _eig._set_local_threads = real
        back = real(outer)
    assert seen == [(1, 3), (3, 1)] and back == 3


@pytest.mark.skipif(not _jit.enabled(), reason="numba kernels switched off")
@pytest.mark.parametrize("n", [_eig.EIG_CROSSOVER, 2 * _eig.EIG_CROSSOVER])
def test_span_on_either_side_of_the_crossover_matches_numpy(monkeypatch, n):
    b = 4
    a = RNG.normal(size=(b, n, n))
    h = a + a.transpose(0, 2, 1)
    g = RNG.normal(size=(b, n))
    m = RNG.uniform(0.5, 3.0, (b, n // 2))
    gt = RNG.normal(size=(b, n))
    got = span_direction(g, h, m, mu_floor=0.05, tau=0.7, grad_t=gt)
    monkeypatch.setattr(_jit, "_enabled", False)
    want = span_direction(g, h, m, mu_floor=0.05, tau=0.7, grad_t=gt)
    scale = 1 + np.abs(want[0]).max()
    np.testing.assert_allclose(got[0], want[0], rtol=1e-9, atol=1e-9 * scale)
    np.testing.assert_allclose(got[1], want[1], rtol=1e-10, atol=1e-10)


def _direction_by_eigh(c, q, floor):
    w, u = np.linalg.eigh(c)
    coef = np.einsum("bnm,bn->bm", u, q) / np.maximum(np.abs(w), floor)
    return w, -np.einsum("bnm,bm->bn", u, coef)


def _case(kind, n, b=3):
    """Symmetric (b, n, n) test matrices: random, with a repeated eigenvalue, singular with
    modes below the floor, block-diagonal (decoupled robots), or stiff (‖C‖ ≈ 3e6 beside a
    cluster of near-zero modes and modes just either side of the floor, as a swarm in contact)."""
    if kind == "random":
        a = RNG.normal(size=(b, n, n))
        return a + a.transpose(0, 2, 1)
    q_, _ = np.linalg.qr(RNG.normal(size=(b, n, n)))
    w = RNG.normal(size=(b, n)) * 3.0
    if kind == "repeated":
        w[:, : n // 2] = 1.5
    elif kind == "singular":
        w[:, : n // 4] = 0.0
        w[:, n // 4 : n // 2] = 1e-3  # below the floor
    elif kind == "stiff":
        w = np.exp(RNG.uniform(np.log(0.06), np.log(3e6), (b, n)))
        w[:, :10] = -np.exp(RNG.uniform(0, np.log(1e5), (b, 10)))
        w[:, 10:16] = RNG.uniform(-1e-8, 1e-8, (b, 6))
        w[:, 16:20] = 0.05 + RNG.uniform(-1e-6, 1e-6, (b, 4))
    if kind == "blocks":  # 2×2 blocks on the diagonal: robots that do not interact
        q_ = np.zeros((b, n, n))
        for i in range(0, n, 2):
            q_[:, i : i + 2, i : i + 2] = np.linalg.qr(RNG.normal(size=(b, 2, 2)))[0]
    c = np.einsum("bij,bj,bkj->bik", q_, w, q_)
    return 0.5 * (c + c.transpose(0, 2, 1))


@pytest.mark.parametrize("n", [_eig.EIG_CROSSOVER + 2, 100, 200])
@pytest.mark.parametrize("kind", ["random", "repeated", "singular", "blocks"])
def test_newton_direction_without_modes_equals_the_eigendecomposition(n, kind):
    """Tridiagonal reduction + the tridiagonal's eigenpairs + Q on two vectors gives the
    eigenvalues and −U diag(1/max(|μ|, floor)) Uᵀ q of the full eigendecomposition, also with
    repeated and zero eigenvalues and for block-diagonal matrices (decoupled robots)."""
    b = 3
    c = _case(kind, n, b)
    q = RNG.normal(size=(b, n))
    floor = 0.05
    mu, h = _eig.newton_direction(c, q, floor)
    w_ref, h_ref = _direction_by_eigh(c, q, floor)
    scale = 1 + np.abs(w_ref).max()
    np.testing.assert_allclose(mu, w_ref, rtol=0, atol=1e-11 * scale)
    assert np.all(np.diff(mu, axis=1) >= 0)
    np.testing.assert_allclose(h, h_ref, rtol=0, atol=1e-10 * (1 + np.abs(h_ref).max()))


@pytest.mark.skipif(not _jit.enabled(), reason="numba kernels switched off")
@pytest.mark.parametrize("unit_mass", [False, True])
def test_large_free_team_span_uses_no_modes_and_matches_numpy(monkeypatch, unit_mass):
    n, b = 200, 2
    a = RNG.normal(size=(b, n, n))
    h = a + a.transpose(0, 2, 1)
    g = RNG.normal(size=(b, n))
    m = np.ones((b, n // 2)) if unit_mass else RNG.uniform(0.5, 3.0, (b, n // 2))
    calls = []
    real = _eig.newton_direction
    monkeypatch.setattr(_eig, "newton_direction", lambda *x: calls.append(1) or real(*x))
    got = span_direction(g, h, m, mu_floor=0.05, tau=0.7)
    assert calls  # the mode-free path ran
    monkeypatch.setattr(_jit, "_enabled", False)
    want = span_direction(g, h, m, mu_floor=0.05, tau=0.7)
    np.testing.assert_allclose(got[0], want[0], rtol=1e-9, atol=1e-9 * (1 + np.abs(want[0]).max()))
    np.testing.assert_allclose(got[1], want[1], rtol=1e-10, atol=1e-10)


@pytest.mark.skipif(not _jit.enabled(), reason="numba kernels switched off")
@pytest.mark.parametrize("n", [_eig.EIG_CROSSOVER + 2, 200])
@pytest.mark.parametrize("kind", ["random", "repeated", "singular", "blocks", "stiff"])
def test_few_modes_direction_passes_its_checks_and_equals_every_mode(monkeypatch, n, kind):
    """The tridiagonal step that computes only the modes below the floor (inverse iteration)
    and solves the rest takes its own path on these matrices (no residual check fails, so the
    fallback is not what the tests above saw) and gives what dstevd's full eigenpairs give: to
    1e-10 of the direction's size, and on the stiff spectrum to the problem's own conditioning,
    10 ε ‖C‖ / floor (the change of the direction under a perturbation of C of size ε‖C‖)."""
    from scipy.linalg import lapack

    c = _case(kind, n)
    q = RNG.normal(size=(3, n))
    floor = 0.05
    for r in range(3):
        _, d, e, _, info = lapack.dsytrd(c[r], lower=1)
        w, info2 = lapack.dsterf(d, e)
        assert info == info2 == 0
        x = np.empty(n)
        assert _eig._tridiagonal_direction_kernel(d, e, w, floor, q[r].copy(), x)
    mu, h = _eig.newton_direction(c, q, floor)
    monkeypatch.setattr(_eig, "_FEW_MODES", False)
    mu_all, h_all = _eig.newton_direction(c, q, floor)
    w_ref, h_ref = _direction_by_eigh(c, q, floor)
    np.testing.assert_allclose(mu, mu_all, rtol=0, atol=1e-11 * (1 + np.abs(w_ref).max()))
    size = np.abs(h_ref).max()
    tol = 1e-10 if kind != "stiff" else max(1e-10, 10 * np.finfo(float).eps * np.abs(w_ref).max() / floor)
    np.testing.assert_allclose(h, h_ref, rtol=0, atol=tol * size)
    np.testing.assert_allclose(h, h_all, rtol=0, atol=tol * size)


def test_newton_direction_falls_back_to_every_mode_when_a_check_fails(monkeypatch):
    c = _case("random", 60)
    q = RNG.normal(size=(3, 60))
    monkeypatch.setattr(_eig, "_tridiagonal_direction_kernel", lambda *a: False)
    mu, h = _eig.newton_direction(c, q, 0.05)
    w_ref, h_ref = _direction_by_eigh(c, q, 0.05)
    np.testing.assert_allclose(mu, w_ref, rtol=0, atol=1e-11 * (1 + np.abs(w_ref).max()))
    np.testing.assert_allclose(h, h_ref, rtol=0, atol=1e-10 * (1 + np.abs(h_ref).max()))
