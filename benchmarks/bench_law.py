"""Throughput of one law step (DESIGN §4 steps 1–8) beside the irreducible linear algebra, and
the eigensolver crossover.

    python benchmarks/bench_law.py [--quick] [--only steps eig multipliers]

``steps``: for N robots and B envs it times ``law_step`` on a team with slot goals, a ring
displacement formation and robot–robot repulsion, with and without rigid bars between
neighbours, and in the same run one batched ``eigh`` and one batched ``solve`` of the matching
size (2N×2N). The ratio column is step time / (eigh + solve). Teams with bars run the compiled
constrained law (``law/_constrained.py``) and, in the same run, the numpy path it replaces
(``FORMATION_ENV_CONSTRAINED_JIT``; see docs/law.md).

``eig``: the symmetric eigensolvers a row of the span can use, per matrix of size n, timed in a
compiled loop over a batch (CPU time, so the machine's other load shows less): the compiled
tred2/tql2 as it was (eigenvectors as columns), the same operations with eigenvectors as rows
(the one the kernels use: bit-identical), numba's LAPACK ``np.linalg.eigh``, the parts of a
structured solve that skips the eigenvectors (the eigenvalues alone by the same QL iteration
after the Householder reduction; and numba's LAPACK ``eigvalsh`` + Cholesky), and a Cholesky
factorisation alone (the cost of h when neither the spectrum nor the floor is needed).

``multipliers``: ``make_vec_env`` at B = 1024 on the constrained scenarios, stepping with the
holonomic rows' share of step 5's multipliers deferred (``StepInfo.multipliers`` computes it when
read, and the env step never reads it) against the same env with the stage computing it, as it
did before (``step_kernel`` called with ``want_hmult``), in interleaved windows of a few steps,
the median of each (the machine's stalls fall in a few windows, not in the medians).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine_line, median_time, print_table

from formation_env import _jit
from formation_env.law import (
    DisplacementFormation,
    DistanceConstraint,
    FormationModel,
    GoalAttraction,
    LawParams,
    LawState,
    RobotRepulsion,
    StaticTarget,
    VehicleSpec,
    _constrained,
    lambda_blocks,
    law_step,
)


def make(num_robots: int, batch: int, constrained: bool, seed: int = 0):
    rng = np.random.default_rng(seed)
    ang = 2 * np.pi * np.arange(num_robots) / num_robots
    radius = 0.5 * num_robots / np.pi + 0.5
    slots = radius * np.stack([np.cos(ang), np.sin(ang)], -1)
    edges = np.stack([np.arange(num_robots), (np.arange(num_robots) + 1) % num_robots], 1)
    fields = (
        GoalAttraction(1.0, StaticTarget(np.array([5.0, 5.0])), slots),
        DisplacementFormation(num_robots, edges, slots[edges[:, 1]] - slots[edges[:, 0]], weights=2.0),
        RobotRepulsion(np.full(num_robots, 0.1), 0.05, 0.4),
    )
    cons = ()
    if constrained:
        cons = tuple(
            DistanceConstraint(i, i + 1, float(np.linalg.norm(slots[i + 1] - slots[i]))) for i in range(num_robots - 1)
        )
    model = FormationModel(
        rng.uniform(0.5, 2.0, num_robots), fields, cons, vehicles=VehicleSpec.uniform(num_robots, v_max=1.0),
        params=LawParams(dt=0.05),
    )
    pos = np.broadcast_to(slots, (batch, num_robots, 2)).copy()
    state = LawState.at_rest(pos + 0.0)
    lam = lambda_blocks(rng.uniform(0.5, 1.5, (batch, num_robots)), rng.uniform(-0.5, 0.5, (batch, num_robots)))
    return model, state, lam


def section_steps(quick: bool) -> None:
    print("\n### One law step\n")
    rep = 3 if quick else 5
    mt = 0.05 if quick else 0.3
    rows = []
    for n_rob in (3, 4, 10, 30):
        for batch in (1, 64, 1024):
            if n_rob == 30 and batch == 1024 and quick:
                continue
            n = 2 * n_rob
            rng = np.random.default_rng(1)
            a = rng.normal(size=(batch, n, n))
            spd = a @ a.transpose(0, 2, 1) + n * np.eye(n)
            rhs = rng.normal(size=(batch, n, 1))
            t_eigh = median_time(lambda spd=spd: np.linalg.eigh(spd), repeats=rep, min_time=mt)
            t_solve = median_time(lambda spd=spd, rhs=rhs: np.linalg.solve(spd, rhs), repeats=rep, min_time=mt)
            for label, constrained, compiled in (("free", False, True), ("bars", True, True), ("bars, numpy law", True, False)):
                if compiled is False and ((n_rob == 30 and batch > 1) or (quick and batch == 1024)):
                    continue  # the numpy path there takes seconds; its ratio is the point of the row above
                model, state, lam = make(n_rob, batch, constrained)
                previous = _constrained.set_enabled(compiled)
                try:
                    t_step = median_time(lambda m=model, s=state, lam=lam: law_step(m, s, lam=lam), repeats=rep, min_time=mt)
                finally:
                    _constrained.set_enabled(previous)
                rows.append([
                    n_rob, batch, label, f"{batch / t_step:,.0f}", f"{t_step * 1e6:,.0f}", f"{t_eigh * 1e6:,.1f}",
                    f"{t_solve * 1e6:,.1f}", f"{t_step / (t_eigh + t_solve):.1f}",
                ])
    print_table(
        ["N", "B", "constraints", "env-steps/s", "step µs", "eigh µs", "solve µs", "step/(eigh+solve)"], rows
    )


def _eig_runners():
    """Compiled loops over a batch (B, n, n), one per solver: ``f(A, reps) -> checksum``."""
    import numba

    from formation_env.law import _kernels as K

    @numba.njit
    def old(a, reps):
        n = a.shape[1]
        d, v, e = np.empty(n), np.empty((n, n)), np.empty(n)
        s = 0.0
        for _ in range(reps):
            for b in range(a.shape[0]):
                K._sym_eig(a[b], d, v, e)
                s += d[0]
        return s

    @numba.njit
    def rows(a, reps):
        n = a.shape[1]
        d, v, e = np.empty(n), np.empty((n, n)), np.empty(n)
        s = 0.0
        for _ in range(reps):
            for b in range(a.shape[0]):
                K._sym_eig_t(a[b], d, v, e)
                s += d[0]
        return s

    @numba.njit
    def lapack(a, reps):
        s = 0.0
        for _ in range(reps):
            for b in range(a.shape[0]):
                w, v = np.linalg.eigh(a[b])
                s += w[0] + v[0, 0]
        return s

    @numba.njit
    def values(a, reps):
        """The eigenvalues alone: tred2/tql2 without accumulating or rotating eigenvectors."""
        n = a.shape[1]
        s = 0.0
        d, e = np.empty(n), np.empty(n)
        for _ in range(reps):
            for b in range(a.shape[0]):
                c = a[b].copy()
                _tridiag_values(c, n, d, e)
                s += d[0]
        return s

    @numba.njit
    def lapack_values_chol(a, reps):
        s = 0.0
        for _ in range(reps):
            for b in range(a.shape[0]):
                w = np.linalg.eigvalsh(a[b])
                low = np.linalg.cholesky(a[b])
                s += w[0] + low[0, 0]
        return s

    @numba.njit
    def chol(a, reps):
        s = 0.0
        for _ in range(reps):
            for b in range(a.shape[0]):
                low = np.linalg.cholesky(a[b])
                s += low[0, 0]
        return s

    return {
        "tred2/tql2 (vectors as columns)": old,
        "tred2/tql2 (vectors as rows, used)": rows,
        "LAPACK eigh": lapack,
        "eigenvalues only (same QL)": values,
        "LAPACK eigvalsh + Cholesky": lapack_values_chol,
        "Cholesky alone": chol,
    }


def _tridiag_values_py(a, n, d, e):
    """Householder reduction of ``a`` (overwritten) to tridiagonal form without keeping Q, then
    the eigenvalues by the QL iteration of ``tql2`` without eigenvectors (EISPACK ``tql1``)."""
    p = np.empty(n)
    v = np.empty(n)
    for k in range(n - 2):
        nrm2 = 0.0
        for i in range(k + 1, n):
            nrm2 += a[i, k] * a[i, k]
        x0 = a[k + 1, k]
        d[k] = a[k, k]
        if nrm2 == x0 * x0:
            e[k] = x0
            continue
        nrm = np.sqrt(nrm2)
        alpha = -nrm if x0 >= 0 else nrm
        vv = 0.0
        for i in range(k + 1, n):
            v[i] = a[i, k]
        v[k + 1] -= alpha
        for i in range(k + 1, n):
            vv += v[i] * v[i]
        t = 2.0 / vv
        kk = 0.0
        for i in range(k + 1, n):
            acc = 0.0
            for j in range(k + 1, n):
                acc += a[i, j] * v[j]
            p[i] = t * acc
            kk += p[i] * v[i]
        kk *= 0.5 * t
        for i in range(k + 1, n):
            p[i] -= kk * v[i]
        for i in range(k + 1, n):
            for j in range(k + 1, n):
                a[i, j] -= v[i] * p[j] + p[i] * v[j]
        e[k] = alpha
    d[n - 2] = a[n - 2, n - 2]
    d[n - 1] = a[n - 1, n - 1]
    e[n - 2] = a[n - 1, n - 2]
    e[n - 1] = 0.0
    f = 0.0
    tst1 = 0.0
    eps = 2.0**-52
    for lo in range(n):
        tst1 = max(tst1, abs(d[lo]) + abs(e[lo]))
        m = lo
        while m < n - 1 and abs(e[m]) > eps * tst1:
            m += 1
        if m > lo:
            for _ in range(64):
                g = d[lo]
                q = (d[lo + 1] - g) / (2.0 * e[lo])
                r = np.hypot(q, 1.0)
                if q < 0:
                    r = -r
                d[lo] = e[lo] / (q + r)
                d[lo + 1] = e[lo] * (q + r)
                dl1 = d[lo + 1]
                h = g - d[lo]
                for i in range(lo + 2, n):
                    d[i] -= h
                f += h
                q = d[m]
                c = 1.0
                c2 = 1.0
                c3 = 1.0
                el1 = e[lo + 1]
                s = 0.0
                s2 = 0.0
                for i in range(m - 1, lo - 1, -1):
                    c3 = c2
                    c2 = c
                    s2 = s
                    g = c * e[i]
                    h = c * q
                    r = np.hypot(q, e[i])
                    e[i + 1] = s * r
                    s = e[i] / r
                    c = q / r
                    q = c * d[i] - s * g
                    d[i + 1] = h + s * (c * g + s * d[i])
                q = -s * s2 * c3 * el1 * e[lo] / dl1
                e[lo] = s * q
                d[lo] = c * q
                if not abs(e[lo]) > eps * tst1:
                    break
        d[lo] += f
        e[lo] = 0.0


def _tridiag_values(*args):  # replaced by the compiled version on first use
    raise RuntimeError


def section_eig(quick: bool) -> None:
    """Run in a child process with single-threaded BLAS: OpenBLAS's idle threads spin, which makes
    LAPACK's CPU time (and under load its wall time) meaningless at small sizes."""
    import os
    import subprocess

    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    cmd = [sys.executable, __file__, "--eig-child"] + (["--quick"] if quick else [])
    subprocess.run(cmd, env=env, check=True)


def _section_eig(quick: bool) -> None:
    import numba

    global _tridiag_values
    _tridiag_values = numba.njit(_tridiag_values_py)
    runners = _eig_runners()
    sizes = (4, 6, 8, 12, 16, 20, 30, 40, 60, 100) if quick else (4, 6, 8, 10, 12, 16, 20, 30, 40, 60, 100, 200)
    print(
        "\n### Symmetric eigensolvers for one row of the span (µs per n×n matrix, CPU time, median of 3; "
        "BLAS single-threaded)\n"
    )
    rng = np.random.default_rng(0)
    rows = []
    for n in sizes:
        batch = max(2, int((4000 if quick else 20000) / n**2))
        a = rng.normal(size=(batch, n, n))
        spd = a @ a.transpose(0, 2, 1) + n * np.eye(n)
        row = [n]
        for fn in runners.values():
            fn(spd[:1], 1)
            samples = []
            for _ in range(3):
                reps = 1 if n >= 100 else 2
                t0 = time.process_time()
                fn(spd, reps)
                samples.append((time.process_time() - t0) / (reps * batch))
            row.append(f"{sorted(samples)[1] * 1e6:,.2f}")
        rows.append(row)
    print_table(["n", *runners], rows)
    print(
        "\nThe kernels use the compiled solver with eigenvectors as rows at every size (the same "
        "operations as the original, bit for bit, and faster from n ≈ 20 by vectorised rotations). "
        "See docs/benchmarks.md for what the columns say about the crossover. "
        f"numba threads: {_jit.runtime_info()['threads']}."
    )


def section_multipliers(quick: bool) -> None:
    import inspect

    import formation_env
    from formation_env.law import _constrained

    print("\n### The multipliers deferred: `make_vec_env` B = 1024, env-steps/s\n")
    real = _constrained.step_kernel
    at = list(inspect.signature(_constrained._step).parameters).index("want_hmult")

    def asking(fn):
        def call(*args):
            args = list(args)
            args[at] = True
            return fn(*args)

        return call

    eager = (asking(real[0]), asking(real[1]))
    windows, steps, batch = (9, 4, 256) if quick else (41, 8, 1024)
    rows = []
    for scen in ("paper_circle", "unicycle_line", "towing_chain", "rigid_transport"):
        venv = formation_env.make_vec_env(scen, batch, seed=0)
        venv.reset()
        rng = np.random.default_rng(0)
        acts = [rng.uniform(-1, 1, (venv.num_envs, venv.action_space.shape[0])).astype(np.float32) for _ in range(8)]
        for k in range(20):
            venv.step(acts[k % 8])
        times = {"computed in the stage": [], "deferred": []}
        try:
            for _ in range(windows):
                for name in times:
                    _constrained.step_kernel = eager if name == "computed in the stage" else real
                    t0 = time.perf_counter()
                    for k in range(steps):
                        venv.step(acts[k % 8])
                    times[name].append((time.perf_counter() - t0) / steps)
        finally:
            _constrained.step_kernel = real
        venv.close()
        e, d = (float(np.median(v)) for v in times.values())
        rows.append([scen, batch, f"{batch / e / 1e3:.1f}k", f"{batch / d / 1e3:.1f}k", f"{e / d:.2f}"])
    print_table(["scenario", "B", "computed in the stage", "deferred", "speed-up"], rows, left=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer repeats and sizes (for a smoke run)")
    ap.add_argument(
        "--only", nargs="+", choices=("steps", "eig", "multipliers"), default=["steps", "eig", "multipliers"]
    )
    ap.add_argument("--eig-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.eig_child:
        _section_eig(args.quick)
        return
    print(machine_line())
    if "steps" in args.only:
        section_steps(args.quick)
    if "eig" in args.only:
        section_eig(args.quick)
    if "multipliers" in args.only:
        section_multipliers(args.quick)


if __name__ == "__main__":
    main()
