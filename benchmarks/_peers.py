"""The peers of issue 15, each measured in its own worker process beside formation_env.

    python benchmarks/_peers.py                 # which peers are installed, and their versions
    python benchmarks/_peers.py --serve NAME    # a worker (spoken to by bench_peers.py)

Peers (optional: ``pip install -e ".[bench]"``, see docs/benchmarks.md):

- ``mpe2``: MPE2 ``simple_spread`` (``simple_spread_v4`` in mpe2 ≥ 1.2, ``simple_spread_v3``
  before; whichever the installed MPE2 has), PettingZoo ``parallel_env``, continuous actions,
  ``max_cycles=25``, N agents and N landmarks, through the same loop as formation_env's
  ``parallel_env`` rows (``_util.pettingzoo_stepper``).
- ``vmas``: VMAS ``navigation`` (its defaults: 12-ray lidar, collisions) on CPU, B envs, random
  continuous actions, under ``torch.no_grad()``; each repeat runs at 1 and at 2 torch threads
  and keeps the faster (on a loaded 2-core machine torch's OpenMP pool at 2 threads can run
  30× slower than at 1; on a quiet one 2 may win).
- ``navground``: navground's C++ world through its Python bindings, ORCA, 100 agents, in
  navground's own example experiments (``navground_examples_yaml/experiment/cross.yaml`` and
  ``corridor.yaml``: thymio-like 2WDiff robots, radius 0.08 m, 0.166 m/s, bounded sensing of 5 m)
  scaled to 100 agents at the examples' density, with ORCA in place of HL, and 4 disc obstacles
  in the Cross. One world-step = every agent acting once (``World.run(k, 0.1)``).
- ``jaxmarl``: JaxMARL MPE ``simple_spread`` (N agents, N landmarks), ``jax.jit(jax.vmap(env.step))``
  on CPU at batch B (auto-reset inside the step), continuous or discrete actions sampled up front.

Each peer runs in a separate process so that torch's OpenMP threads and jax's XLA runtime
neither share formation_env's process nor spin beside its numba threads; the main process and
the worker take turns (one waits on a pipe while the other measures), repeat by repeat.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent

#: how to install each peer (what a "not installed" row prints)
INSTALL = {
    "mpe2": "pip install mpe2",
    "vmas": "pip install vmas",
    "navground": "pip install 'navground>=0.7,<0.8'",
    "jaxmarl": "pip install 'jaxmarl>=0.2,<0.3' 'gymnax<1'",
}
PEERS = tuple(INSTALL)

# navground's example group (navground_examples_yaml/experiment/*.yaml) with ORCA for HL
_NAVGROUND_GROUP = """
groups:
  - type: thymio
    number: @N@
    radius: 0.08
    control_period: 0.1
    speed_tolerance: 0.02
    kinematics: {type: 2WDiff, wheel_axis: 0.094, max_speed: 0.166}
    behavior: {type: ORCA, optimal_speed: 0.12, horizon: 5.0, safety_margin: 0.02}
    state_estimation: {type: Bounded, range: 5.0}
"""
#: 20 agents on side 4 in the example; 100 agents at that density: side 4·√5 ≈ 9
NAVGROUND_CROSS = (
    """
type: Cross
side: 9.0
agent_margin: 0.1
target_margin: 0.1
tolerance: 0.5
obstacles:
  - {position: [1.5, 1.5], radius: 0.4}
  - {position: [-1.5, 1.5], radius: 0.4}
  - {position: [1.5, -1.5], radius: 0.4}
  - {position: [-1.5, -1.5], radius: 0.4}
"""
    + _NAVGROUND_GROUP
)
#: 20 agents in 8 m × 0.6 m in the example; 100 agents at that density: 20 m × 1.2 m
NAVGROUND_CORRIDOR = """
type: Corridor
length: 20.0
width: 1.2
""" + _NAVGROUND_GROUP


# ============================================================================ worker side


def _info(name: str) -> dict[str, Any]:
    """Whether peer ``name`` imports here, its version and what the harness will run."""
    from importlib.metadata import version

    if name == "mpe2":
        mod = _mpe2_spread()
        return {"version": version("mpe2"), "detail": f"mpe2.{mod.__name__.split('.')[-1]}"}
    if name == "vmas":
        import torch
        import vmas  # noqa: F401

        return {"version": version("vmas"), "detail": f"torch {torch.__version__}, CPU"}
    if name == "navground":
        from navground import sim  # noqa: F401

        return {"version": version("navground"), "detail": "ORCA, C++ core"}
    if name == "jaxmarl":
        with contextlib.redirect_stdout(io.StringIO()):  # it prints on import
            import jax
            import jaxmarl  # noqa: F401
        return {
            "version": version("jaxmarl"),
            "detail": f"jax {jax.__version__} on {jax.devices()[0].platform.upper()}",
        }
    raise ValueError(f"unknown peer {name!r}; expected one of {PEERS}")


def _mpe2_spread():
    """MPE2's simple_spread module: v4 (mpe2 ≥ 1.2) or v3 (before)."""
    try:
        from mpe2 import simple_spread_v4 as mod
    except ImportError:
        from mpe2 import simple_spread_v3 as mod
    return mod


class _Runner:
    """One prepared peer workload: ``once(steps, budget)`` measures one repeat.

    ``variants``: settings to try within each repeat (``before()`` applies one, e.g. a torch
    thread count); the repeat reports the fastest, each getting an equal share of the budget.
    """

    def __init__(self, step, units: float, *, chunk: int = 1, sync=None, variants=None) -> None:
        self.step, self.units, self.chunk, self.sync = step, units, chunk, sync
        self.variants = variants or [("", None)]
        self.label = ""

    def once(self, steps: int, budget: float) -> dict[str, Any]:
        from _util import timed_loop

        best: dict[str, Any] = {}
        for name, before in self.variants:
            if before is not None:
                before()
            done, sec = timed_loop(
                self.step, steps, budget / len(self.variants), chunk=self.chunk, sync=self.sync
            )
            rate = self.units * done / sec
            if not best or rate > best["rate"]:
                best = {"rate": rate, "steps": done, "seconds": sec, "variant": name}
        return best


def _build(spec: dict[str, Any]) -> _Runner:
    peer = spec["peer"]
    if peer == "mpe2":
        from _util import pettingzoo_stepper

        mod = _mpe2_spread()
        n = int(spec["n"])
        env = mod.parallel_env(N=n, max_cycles=25, continuous_actions=True)
        step = pettingzoo_stepper(env)
        for k in range(20):
            step(k)
        r = _Runner(step, 1.0)
        r.label = f"MPE2 {mod.__name__.split('.')[-1]} N={n}"
        return r
    if peer == "vmas":
        import torch
        import vmas

        n, b = int(spec["n"]), int(spec["b"])
        env = vmas.make_env(
            "navigation", num_envs=b, device="cpu", continuous_actions=True, n_agents=n, seed=0
        )
        env.reset()
        acts = [[env.get_random_action(a) for a in env.agents] for _ in range(8)]

        def step(k: int) -> None:
            with torch.no_grad():
                env.step(acts[k % 8])

        threads = [int(t) for t in spec.get("threads", (1, 2))]
        variants = [(f"{t} torch threads", lambda t=t: torch.set_num_threads(t)) for t in threads]
        for _, before in variants:  # warm both thread pools
            before()
            for k in range(2):
                step(k)
        r = _Runner(step, float(b), variants=variants)
        r.label = f"VMAS navigation N={n} B={b} (faster of {'/'.join(map(str, threads))} torch threads)"
        return r
    if peer == "navground":
        from navground import sim

        n = int(spec.get("n", 100))
        text = {"cross": NAVGROUND_CROSS, "corridor": NAVGROUND_CORRIDOR}[spec["scenario"]]
        world = sim.load_scenario(text.replace("@N@", str(n))).make_world(seed=0)
        world.run(20, 0.1)
        chunk = 10
        r = _Runner(lambda k: world.run(1, 0.1), 1.0, chunk=chunk)
        obs = len(world.obstacles)
        r.label = f"navground ORCA {spec['scenario'].capitalize()} {n} agents" + (
            f", {obs} obstacles" if obs else ""
        )
        return r
    if peer == "jaxmarl":
        with contextlib.redirect_stdout(io.StringIO()):
            import jax
            import jaxmarl
            from jaxmarl.environments.mpe.default_params import CONTINUOUS_ACT, DISCRETE_ACT

        n, b, kind = int(spec["n"]), int(spec["b"]), spec["action"]
        env = jaxmarl.make(
            "MPE_simple_spread_v3",
            num_agents=n,
            num_landmarks=n,
            action_type={"continuous": CONTINUOUS_ACT, "discrete": DISCRETE_ACT}[kind],
        )
        _, state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), b))
        stepf = jax.jit(jax.vmap(env.step))
        acts, keys = [], []
        for k in range(8):
            ks = jax.random.split(jax.random.PRNGKey(k + 1), n + 1)
            acts.append(
                {
                    a: jax.vmap(env.action_space(a).sample)(jax.random.split(ks[i], b))
                    for i, a in enumerate(env.agents)
                }
            )
            keys.append(jax.random.split(ks[n], b))
        box = {"state": state}

        def step(k: int) -> None:
            box["state"] = stepf(keys[k % 8], box["state"], acts[k % 8])[1]

        for k in range(3):
            step(k)
        jax.block_until_ready(box["state"])
        r = _Runner(
            step, float(b), chunk=10 if b > 1 else 50,
            sync=lambda: jax.block_until_ready(box["state"]),
        )
        r.label = f"JaxMARL simple_spread N={n} B={b} {kind}"
        return r
    raise ValueError(f"unknown peer {peer!r}")


def serve(name: str) -> None:
    """Answer JSON requests, one a line, on stdin; everything else the peer prints goes to stderr."""
    sys.path.insert(0, str(HERE))
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)  # stray prints of the peers must not corrupt the protocol
    cache: dict[str, _Runner] = {}
    for line in sys.stdin:
        req = json.loads(line)
        try:
            op = req["op"]
            if op == "info":
                ans = {"ok": True, **_info(name)}
            elif op == "prepare":
                if req["key"] not in cache:
                    cache[req["key"]] = _build(req["spec"])
                ans = {"ok": True, "label": cache[req["key"]].label}
            elif op == "once":
                ans = {"ok": True, **cache[req["key"]].once(int(req["steps"]), float(req["budget"]))}
            elif op == "quit":
                break
            else:
                ans = {"ok": False, "error": f"unknown op {op!r}"}
        except ImportError as exc:
            ans = {"ok": False, "missing": True, "error": f"{type(exc).__name__}: {exc}"}
        except Exception as exc:  # reported in the row, the harness goes on
            ans = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        out.write(json.dumps(ans) + "\n")


# ============================================================================ client side


class PeerError(RuntimeError):
    """A peer could not be run (``missing``: it is not installed)."""

    def __init__(self, message: str, missing: bool = False) -> None:
        super().__init__(message)
        self.missing = missing


class PeerClient:
    """The main process's end of one peer's worker (started on first use)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._proc: subprocess.Popen | None = None
        self._err = tempfile.TemporaryFile(mode="w+")
        self._info: dict[str, Any] | None = None

    def _ask(self, req: dict[str, Any]) -> dict[str, Any]:
        if self._proc is None:
            self._proc = subprocess.Popen(
                [sys.executable, str(Path(__file__).resolve()), "--serve", self.name],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=self._err,
                text=True,
                bufsize=1,
            )
        assert self._proc.stdin is not None and self._proc.stdout is not None
        try:
            self._proc.stdin.write(json.dumps(req) + "\n")
            self._proc.stdin.flush()
            line = self._proc.stdout.readline()
        except BrokenPipeError:
            line = ""
        if not line:
            self._err.seek(0)
            tail = self._err.read()[-600:].strip()
            raise PeerError(f"{self.name} worker died: {tail or 'no output'}")
        ans = json.loads(line)
        if not ans.get("ok"):
            raise PeerError(ans.get("error", "failed"), bool(ans.get("missing")))
        return ans

    def info(self) -> dict[str, Any]:
        """``{"available": bool, "version", "detail"}`` or ``{"available": False, "why"}``."""
        if self._info is None:
            try:
                self._info = {"available": True, **self._ask({"op": "info"})}
            except PeerError as exc:
                self._info = {"available": False, "missing": exc.missing, "why": str(exc)}
        return self._info

    def unavailable_text(self) -> str | None:
        """What a row prints when this peer cannot run, else None."""
        inf = self.info()
        if inf["available"]:
            return None
        if inf.get("missing"):
            return f"not installed ({INSTALL[self.name]})"
        return f"failed: {inf['why']}"

    def prepare(self, key: str, spec: dict[str, Any]) -> str:
        return self._ask({"op": "prepare", "key": key, "spec": spec})["label"]

    def once(self, key: str, steps: int, budget: float) -> float:
        return float(self._ask({"op": "once", "key": key, "steps": steps, "budget": budget})["rate"])

    def close(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            try:
                assert self._proc.stdin is not None
                self._proc.stdin.write(json.dumps({"op": "quit"}) + "\n")
                self._proc.stdin.flush()
                self._proc.stdin.close()
                self._proc.wait(timeout=30)
            except Exception:
                self._proc.kill()
                self._proc.wait()
        self._proc = None
        self._err.close()


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--serve":
        serve(sys.argv[2])
        return
    sys.path.insert(0, str(HERE))
    from _util import print_table

    rows = []
    for name in PEERS:
        c = PeerClient(name)
        try:
            inf = c.info()
            rows.append(
                [name, inf.get("version", "–"), inf.get("detail", "–")]
                if inf["available"]
                else [name, "–", c.unavailable_text()]
            )
        finally:
            c.close()
    print_table(["peer", "version", "runs"], rows)


if __name__ == "__main__":
    main()
