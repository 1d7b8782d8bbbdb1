"""The compiled kernels (numba) against the numpy reference of every field term and the span.

The numpy code in :mod:`formation_env.law` is the definition, checked by finite differences
in ``test_fields_fd.py``; here every kernel must reproduce it to rounding on random
batches (moving targets, Huber and quadratic goals, per-env parameters, obstacles with
curved, flat and masked entries), the serial and parallel builds must agree bit for bit,
and ``FORMATION_ENV_JIT=0`` must switch back to the reference.
"""

from __future__ import annotations

import numpy as np
import pytest

from formation_env import _jit
from formation_env.law import (
    CentroidGoal,
    CirclePath,
    DisplacementFormation,
    DistanceFormation,
    FieldContext,
    GoalAttraction,
    ObstacleGeometry,
    ObstacleRepulsion,
    PolylinePath,
    RobotRepulsion,
    StaticTarget,
    UniformField,
    _kernels,
    evaluate_fields,
    span_direction,
)

pytestmark = pytest.mark.skipif(not _jit.enabled(), reason="numba kernels switched off")

B, N = 70, 5  # B above PARALLEL_MIN_ROWS: the parallel build runs
RNG = np.random.default_rng(7)


def _geometry(b: int, n: int, k: int = 3) -> ObstacleGeometry:
    ang = RNG.uniform(0, 2 * np.pi, (b, n, k))
    rho = RNG.uniform(0.2, 3.0, (b, n, k))
    rho[..., 1] = np.inf  # flat faces
    mask = RNG.uniform(size=(b, n, k)) < 0.8
    dist = RNG.uniform(0.05, 1.2, (b, n, k))
    dist[~mask] = np.nan  # padding may hold anything
    return ObstacleGeometry(dist, np.stack([np.cos(ang), np.sin(ang)], -1), rho, mask)


def _terms(b: int, n: int):
    radius = RNG.uniform(0.1, 0.2, n)
    edges = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
    e = len(edges)
    return [
        GoalAttraction(1.3, StaticTarget(RNG.normal(size=(b, 2))), RNG.normal(size=(n, 2))),
        GoalAttraction(
            0.7,
            CirclePath(np.array([0.5, -0.2]), 2.0, 0.3),
            RNG.normal(size=(b, n, 2)),
            weights=RNG.uniform(0, 1, n),
            huber_radius=0.8,
        ),
        CentroidGoal(
            2.0, PolylinePath(np.array([[0.0, 0], [3, 1], [4, 4]]), 0.5), RNG.uniform(1, 2, n), 1.5
        ),
        CentroidGoal(0.4, StaticTarget(np.array([1.0, 2.0])), RNG.uniform(1, 2, n)),
        ObstacleRepulsion(0.3, 0.8, radius),
        DisplacementFormation(
            n,
            edges,
            RNG.normal(size=(b, e, 2)),
            RNG.uniform(0.5, 2, (b, e)),
            RNG.uniform(0.5, 1.5, b),
            RNG.uniform(-1, 1, b),
        ),
        DisplacementFormation(n, edges, RNG.normal(size=(e, 2))),
        DistanceFormation(n, edges, RNG.uniform(0.5, 1.5, e), RNG.uniform(0.5, 2, e)),
        RobotRepulsion(radius, 0.05, 0.6),
        UniformField(np.array([0.1, -0.3]), np.ones(n)),
    ]


def _compare(monkeypatch, terms, pos, ctx):
    got = evaluate_fields(terms, pos, ctx)
    monkeypatch.setattr(_jit, "_enabled", False)
    want = evaluate_fields(terms, pos, ctx)
    monkeypatch.setattr(_jit, "_enabled", True)
    scale = 1.0 + np.abs(want.hess).max()
    np.testing.assert_allclose(got.value, want.value, rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_allclose(got.grad, want.grad, rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_allclose(got.hess, want.hess, rtol=1e-12, atol=1e-12 * scale)
    assert (got.grad_t is None) == (want.grad_t is None)
    if want.grad_t is not None:
        np.testing.assert_allclose(got.grad_t, want.grad_t, rtol=1e-12, atol=1e-12 * scale)


@pytest.mark.parametrize("b", [1, B])
@pytest.mark.parametrize("index", range(10))
def test_each_term_matches_numpy(monkeypatch, b, index):
    term = _terms(b, N)[index]
    pos = RNG.normal(scale=1.5, size=(b, N, 2))
    ctx = FieldContext(RNG.uniform(0, 20, b), _geometry(b, N))
    _compare(monkeypatch, [term], pos, ctx)


def test_sum_of_all_terms_matches_numpy(monkeypatch):
    pos = RNG.normal(scale=1.5, size=(B, N, 2))
    ctx = FieldContext(RNG.uniform(0, 20, B), _geometry(B, N))
    _compare(monkeypatch, _terms(B, N), pos, ctx)


def test_contact_and_coincident_robots(monkeypatch):
    """FIRAS below min_clearance (Taylor branch) and two robots at the same point."""
    pos = RNG.normal(size=(4, N, 2))
    pos[:, 1] = pos[:, 0]
    geo = _geometry(4, N)
    geo.distance[geo.mask] = 1e-4
    ctx = FieldContext(np.zeros(4), geo)
    r = np.full(N, 0.0)
    _compare(
        monkeypatch, [ObstacleRepulsion(0.3, 0.8, r), RobotRepulsion(r + 0.1, 0.05, 0.6)], pos, ctx
    )


def _random_pencil(b, n, definite):
    a = RNG.normal(size=(b, n, n))
    h = a @ a.transpose(0, 2, 1) if definite else a + a.transpose(0, 2, 1)
    return RNG.normal(size=(b, n)), h, RNG.uniform(0.5, 3.0, (b, n // 2))


@pytest.mark.parametrize("definite", [True, False])
@pytest.mark.parametrize("b", [1, B])
def test_span_matches_numpy(monkeypatch, definite, b):
    g, h, m = _random_pencil(b, 2 * N, definite)
    gt = RNG.normal(size=g.shape)
    for grad_t in (None, gt):
        got = span_direction(g, h, m, mu_floor=0.05, tau=0.7, grad_t=grad_t)
        monkeypatch.setattr(_jit, "_enabled", False)
        want = span_direction(g, h, m, mu_floor=0.05, tau=0.7, grad_t=grad_t)
        monkeypatch.setattr(_jit, "_enabled", True)
        np.testing.assert_allclose(got[1], want[1], rtol=1e-11, atol=1e-11)
        scale = np.abs(want[0]).max(axis=1, keepdims=True)
        assert np.all(np.abs(got[0] - want[0]) <= 1e-9 * scale)


def test_span_degenerate_spectrum(monkeypatch):
    """A complete-graph Laplacian ⊗ I2: repeated eigenvalues and a 2-D null space (floored)."""
    lap = N * np.eye(N) - np.ones((N, N))
    h = np.broadcast_to(np.kron(lap, np.eye(2)), (3, 2 * N, 2 * N)).copy()
    g = RNG.normal(size=(3, 2 * N))
    got = span_direction(g, h, np.ones(N))
    monkeypatch.setattr(_jit, "_enabled", False)
    want = span_direction(g, h, np.ones(N))
    np.testing.assert_allclose(got[0], want[0], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(got[1], want[1], atol=1e-12)


def test_serial_and_parallel_builds_agree_bit_for_bit():
    g, h, m = _random_pencil(B, 2 * N, False)
    mc = np.repeat(m, 2, axis=1)
    outs = []
    # the serial build in one chunk, the parallel one in chunks of every size down to one row
    for build, chunks in ((_kernels.span_kernel[0], 1), *((_kernels.span_kernel[1], c) for c in (1, 3, B))):
        hh, mu = np.empty_like(g), np.empty_like(g)
        modes = np.empty((g.shape[0], g.shape[1], g.shape[1]))
        build(g, h, mc, 0.01, 0.5, g, False, True, hh, mu, modes, chunks)
        outs.append((hh, mu, modes))
    assert all(np.array_equal(a, b) for out in outs[1:] for a, b in zip(outs[0], out))
    pos = RNG.normal(size=(B, N, 2))
    edges = np.array([(0, 1), (1, 2), (2, 3), (3, 4), (0, 4)])
    res = []
    for build in _kernels.repulsion_kernel:
        acc = (np.zeros(B), np.zeros((B, 2 * N)), np.zeros((B, 2 * N, 2 * N)))
        build(pos, edges, np.full(N, 0.2), 0.05, 3.0, 1e-3, *acc)
        res.append(acc)
    assert all(np.array_equal(a, b) for a, b in zip(*res))


def test_batch_rows_equal_single_rows():
    """One row of a batch equals that row alone, bit for bit (the kernels loop row by row)."""
    pos = RNG.normal(scale=1.5, size=(B, N, 2))
    ctx = FieldContext(RNG.uniform(0, 20, B), _geometry(B, N))
    terms = [
        t for t in _terms(B, N) if not isinstance(t, DisplacementFormation) or t.offsets.ndim == 2
    ]
    terms = [t for t in terms if not (isinstance(t, GoalAttraction) and t.offsets.ndim == 3)]
    terms = [
        t
        for t in terms
        if not isinstance(t.target if hasattr(t, "target") else None, StaticTarget)
        or t.target.point.ndim == 1
    ]
    full = evaluate_fields(terms, pos, ctx)
    for b in (0, 33, B - 1):
        geo = ObstacleGeometry(
            *(
                a[b : b + 1]
                for a in (
                    ctx.obstacles.distance,
                    ctx.obstacles.normal,
                    ctx.obstacles.rho,
                    ctx.obstacles.mask,
                )
            )
        )
        one = evaluate_fields(terms, pos[b : b + 1], FieldContext(ctx.t[b : b + 1], geo))
        assert np.array_equal(one.hess[0], full.hess[b]) and np.array_equal(
            one.grad[0], full.grad[b]
        )


def test_block_curvature_matches_closed_form():
    from formation_env.envs.core import _eig2

    _, h, m = _random_pencil(B, 2 * N, False)
    out = np.empty((B, N, 2))
    _jit.pick(_kernels.block_curvature_kernel, B)(h, m[0], out)
    blocks = h.reshape(B, N, 2, N, 2)[:, np.arange(N), :, np.arange(N), :].transpose(1, 0, 2, 3)
    np.testing.assert_allclose(out, _eig2(blocks / m[0][None, :, None, None]), rtol=1e-13, atol=1e-13)
    want = np.linalg.eigvalsh(0.5 * (blocks + blocks.transpose(0, 1, 3, 2)) / m[0][None, :, None, None])
    np.testing.assert_allclose(out, want, rtol=1e-10, atol=1e-10)


def _eig_cases():
    n = 2 * N
    lap = N * np.eye(N) - np.ones((N, N))
    q, _ = np.linalg.qr(RNG.normal(size=(n, n)))
    yield "zero", np.zeros((n, n))
    yield "diagonal", np.diag(RNG.normal(size=n))
    yield "laplacian (repeated, null space)", np.kron(lap, np.eye(2))
    yield "dynamic range 1e-8..1e8", q @ np.diag(np.logspace(-8, 8, n)) @ q.T
    yield "indefinite", q @ np.diag(np.linspace(-3, 5, n)) @ q.T
    yield "tiny scale", 1e-150 * (q @ np.diag(np.arange(n) + 1.0) @ q.T)
    yield "huge scale", 1e150 * (q @ np.diag(np.arange(n) - 3.0) @ q.T)
    for m in (1, 2, 3, 40):
        a = RNG.normal(size=(m, m))
        yield f"random {m}x{m}", a + a.T


@pytest.mark.parametrize("case", list(_eig_cases()), ids=lambda c: c[0])
def test_symmetric_eigensolver(case):
    """The kernel's eigensolver (EISPACK tred2/tql2) on hard spectra: ascending, orthonormal, exact."""
    import numba

    _, a = case
    n = a.shape[0]

    @numba.njit
    def run(a):
        d, v = np.empty(n), np.empty((n, n))
        _kernels._sym_eig(a, d, v, np.empty(n))
        return d, v

    d, v = run(a)
    scale = max(np.abs(a).max(), 1e-300)
    np.testing.assert_allclose(d, np.linalg.eigvalsh(a), rtol=0, atol=1e-13 * scale)
    assert np.all(np.diff(d) >= 0)
    np.testing.assert_allclose(v.T @ v, np.eye(n), atol=1e-13)
    np.testing.assert_allclose(v @ np.diag(d) @ v.T, a, rtol=0, atol=1e-13 * scale)


def test_serial_and_parallel_builds_are_cached_apart():
    """numba's disk cache is keyed by qualified name and signature, not by ``parallel``: the
    parallel build must be a differently named twin, or one build would load the other's code."""
    from formation_env.envs import _kernels as env_kernels
    from formation_env.world import _kernels as world_kernels

    pairs = [
        v
        for mod in (_kernels, env_kernels, world_kernels)
        for k, v in vars(mod).items()
        if k.endswith("_kernel") and isinstance(v, tuple)
    ]
    assert len(pairs) >= 15
    for serial, parallel in pairs:
        assert serial.py_func.__qualname__ != parallel.py_func.__qualname__
        assert parallel.targetoptions.get("parallel") and not serial.targetoptions.get("parallel")


def test_environment_variable_and_set_enabled_switch_the_kernels():
    import os
    import subprocess
    import sys

    code = "import formation_env, formation_env._jit as j; print(j.enabled())"
    env = {**os.environ, "FORMATION_ENV_JIT": "0"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
    previous = _jit.set_enabled(False)
    try:
        assert not _jit.enabled()
        g, h, m = _random_pencil(2, 2 * N, True)
        span_direction(g, h, m)  # the numpy path runs
    finally:
        _jit.set_enabled(previous)
    assert _jit.enabled()
