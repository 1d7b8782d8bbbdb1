"""Where one env step goes: its time split into the phases of the law, the world and the env.

    python benchmarks/profile_step.py [--scenario towing_chain] [--robots N] [--batch B]
        [--steps 300] [--budget 5] [--kernels] [--quick]
    python benchmarks/profile_step.py --all      # the set of issue 15 (see ALL below)
    formation-env bench profile [...]

B = 1 steps ``parallel_env`` (PettingZoo), B > 1 ``make_vec_env`` (SB3 VecEnv), with random
actions and auto-reset, as the speed tables do. The step is first timed bare, then with
``time.perf_counter`` wrapped around the functions that make up its phases (patched in for the
run and restored after). Time is *exclusive*: a phase called inside another (the obstacle
distance field inside the fields, a Jacobian inside a projection) is counted once, in the inner
phase, so the rows add up to the hooked step. Rows are grouped by the top-level phase they run
in (the law step, collision resolve, the diagnosis for the observation, …); "rest of …" is the
group's own time outside the inner phases, and "API wrapper" is everything outside the
phases (PettingZoo / VecEnv dicts and checks, bookkeeping in ``FormationCore.step``).
The hooks cost ~1 µs a call: the header shows the bare and the hooked step time.

``--kernels`` adds a second pass that times every compiled kernel launched through
``formation_env._jit.pick`` (inclusive, per kernel).

A hook whose function is not found (the code moved on) is listed under the table, not fatal.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine_line, pettingzoo_stepper, print_table, timed_loop, vec_stepper

import formation_env

#: (scenario, robots or None for the config's, batch) of issue 15's profile request
ALL = (
    ("paper_circle", None, 1),
    ("towing_chain", None, 1),
    ("unicycle_line", None, 1),
    ("rigid_transport", None, 1),
    ("swarm", 20, 1),
    ("swarm", 100, 1),
    ("towing_chain", None, 1024),
)

#: top-level phases, in step order: (module or class path, attribute, name)
TOP = (
    ("formation_env.envs.core:FormationCore", "decode", "decode actions"),
    ("formation_env.envs.core", "law_step", "law step"),
    ("formation_env.world:World", "resolve", "collision resolve"),
    ("formation_env.envs.core", "holonomic_residuals", "holonomic residuals"),
    ("formation_env.envs.core:FormationCore", "_holonomic_residual", "holonomic residuals"),
    ("formation_env.envs.core:FormationCore", "_diagnose", "diagnosis for observation"),
    ("formation_env.envs.core", "diagnose", "diagnosis for observation"),
    ("formation_env.envs._fused:FusedDiagnose", "__call__", "diagnosis for observation"),
    ("formation_env.world:World", "robot_contacts", "contacts and clearance"),
    ("formation_env.world:World", "clearance", "contacts and clearance"),
    ("formation_env.envs.core:FormationCore", "_team_errors", "team errors"),
    ("formation_env.envs.core:FormationCore", "_rewards", "rewards"),
    ("formation_env.envs.core:FormationCore", "_bookkeeping", "team errors, rewards, curvature, observation (one kernel)"),
    ("formation_env.envs.core:FormationCore", "observe", "observation"),
    ("formation_env.envs.core:FormationCore", "reset", "auto-reset"),
)
#: inner phases (counted in whichever top-level phase calls them)
INNER = (
    ("formation_env.world:World", "geometry", "obstacle distance field (world)"),
    ("formation_env.law.step", "evaluate_fields", "fields"),
    ("formation_env.law.constraints:_HolonomicStack", "jacobian", "constraint Jacobians"),
    ("formation_env.law.constraints:_HolonomicStack", "residual", "constraint residuals"),
    ("formation_env.law.span", "_mass_scaled_tangent", "tangent basis"),
    ("formation_env.law.step", "_span_modes", "span / eigensolve"),
    ("formation_env.law.step", "_span_compiled", "span / eigensolve"),
    ("formation_env.envs.core:FormationCore", "_curvature", "curvature (robot blocks)"),
    ("formation_env.law.step", "project_velocity", "velocity projection"),
    ("formation_env.law.step", "turn_rate", "turn rate (non-holonomic)"),
    ("formation_env.law.step:_StagePlan", "saturation", "saturation"),
    ("formation_env.law.step", "speed_limits", "saturation"),
    ("formation_env.law.step", "velocity_residual", "velocity residual"),
    ("formation_env.law.step:FormationModel", "project", "position projection"),
    ("formation_env.law.step", "_law_step_free", "free-team stage kernel"),
    ("formation_env.law.step", "_compiled_stage", "constrained stage kernel (steps 4–8)"),
    ("formation_env.law.step", "_diagnose_compiled", "constrained span kernel (steps 2–3)"),
    ("formation_env.envs._fused:FusedDiagnose", "_launch", "fused kernel: geometry, fields, span (steps 1–3)"),
)
TOP_NAMES = tuple(dict.fromkeys(name for *_, name in TOP))
API = "API wrapper (outside the phases)"


def _resolve(path: str):
    import importlib

    mod, _, cls = path.partition(":")
    obj = importlib.import_module(mod)
    return getattr(obj, cls) if cls else obj


class PhaseTimer:
    """Exclusive wall time per (top-level phase, phase), by a stack of open calls.

    ``clock``: the time source (``time.perf_counter``; a test passes a fake one).
    """

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self.clock = clock
        self.excl: dict[tuple[str, str], float] = defaultdict(float)
        self.calls: dict[tuple[str, str], int] = defaultdict(int)
        self.stack: list[list[Any]] = []  # [name, child seconds]
        self.missing: list[str] = []

    def wrap(self, fn: Callable, name: str) -> Callable:
        stack, excl, calls = self.stack, self.excl, self.calls
        perf = self.clock

        def timed(*args, **kwargs):
            # the position projection that collision resolve calls back is its re-projection
            nm = "collision re-projection" if name == "position projection" and stack and stack[0][0] == "collision resolve" else name
            stack.append([nm, 0.0])
            t0 = perf()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = perf() - t0
                _, child = stack.pop()
                top = stack[0][0] if stack else nm
                excl[(top, nm)] += dt - child
                calls[(top, nm)] += 1
                if stack:
                    stack[-1][1] += dt

        timed.__wrapped__ = fn
        return timed

    @contextlib.contextmanager
    def hooked(self) -> Iterator[None]:
        undo = []
        try:
            for path, attr, name in (*TOP, *INNER):
                try:
                    owner = _resolve(path)
                    static = inspect.getattr_static(owner, attr)
                except (ImportError, AttributeError):
                    self.missing.append(f"{path}.{attr} ({name})")
                    continue
                if isinstance(static, staticmethod):
                    new: Any = staticmethod(self.wrap(static.__func__, name))
                elif isinstance(static, classmethod):
                    new = classmethod(self.wrap(static.__func__, name))
                elif callable(static):
                    new = self.wrap(static, name)
                else:
                    self.missing.append(f"{path}.{attr} ({name}: not a function)")
                    continue
                undo.append((owner, attr, static))
                setattr(owner, attr, new)
            yield
        finally:
            for owner, attr, old in reversed(undo):
                setattr(owner, attr, old)


class KernelTimer:
    """Inclusive wall time per compiled kernel launched through ``formation_env._jit.pick``."""

    def __init__(self) -> None:
        self.time: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)

    @contextlib.contextmanager
    def hooked(self) -> Iterator[None]:
        from formation_env import _jit

        orig = _jit.pick
        perf = time.perf_counter

        def pick(pair, rows):
            fn = orig(pair, rows)
            name = getattr(getattr(pair[0], "py_func", pair[0]), "__name__", "kernel")
            name += " (parallel)" if fn is not pair[0] else ""

            def timed(*args):
                t0 = perf()
                try:
                    return fn(*args)
                finally:
                    self.time[name] += perf() - t0
                    self.calls[name] += 1

            return timed

        _jit.pick = pick
        try:
            yield
        finally:
            _jit.pick = orig


def _stepper(scenario: str, robots: int | None, batch: int):
    ov = {"robots.count": robots} if robots else None
    if batch == 1:
        env = formation_env.parallel_env(scenario, overrides=ov)
        return pettingzoo_stepper(env), env.num_agents
    venv = formation_env.make_vec_env(scenario, batch, seed=0, overrides=ov)
    venv.reset()
    return vec_stepper(venv), venv.num_robots


def profile(scenario: str, robots: int | None, batch: int, steps: int, budget: float,
            kernels: bool = False, warmup: int = 5, rounds: int = 3) -> dict[str, Any]:
    """``rounds`` × (a bare pass, a hooked pass) of ``steps`` steps (or ``budget`` s) each,
    alternated so drift in the machine's load hits both; returns the tables' data."""
    import statistics

    step, n = _stepper(scenario, robots, batch)
    for k in range(warmup):
        step(k)
    timer = PhaseTimer()
    with timer.hooked():
        # FormationCore binds World.geometry when it is built: build the hooked env under the hooks
        hstep, _ = _stepper(scenario, robots, batch)
        for k in range(warmup):
            hstep(k)
    timer.excl.clear()
    timer.calls.clear()
    bare, bare_steps, hdone, hsec = [], 0, 0, 0.0
    for _ in range(rounds):
        done, sec = timed_loop(step, steps, budget)
        bare.append(sec / done)
        bare_steps += done
        with timer.hooked():
            done, sec = timed_loop(hstep, steps, budget)
        hdone += done
        hsec += sec
    out = {
        "scenario": scenario, "robots": n, "batch": batch, "steps": bare_steps,
        "bare": statistics.median(bare), "hooked_steps": hdone, "hooked": hsec / hdone,
        "excl": dict(timer.excl), "calls": dict(timer.calls), "missing": sorted(set(timer.missing)),
    }
    if kernels:
        kt = KernelTimer()
        with kt.hooked():  # _jit.pick is looked up at every launch: the bare env serves
            kdone, ksec = timed_loop(step, steps, budget)
        out["kernels"] = {"steps": kdone, "step": ksec / kdone, "time": dict(kt.time), "calls": dict(kt.calls)}
    return out


def print_profile(p: dict[str, Any]) -> None:
    n, b, hs = p["robots"], p["batch"], p["hooked_steps"]
    total = p["hooked"]
    api = "PettingZoo parallel_env" if b == 1 else "SB3 VecEnv (make_vec_env)"
    print(f"\n### {p['scenario']} ({n} robots), B = {b}, {api}\n")
    print(
        f"step: {p['bare'] * 1e3:,.3f} ms bare (median of passes; {b / p['bare']:,.0f} env-steps/s, "
        f"{p['steps']} steps), {total * 1e3:,.3f} ms with the hooks ({hs} steps); shares are of the hooked step\n"
    )
    excl, calls = p["excl"], p["calls"]
    rows = []
    accounted = 0.0
    tops = list(TOP_NAMES) + sorted({k[0] for k in excl} - set(TOP_NAMES))
    for top in tops:
        keys = [k for k in excl if k[0] == top]
        if not keys:
            continue
        incl = sum(excl[k] for k in keys)
        accounted += incl
        rows.append([f"**{top}**", f"{incl / hs * 1e3:,.3f}", f"{100 * incl / hs / total:.1f}%", ""])
        inner = sorted((k for k in keys if k[1] != top), key=lambda k: -excl[k])
        small = [k for k in inner if excl[k] / hs / total < 0.001]
        for k in inner:
            if k not in small:
                rows.append([f"  › {k[1]}", f"{excl[k] / hs * 1e3:,.3f}", f"{100 * excl[k] / hs / total:.1f}%", f"{calls[k] / hs:.2g}"])
        if small:
            t = sum(excl[k] for k in small)
            rows.append([f"  › {len(small)} phase{'s' if len(small) > 1 else ''} under 0.1% each", f"{t / hs * 1e3:,.3f}", f"{100 * t / hs / total:.1f}%", ""])
        if (top, top) in excl and inner:
            k = (top, top)
            rows.append([f"  › rest of {top}", f"{excl[k] / hs * 1e3:,.3f}", f"{100 * excl[k] / hs / total:.1f}%", ""])
    rest = total * hs - accounted
    rows.append([API, f"{rest / hs * 1e3:,.3f}", f"{100 * rest / hs / total:.1f}%", ""])
    print_table(["phase", "ms / step", "share", "calls / step"], rows, left=1)
    if p["missing"]:
        print("\nhooks not found (not timed): " + "; ".join(p["missing"]))
    k = p.get("kernels")
    if k:
        print(f"\ncompiled kernels (inclusive, a separate pass: {k['step'] * 1e3:,.3f} ms / step over {k['steps']} steps):\n")
        ks = k["steps"]
        krows = [
            [name, f"{t / ks * 1e3:,.3f}", f"{100 * t / ks / k['step']:.1f}%", f"{k['calls'][name] / ks:.2g}"]
            for name, t in sorted(k["time"].items(), key=lambda kv: -kv[1])
        ]
        print_table(["kernel", "ms / step", "share", "calls / step"], krows, left=1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="towing_chain")
    ap.add_argument("--robots", type=int, default=None, help="robots.count override")
    ap.add_argument("--batch", type=int, default=1, help="B: 1 = parallel_env, > 1 = make_vec_env")
    ap.add_argument("--steps", type=int, default=None, help="steps per pass (default 300 at B = 1, 30 above)")
    ap.add_argument("--budget", type=float, default=2.0, help="seconds at most per pass")
    ap.add_argument("--all", action="store_true", help="every case of issue 15's profile request")
    ap.add_argument("--kernels", action="store_true", help="also time each compiled kernel")
    ap.add_argument("--quick", action="store_true", help="smoke run: a few steps per pass")
    args = ap.parse_args(argv)
    from formation_env import _jit

    print("## One env step, phase by phase\n")
    print(f"- {machine_line()}")
    print(f"- kernels {'on, threading layer ' + _jit.threading_layer() if _jit.enabled() else 'off (numpy reference)'}")
    cases = ALL if args.all else ((args.scenario, args.robots, args.batch),)
    for scenario, robots, batch in cases:
        steps = args.steps or (300 if batch == 1 else 30)
        budget = args.budget
        if args.quick:
            steps, budget = 3, 0.05
        p = profile(scenario, robots, batch, steps, budget, args.kernels,
                    warmup=1 if args.quick else 5, rounds=1 if args.quick else 3)
        print_profile(p)
    return 0


if __name__ == "__main__":
    main()
