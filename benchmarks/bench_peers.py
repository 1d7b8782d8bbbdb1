"""Every row of issue 15's speed table, with each peer measured in the same run.

    python benchmarks/bench_peers.py [--quick] [--only single vec swarm swarm_vec jaxmarl]
        [--repeats 3] [--budget 3] [--all-scenarios] [--no-peers] [--json out.json]
    formation-env bench peers [...]

Sections (one Markdown table each; every row shows the issue's target and whether it is met):

- ``single``: ``parallel_env`` with random actions (sampled up front) and auto-reset, one
  env-step = every agent acting once, for corridor (4), paper_circle (3), towing_chain (4),
  unicycle_line (3), rigid_transport (4), beside MPE2 ``simple_spread`` with the same N through
  the same loop. Target: ≥ 2× MPE2.
- ``vec``: ``make_vec_env`` at B = 1024 (env-steps/s = B × steps/s) for towing_chain (4) and swarm
  (N = 10, ``overrides={"robots.count": 10}``) beside VMAS ``navigation`` with the same N and B
  on CPU. Target: ≥ 2× VMAS.
- ``swarm``: ``parallel_env("swarm")`` at N = 20, 100 and 1,000 robots, in its default scheme and
  in ``law.scheme: global`` / ``local`` (a column prints "not available" while the config has no
  such option; a refused config prints the refusal), beside navground's ORCA with 100 agents
  (Cross with 4 obstacles for N = 100; corridor for N = 1,000, as in the issue's table).
  Targets: N = 100 ≥ navground Cross in the same run, and ≥ 300 env-steps/s in the global
  scheme; N = 1,000 ≥ 100 env-steps/s.
- ``swarm_vec``: ``make_vec_env("swarm", 64, overrides={"robots.count": 100})`` in
  robot-steps/s (B × N × steps/s). Target: ≥ 200k robot-steps/s.
- ``jaxmarl``: the unconstrained batched rows, corridor (4) and swarm (N = 10) at B = 1024, beside
  JaxMARL's jitted MPE ``simple_spread`` with the same N at B = 1024, continuous and discrete
  actions (and corridor at B = 1 beside JaxMARL at B = 1, for reference). Target: ≥ the faster of
  JaxMARL's two.

formation_env's envs use each scenario's defaults (episode length, success termination) and
reset automatically, as in use. Each row interleaves repeats — ours, then the peer's, ``--repeats``
times — and prints medians, so slow drift of the machine's load hits both sides alike; each
repeat runs a fixed number of steps or ``--budget`` seconds, whichever ends first. Peers run in
worker processes (``_peers.py``); a peer that is not installed prints "not installed (pip
install …)" in its cells. ``--quick`` is a smoke run: one short repeat per cell, numbers
meaningless. The header prints the machine's load before and after: numbers taken beside other
work are only good for ratios within the run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _peers import PEERS, PeerClient, PeerError
from _util import load_now, machine_line, pettingzoo_stepper, print_table, timed_loop, vec_stepper

import formation_env
from formation_env.errors import ConfigError

SECTIONS = ("single", "vec", "swarm", "swarm_vec", "jaxmarl")
SINGLE = ("corridor", "paper_circle", "towing_chain", "unicycle_line", "rigid_transport")
VEC = (("towing_chain", None), ("swarm", {"robots.count": 10}))


# ----------------------------------------------------------------------------- measurements


@dataclass
class Cell:
    """One measured quantity: a median rate, or the text that stands in its place."""

    rate: float | None = None
    text: str | None = None
    samples: list[float] = field(default_factory=list)
    label: str = ""

    def show(self, unit: str = "") -> str:
        if self.rate is None:
            return self.text or "–"
        return _fmt(self.rate) + unit


def _fmt(x: float) -> str:
    if x >= 1e5:
        return f"{x / 1e3:,.0f}k"
    if x >= 1e4:
        return f"{x / 1e3:,.1f}k"
    return f"{x:,.0f}"


class Ours:
    """A formation_env workload: ``parallel_env`` (batch None) or ``make_vec_env`` (batch B)."""

    def __init__(self, scenario: str, overrides: dict | None = None, batch: int | None = None):
        self.scenario, self.overrides, self.batch = scenario, dict(overrides or {}), batch
        self._step: Callable[[int], None] | None = None
        self.units = 1.0
        self.robots = 0

    def key(self) -> tuple:
        return (self.scenario, tuple(sorted(self.overrides.items())), self.batch)

    def prepare(self, warmup: int, budget: float) -> None:
        """Build and warm up for ``warmup`` steps or ``budget`` s (raises ConfigError where the
        config is refused)."""
        if self._step is not None:
            return
        cfg = formation_env.load_config(self.scenario, overrides=self.overrides or None)
        self.robots = cfg.robots.count
        if self.batch is None:
            env = formation_env.parallel_env(cfg)
            step = pettingzoo_stepper(env)
        else:
            venv = formation_env.make_vec_env(cfg, self.batch, seed=0)
            venv.reset()
            step = vec_stepper(venv)
            self.units = float(self.batch)
        timed_loop(step, warmup, budget)
        self._step = step

    def once(self, steps: int, budget: float) -> float:
        assert self._step is not None
        done, sec = timed_loop(self._step, steps, budget)
        return self.units * done / sec


class Harness:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.quick = args.quick
        self.repeats = 1 if args.quick else args.repeats
        self.budget = 0.1 if args.quick else args.budget
        self.warmup = 1 if args.quick else 5
        self.peers = {name: PeerClient(name) for name in PEERS}
        self._ours: dict[tuple, Ours | Cell] = {}
        self.records: list[dict[str, Any]] = []

    def close(self) -> None:
        for c in self.peers.values():
            c.close()

    def steps(self, full: int) -> int:
        return max(2, full // 200) if self.quick else full

    # ------------------------------------------------------------------ cells
    def ours(self, scenario: str, overrides: dict | None = None, batch: int | None = None):
        """A prepared :class:`Ours`, or a :class:`Cell` with the refusal (cached by workload)."""
        w = Ours(scenario, overrides, batch)
        if w.key() not in self._ours:
            try:
                w.prepare(self.warmup, self.budget)
                self._ours[w.key()] = w
            except ConfigError as exc:
                self._ours[w.key()] = Cell(text=f"refused: {exc}")
            except Exception as exc:  # shown in its cell; the other rows still run
                self._ours[w.key()] = Cell(text=f"failed: {type(exc).__name__}: {exc}")
        return self._ours[w.key()]

    def peer(self, spec: dict[str, Any]):
        """``(client, key, label)`` for a prepared peer workload, or a :class:`Cell` saying why not."""
        if self.args.no_peers:
            return Cell(text="skipped (--no-peers)")
        client = self.peers[spec["peer"]]
        why = client.unavailable_text()
        if why is not None:
            return Cell(text=why)
        key = json.dumps(spec, sort_keys=True)
        try:
            return (client, key, client.prepare(key, spec))
        except PeerError as exc:
            return Cell(text=f"failed: {exc}")

    def measure(self, sides: list, steps: list[int]) -> list[Cell]:
        """Interleaved repeats of every side (an :class:`Ours`, a prepared peer or a :class:`Cell`)."""
        cells = [s if isinstance(s, Cell) else Cell() for s in sides]
        for _ in range(self.repeats):
            for s, n, c in zip(sides, steps, cells):
                if isinstance(s, Cell) or c.text is not None:
                    continue
                try:
                    if isinstance(s, Ours):
                        c.samples.append(s.once(self.steps(n), self.budget))
                    else:
                        client, key, c.label = s
                        c.samples.append(client.once(key, self.steps(n), self.budget))
                except PeerError as exc:
                    c.text = f"failed: {exc}"
                except Exception as exc:  # formation_env failed mid-run: say so in the cell
                    c.text = f"failed: {type(exc).__name__}: {exc}"
        for c in cells:
            if c.text is None and c.samples:
                c.rate = statistics.median(c.samples)
        return cells

    def record(self, section: str, workload: str, **cells: Any) -> None:
        rec: dict[str, Any] = {"section": section, "workload": workload}
        for k, v in cells.items():
            if isinstance(v, Cell):
                rec[k] = {"rate": v.rate, "text": v.text, "samples": v.samples, "label": v.label}
            else:
                rec[k] = v
        self.records.append(rec)


def _ratio(a: Cell, b: Cell) -> float | None:
    return a.rate / b.rate if a.rate is not None and b.rate else None


def _met(value: float | None, bar: float) -> str:
    if value is None:
        return "–"
    return "**yes**" if value >= bar else "no"


def _r(x: float | None) -> str:
    return "–" if x is None else f"{x:.2f}"


def _scheme_option() -> str | None:
    """The swarm's default ``law.scheme`` where the config has that option, else None."""
    law = formation_env.load_config("swarm").law
    return getattr(law, "scheme", None)


# ----------------------------------------------------------------------------- sections


def section_single(h: Harness) -> None:
    print("\n### `parallel_env`, single env, vs MPE2 `simple_spread` with the same N\n")
    names = list(SINGLE)
    if h.args.all_scenarios:
        names += [s for s in formation_env.list_scenarios() if s not in names]
    rows = []
    for name in names:
        ours = h.ours(name)
        n = ours.robots if isinstance(ours, Ours) else formation_env.load_config(name).robots.count
        peer = h.peer({"peer": "mpe2", "n": n})
        a, b = h.measure([ours, peer], [2000, 2000])
        ratio = _ratio(a, b)
        rows.append([f"{name} ({n})", a.show(), b.label or "MPE2 simple_spread", b.show(), _r(ratio), "≥ 2×", _met(ratio, 2.0)])
        h.record("single", name, robots=n, ours=a, peer=b, ratio=ratio, target="≥ 2× MPE2")
    print_table(["scenario (N)", "env-steps/s", "peer", "peer env-steps/s", "ratio", "target", "met"], rows, left=1)


def section_vec(h: Harness) -> None:
    print("\n### `make_vec_env`, B = 1024, vs VMAS `navigation` (CPU) with the same N and B\n")
    runs = list(VEC)
    if h.args.all_scenarios:
        runs += [(s, None) for s in formation_env.list_scenarios() if s not in {r[0] for r in VEC}]
    rows = []
    for name, ov in runs:
        ours = h.ours(name, ov, 1024)
        n = ours.robots if isinstance(ours, Ours) else formation_env.load_config(name, ov).robots.count
        peer = h.peer({"peer": "vmas", "n": n, "b": 1024})
        a, b = h.measure([ours, peer], [30, 30])
        ratio = _ratio(a, b)
        rows.append([f"{name} ({n})", a.show(), b.label or "VMAS navigation", b.show(), _r(ratio), "≥ 2×", _met(ratio, 2.0)])
        h.record("vec", name, robots=n, batch=1024, ours=a, peer=b, ratio=ratio, target="≥ 2× VMAS")
    print_table(["scenario (N)", "env-steps/s", "peer", "peer env-steps/s", "ratio", "target", "met"], rows, left=1)


def _schemes(h: Harness, scenario: str, ov: dict, batch: int | None, steps: int, extra: list):
    """Measure ``scenario`` in its default scheme (and in the other ``law.scheme`` where that
    option exists) interleaved with ``extra`` sides; returns (scheme, default, global, local, extra cells).

    The global scheme is not run above 200 robots: its O(N³) span takes seconds a step there,
    and the issue sets it no target."""
    default = _scheme_option()
    sides: list = [h.ours(scenario, ov, batch)]
    if default is not None:  # both schemes exist: measure the one the default is not
        other = "local" if default == "global" else "global"
        big = ov.get("robots.count", 0) > 200
        sides.append(
            Cell(text="not run (O(N³) above 200 robots; no target)")
            if other == "global" and big
            else h.ours(scenario, {**ov, "law.scheme": other}, batch)
        )
    cells = h.measure([*sides, *extra], [steps] * (len(sides) + len(extra)))
    a = cells[0]
    if default is None:
        return "global (the only one)", a, Cell(text="= default"), NO_SCHEME_OPTION, cells[1:]
    glob, loc = (a, cells[1]) if default == "global" else (cells[1], a)
    return default, a, glob, loc, cells[2:]


NO_SCHEME_OPTION = Cell(text="not available (no `law.scheme` option yet)")


def section_swarm(h: Harness) -> None:
    print('\n### `parallel_env("swarm")` at N = 20, 100, 1,000 vs navground (ORCA, 100 agents)\n')
    rows = []
    for n, peer_spec, steps in (
        (20, None, 2000),
        (100, {"peer": "navground", "scenario": "cross", "n": 100}, 500),
        (1000, {"peer": "navground", "scenario": "corridor", "n": 100}, 200),
    ):
        peer = h.peer(peer_spec) if peer_spec else Cell(text="–")
        scheme, a, glob, loc, (b,) = _schemes(h, "swarm", {"robots.count": n}, None, steps, [peer])
        ratio = _ratio(a, b)
        glob_rate = a.rate if glob.text == "= default" else glob.rate
        if n == 100:
            target = "default ≥ navground Cross (1×); global ≥ 300/s"
            met = f"{_met(ratio, 1.0)}; {_met(glob_rate, 300.0)}"
        elif n == 1000:
            target = "default ≥ 100/s"
            met = _met(a.rate, 100.0)
        else:
            target, met = "–", "–"
        rows.append([n, scheme, a.show(), glob.show(), loc.show(), b.label or "–", b.show(), _r(ratio), target, met])
        h.record("swarm", f"swarm {n}", robots=n, default_scheme=scheme, ours=a, global_scheme=glob,
                 local_scheme=loc, peer=b, ratio=ratio, target=target)
    print_table(
        ["N", "default scheme", "env-steps/s", "law.scheme: global", "law.scheme: local", "peer",
         "peer world-steps/s", "ratio (default / peer)", "target", "met"],
        rows,
        left=1,
    )


def section_swarm_vec(h: Harness) -> None:
    print('\n### `make_vec_env("swarm", 64, overrides={"robots.count": 100})`, robot-steps/s\n')
    scheme, *cells, _ = _schemes(h, "swarm", {"robots.count": 100}, 64, 20, [])
    a, glob, loc = (
        c if c.rate is None else Cell(rate=c.rate * 100, samples=[s * 100 for s in c.samples])
        for c in cells
    )
    rows = [["swarm (100), B = 64", scheme, a.show(), glob.show(), loc.show(), "≥ 200k", _met(a.rate, 2e5)]]
    h.record("swarm_vec", "swarm 100 B=64", robots=100, batch=64, default_scheme=scheme, ours=a,
             global_scheme=glob, local_scheme=loc, target="≥ 200k robot-steps/s")
    print_table(
        ["workload", "default scheme", "robot-steps/s", "law.scheme: global", "law.scheme: local", "target", "met"],
        rows,
        left=1,
    )


def section_jaxmarl(h: Harness) -> None:
    print("\n### Unconstrained batched `make_vec_env` vs JaxMARL MPE `simple_spread` (jit + vmap, CPU)\n")
    rows = []
    for name, ov, b, target in (
        ("corridor", None, 1024, True),
        ("swarm", {"robots.count": 10}, 1024, True),
        ("corridor", None, 1, False),
    ):
        ours = h.ours(name, ov, b)
        n = ours.robots if isinstance(ours, Ours) else formation_env.load_config(name, ov).robots.count
        cont = h.peer({"peer": "jaxmarl", "n": n, "b": b, "action": "continuous"})
        disc = h.peer({"peer": "jaxmarl", "n": n, "b": b, "action": "discrete"})
        steps = 30 if b > 1 else 2000
        a, c, d = h.measure([ours, cont, disc], [steps, 10 * steps, 10 * steps])
        best = max((x for x in (c, d) if x.rate is not None), key=lambda x: x.rate, default=Cell())
        ratio = _ratio(a, best)
        rows.append([
            f"{name} ({n}), B = {b}", a.show(), c.show(), d.show(), _r(ratio),
            "≥ 1× (the faster)" if target else "– (reference)", _met(ratio, 1.0) if target else "–",
        ])
        h.record("jaxmarl", f"{name} {n} B={b}", robots=n, batch=b, ours=a, continuous=c, discrete=d,
                 ratio=ratio, target="≥ JaxMARL" if target else None)
    print_table(
        ["workload", "env-steps/s", "JaxMARL continuous", "JaxMARL discrete", "ratio vs the faster", "target", "met"],
        rows,
        left=1,
    )


RUNNERS = {
    "single": section_single,
    "vec": section_vec,
    "swarm": section_swarm,
    "swarm_vec": section_swarm_vec,
    "jaxmarl": section_jaxmarl,
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="smoke run: one short repeat per cell")
    ap.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS), metavar="SECTION",
                    help=f"sections to run (of {', '.join(SECTIONS)})")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved repeats per cell (median)")
    ap.add_argument("--budget", type=float, default=3.0, help="seconds at most per repeat")
    ap.add_argument("--all-scenarios", action="store_true", help="every shipped scenario in single and vec")
    ap.add_argument("--no-peers", action="store_true", help="measure formation_env only")
    ap.add_argument("--json", type=Path, help="also write every cell (with its samples) here")
    args = ap.parse_args(argv)
    if args.repeats < 1 or args.budget <= 0:
        ap.error("--repeats must be ≥ 1 and --budget > 0")
    from formation_env import _jit

    t0 = time.perf_counter()
    load0 = machine_line()
    print("## formation_env vs its peers (issue 15)\n")
    print(f"- start: {load0}")
    print(f"- formation_env {formation_env.__version__}, kernels {'on' if _jit.enabled() else 'off (numpy reference)'}"
          + (f", numba threading layer {_jit.threading_layer()}" if _jit.enabled() else ""))
    h = Harness(args)
    try:
        if not args.no_peers:
            for name, c in h.peers.items():
                inf = c.info()
                text = f"{inf['version']} ({inf['detail']})" if inf["available"] else c.unavailable_text()
                print(f"- {name}: {text}")
        print(f"- {'quick smoke run: numbers meaningless' if args.quick else f'medians of {h.repeats} interleaved repeats, each ≤ {h.budget:g} s'}")
        for s in SECTIONS:
            if s in args.only:
                RUNNERS[s](h)
    finally:
        h.close()
    print(f"\n- end: load average {load_now():.2f} (1 min); {time.perf_counter() - t0:.0f} s in all")
    if args.json:
        args.json.write_text(json.dumps({"start": load0, "quick": args.quick, "rows": h.records}, indent=1))
    return 0


if __name__ == "__main__":
    main()
