"""The symmetric eigensolver's crossover: the package's compiled tred2/tql2 against LAPACK.

    python benchmarks/bench_eig.py [--sizes 6 12 20 40 60 80 100 140 200 400] [--batch 1]
        [--repeats 5] [--quick] [--swarm]

For each size n it times, on the same random symmetric matrices (B of them), the compiled
per-row solver (``formation_env.law._kernels._sym_eig`` through ``_eig._eig_kernel``) and
``numpy.linalg.eigh`` (LAPACK), and the span's T = I direction both ways (the whole step 3 of
the global scheme: eigendecomposition and modal weighting), and prints a Markdown table with the
ratio and the crossover it implies for ``formation_env.law._eig.EIG_CROSSOVER`` (the largest n
at which the compiled solver is still the faster one, below the first size where LAPACK wins).
Medians of ``--repeats`` runs of at least 0.2 s each. LAPACK runs as the law runs it
(``_eig.lapack_eigh``: numpy's OpenBLAS on one thread for the call, where numpy's BLAS is
OpenBLAS; the header says).

``--swarm`` adds the global scheme where it matters: ``parallel_env("swarm")`` at 100 robots with
``law.scheme: global``, random actions, with the tridiagonal step that takes only the modes below
the floor (``law._eig._FEW_MODES``, the default) and with dstevd's every eigenpair, alternated over
100-step stretches in one process (medians of ``--repeats``), and the span alone on the matrices
those steps produced.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine_line, median_time, print_table

from formation_env import _jit
from formation_env.law import _eig, _kernels


def _span_kernel(grad, hess, mc, want_modes=False):
    b, n = grad.shape
    h, mu = np.empty((b, n)), np.empty((b, n))
    modes = np.empty((b, n, n)) if want_modes else np.empty((1, 1, 1))
    _jit.pick(_kernels.span_kernel, b)(grad, hess, mc, 0.05, 0.5, grad, False, want_modes, h, mu, modes, _jit.nchunk(b))
    return h


def _span_lapack(grad, hess, mc):
    from formation_env.law.span import _free_modes, _weighted

    mu, modes = _free_modes(hess, np.broadcast_to(mc, grad.shape), _eig.lapack_eigh)
    return _weighted(grad / 0.5, modes, np.maximum(np.abs(mu), 0.05))


def _span_no_modes(grad, hess, mc, few=True):
    """What the span uses above the crossover when it needs no modes (free teams): dsytrd +
    dsterf + only the eigenvectors below the floor (``few``) or dstevd's all, + Q on two
    vectors (``_eig.newton_direction``)."""
    from formation_env.law.span import _span_compiled

    before = _eig._FEW_MODES
    _eig._FEW_MODES = few
    try:
        return _span_compiled(grad, hess, mc, 0.05, 0.5, None, False)[0]
    finally:
        _eig._FEW_MODES = before


def swarm_section(repeats: int) -> None:
    """The global scheme at 100 robots with either tridiagonal step (see the module docstring)."""
    import time

    import formation_env

    env = formation_env.parallel_env("swarm", overrides={"robots.count": 100, "law.scheme": "global"})
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = [{a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.possible_agents}
            for _ in range(16)]  # fmt: skip
    recorded = []
    real = _eig.newton_direction

    def record(c, q, floor):
        if len(recorded) < 40:
            recorded.append((c.copy(), q.copy(), floor))
        return real(c, q, floor)

    def run(n):
        for k in range(n):
            if not env.agents:
                env.reset()
            env.step(acts[k % 16])

    before = _eig._FEW_MODES
    _eig.newton_direction = record
    try:
        run(40)
    finally:
        _eig.newton_direction = real
    rates = {True: [], False: []}
    spans = {True: [], False: []}
    try:
        for _ in range(repeats):
            for few in (True, False):
                _eig._FEW_MODES = few
                t = time.perf_counter()
                run(100)
                rates[few].append(100 / (time.perf_counter() - t))
                t = time.perf_counter()
                for c, q, floor in recorded:
                    real(c, q, floor)
                spans[few].append((time.perf_counter() - t) / len(recorded))
    finally:
        _eig._FEW_MODES = before
    print("\n## The global scheme at 100 robots (`swarm`, `law.scheme: global`), either tridiagonal step\n")
    rows = [[name, f"{np.median(rates[few]):,.0f}", f"{np.median(spans[few]) * 1e3:,.2f}"]
            for name, few in (("modes below the floor + one solve (default)", True), ("dstevd, every mode", False))]  # fmt: skip
    print_table(["tridiagonal step", "env-steps/s", "span (newton_direction) ms, recorded matrices"], rows)
    print(f"\nratio {np.median(rates[True]) / np.median(rates[False]):.2f} (medians of {repeats} "
          "alternating 100-step stretches)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[6, 12, 20, 30, 40, 60, 80, 100, 140, 200, 400])
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="smoke run: tiny sizes, one short repeat")
    ap.add_argument("--swarm", action="store_true", help="also the global scheme at 100 robots, both tridiagonal steps")
    args = ap.parse_args(argv)
    if not _jit.enabled():
        print("the compiled kernels are off (FORMATION_ENV_JIT=0): nothing to compare")
        return 0
    sizes = [6, 12] if args.quick else args.sizes
    repeats, min_time = (1, 0.01) if args.quick else (args.repeats, 0.2)
    print("## Symmetric eigensolver: compiled tred2/tql2 vs LAPACK (numpy.linalg.eigh)\n")
    print(f"- {machine_line()}")
    blas = "one thread per call" if _eig._set_local_threads is not None else "numpy's BLAS threads (not OpenBLAS)"
    print(f"- B = {args.batch}; LAPACK: {blas}; EIG_CROSSOVER now {_eig.EIG_CROSSOVER}\n")
    rng = np.random.default_rng(0)
    rows, crossover, lapack_won = [], None, False
    for n in sizes:
        a = rng.standard_normal((args.batch, n, n))
        a = a + a.transpose(0, 2, 1)
        g = rng.standard_normal((args.batch, n))
        mc = np.ones((1, n))
        w, v = np.empty((args.batch, n)), np.empty((args.batch, n, n))
        kern = _jit.pick(_eig._eig_kernel, args.batch)
        t_own = median_time(lambda k=kern, a=a, w=w, v=v: k(a, w, v), repeats=repeats, min_time=min_time)
        t_lap = median_time(lambda a=a: _eig.lapack_eigh(a), repeats=repeats, min_time=min_time)
        s_own = median_time(lambda g=g, a=a, m=mc: _span_kernel(g, a, m), repeats=repeats, min_time=min_time)
        s_lap = median_time(lambda g=g, a=a, m=mc: _span_lapack(g, a, m), repeats=repeats, min_time=min_time)
        s_tri = (
            median_time(lambda g=g, a=a, m=mc: _span_no_modes(g, a, m), repeats=repeats, min_time=min_time)
            if _eig.use_lapack(n)
            else None
        )
        s_all = (
            median_time(lambda g=g, a=a, m=mc: _span_no_modes(g, a, m, False), repeats=repeats, min_time=min_time)
            if _eig.use_lapack(n)
            else None
        )
        if not lapack_won and s_lap < s_own:
            lapack_won = True
        if not lapack_won:
            crossover = n
        rows.append([n, f"{t_own * 1e6:,.1f}", f"{t_lap * 1e6:,.1f}", f"{t_own / t_lap:.2f}",
                     f"{s_own * 1e6:,.1f}", f"{s_lap * 1e6:,.1f}", f"{s_own / s_lap:.2f}",
                     "–" if s_tri is None else f"{s_tri * 1e6:,.1f}",
                     "–" if s_tri is None else f"{s_tri / s_lap:.2f}",
                     "–" if s_all is None else f"{s_all * 1e6:,.1f}"])
    print_table(["n", "tred2/tql2 µs", "LAPACK eigh µs", "ratio", "span (compiled) µs", "span (LAPACK) µs", "ratio",
                 "span without modes µs (dsytrd + dsterf + modes below the floor)", "vs span (LAPACK)",
                 "same with dstevd's every mode µs"], rows)
    print(f"\ncrossover (the compiled span is faster up to n = {crossover}; "
          f"formation_env.law._eig.EIG_CROSSOVER = {_eig.EIG_CROSSOVER})")
    if args.swarm:
        swarm_section(1 if args.quick else args.repeats)
    return 0


if __name__ == "__main__":
    main()
