"""Smoke tests of the benchmark scripts: they run in ``--quick`` mode, without the peers.

The peers (MPE2, VMAS, navground, JaxMARL) are hidden behind modules that fail to import, so
the scripts take the path a machine without the ``bench`` extra takes: their cells print
"not installed (pip install …)". No timing is asserted; the numbers of a quick run mean nothing.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks"
PEER_MODULES = ("mpe2", "vmas", "navground", "jaxmarl", "supersuit")
SECTIONS = ("single", "vec", "swarm", "swarm_vec", "jaxmarl")


@pytest.fixture(scope="module")
def no_peers(tmp_path_factory) -> dict[str, str]:
    """An environment in which every peer fails to import, as where it is not installed."""
    hide = tmp_path_factory.mktemp("hidden_peers")
    for name in PEER_MODULES:
        (hide / name).mkdir()
        (hide / name / "__init__.py").write_text(
            f"raise ModuleNotFoundError(\"No module named '{name}' (hidden by the test)\", name='{name}')\n"
        )
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(hide), *filter(None, [env.get("PYTHONPATH")])])
    env["FORMATION_ENV_QUIET"] = "1"
    return env


def _run(args: list[str], env: dict[str, str], timeout: float = 300) -> str:
    proc = subprocess.run(
        [sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, f"{args} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout


def test_hidden_peers_do_not_import(no_peers):
    # the premise of the tests below: with the fixture's path, the peers really are missing
    code = "import sys\nfor m in sys.argv[1:]:\n    try:\n        __import__(m)\n    except ImportError:\n        continue\n    raise SystemExit(m)"
    subprocess.run([sys.executable, "-c", code, *PEER_MODULES], env=no_peers, check=True)


@pytest.mark.slow
def test_bench_peers_quick_without_peers(no_peers, tmp_path):
    from formation_env import _jit

    # with the kernels off (the numpy reference) a batch of 64 swarms of 100 robots takes
    # seconds a step and its reset ~10 s, the B = 1024 rows seconds too: there the run keeps to
    # the single-env sections, which still cover the peer-less cells, the refusal and the schemes
    sections = SECTIONS if _jit.enabled() else ("single", "swarm")
    out_json = tmp_path / "rows.json"
    out = _run(
        [str(BENCH / "bench_peers.py"), "--quick", "--json", str(out_json), "--only", *sections],
        no_peers,
    )
    headings = {
        "single": "parallel_env`, single env",
        "vec": "make_vec_env`, B = 1024",
        "swarm": 'parallel_env("swarm")',
        "swarm_vec": 'make_vec_env("swarm", 64',
        "jaxmarl": "JaxMARL MPE",
    }
    for s in sections:
        assert headings[s] in out, headings[s]
    for name in ("mpe2", "vmas", "navground", "jaxmarl"):
        assert f"- {name}: not installed (pip install" in out, name
    data = json.loads(out_json.read_text())
    rows = data["rows"]
    assert data["quick"] is True
    by_section: dict[str, list] = {}
    for r in rows:
        by_section.setdefault(r["section"], []).append(r)
    # every row of issue 15's table is there
    assert sorted(by_section) == sorted(sections)
    assert [r["workload"] for r in by_section["single"]] == [
        "corridor", "paper_circle", "towing_chain", "unicycle_line", "rigid_transport"
    ]
    assert [r["robots"] for r in by_section["single"]] == [4, 3, 4, 3, 4]
    assert [r["robots"] for r in by_section["swarm"]] == [20, 100, 1000]
    if _jit.enabled():
        assert [(r["workload"], r["robots"]) for r in by_section["vec"]] == [("towing_chain", 4), ("swarm", 10)]
        assert len(by_section["swarm_vec"]) == 1
        assert [r["workload"] for r in by_section["jaxmarl"]] == [
            "corridor 4 B=1024", "swarm 10 B=1024", "corridor 4 B=1"
        ]
    for r in rows:
        ours = r["ours"]
        # a measured rate, or the config's refusal (robots.count 1000 until the cap is lifted)
        assert (ours["rate"] or 0) > 0 or ours["text"].startswith("refused:"), r
        for key in ("peer", "continuous", "discrete"):
            if key in r and r["workload"] not in ("swarm 20",):
                assert r[key]["rate"] is None and r[key]["text"].startswith("not installed (pip install"), r
                assert r["ratio"] is None


def test_bench_env_quick_without_mpe2(no_peers):
    out = _run([str(BENCH / "bench_env.py"), "--quick"], no_peers)
    assert "not installed (pip install mpe2)" in out
    assert "formation_env corridor" in out


def test_bench_row_worlds_quick(no_peers):
    out = _run([str(BENCH / "bench_row_worlds.py"), "--quick"], no_peers)
    assert "| B " in out and "row World calls" in out and "of which layout" in out
    assert "| reset share " in out


def test_bench_law_multipliers_quick(no_peers):
    out = _run([str(BENCH / "bench_law.py"), "--quick", "--only", "multipliers"], no_peers)
    assert "| computed in the stage " in out
    for scen in ("paper_circle", "unicycle_line", "towing_chain", "rigid_transport"):
        assert f"| {scen} " in out, scen


def test_profile_step_quick_has_every_phase(no_peers):
    out = _run([str(BENCH / "profile_step.py"), "--quick", "--scenario", "towing_chain", "--kernels"], no_peers)
    # a hook that no longer finds its function would silently drop a phase: update profile_step.py
    assert "hooks not found" not in out, out
    from formation_env.law import _constrained

    if _constrained.enabled():  # the compiled constrained law: its two kernels are the phases
        # (at one env the new state's diagnosis is the fused launch of envs._fused)
        law_phases = ("› constrained stage kernel (steps 4–8)", "› fused kernel: geometry, fields, span (steps 1–3)")
    else:
        law_phases = ("› position projection", "› velocity projection", "› saturation", "› tangent basis",
                      "› span / eigensolve", "› fields")
    for phase in ("**law step**", *law_phases, "**collision resolve**", "**diagnosis for observation**",
                  "**observation**", "API wrapper", "compiled kernels"):
        assert phase in out, phase
    # the compiled env step fuses team errors, rewards and the observation into one kernel
    assert "**rewards**" in out or "**team errors, rewards, curvature, observation (one kernel)**" in out


def test_cli_bench_dispatches_to_the_new_scripts(no_peers):
    code = "import sys\nfrom formation_env.cli import main\nsys.exit(main(sys.argv[1:]))"
    out = _run(["-c", code, "bench", "profile", "--quick", "--scenario", "corridor"], no_peers)
    assert "### corridor (4 robots), B = 1" in out
    assert "hooks not found" not in out


def test_phase_timer_counts_nested_time_once():
    sys.path.insert(0, str(BENCH))
    try:
        import profile_step
    finally:
        sys.path.remove(str(BENCH))

    class Clock:  # a fake clock: the test says how long each call takes
        t = 0.0

        def __call__(self) -> float:
            return self.t

    clock = Clock()
    timer = profile_step.PhaseTimer(clock)

    def busy(sec: float) -> None:
        clock.t += sec

    inner = timer.wrap(lambda: busy(0.25), "inner")
    geo = timer.wrap(lambda: busy(0.5), "position projection")
    outer = timer.wrap(lambda: (busy(1.0), inner(), geo(), inner(), busy(2.0)), "law step")
    resolve = timer.wrap(lambda: (busy(0.125), geo()), "collision resolve")
    outer()
    resolve()
    inner()  # called outside any top-level phase: its own group
    assert dict(timer.calls) == {
        ("law step", "inner"): 2,
        ("law step", "position projection"): 1,
        ("law step", "law step"): 1,
        ("collision resolve", "collision re-projection"): 1,
        ("collision resolve", "collision resolve"): 1,
        ("inner", "inner"): 1,
    }
    assert timer.excl[("law step", "law step")] == 3.0  # its own time, the inner calls left out
    assert timer.excl[("law step", "inner")] == 0.5
    assert timer.excl[("law step", "position projection")] == 0.5
    assert timer.excl[("collision resolve", "collision resolve")] == 0.125
    assert timer.excl[("collision resolve", "collision re-projection")] == 0.5
    assert sum(timer.excl.values()) == clock.t  # every second counted once
    assert timer.stack == []


def test_swarm_table_once_law_scheme_exists(monkeypatch, capsys):
    # the local scheme is not there yet: check, with stand-in measurements, that the table
    # measures both schemes, puts each in its column and judges the targets once it is
    import argparse

    sys.path.insert(0, str(BENCH))
    try:
        import bench_peers as bp
    finally:
        sys.path.remove(str(BENCH))
    monkeypatch.setattr(bp, "_scheme_option", lambda: "local")
    rates = {"local": {20: 5000.0, 100: 1500.0, 1000: 150.0}, "global": {20: 3000.0, 100: 400.0}}
    built = []

    class FakeOurs(bp.Ours):
        def prepare(self, warmup, budget):
            self.robots = self.overrides["robots.count"]
            built.append((self.robots, self.overrides.get("law.scheme")))

        def once(self, steps, budget):
            return rates[self.overrides.get("law.scheme", "local")][self.robots]

    class FakeHarness(bp.Harness):
        def ours(self, scenario, overrides=None, batch=None):
            w = FakeOurs(scenario, overrides, batch)
            w.prepare(0, 0.0)
            return w

        def peer(self, spec):
            return bp.Cell(rate=1000.0, label=f"navground {spec['scenario']}")

    h = FakeHarness(argparse.Namespace(quick=True, repeats=1, budget=0.1, no_peers=False, all_scenarios=False))
    try:
        bp.section_swarm(h)
    finally:
        h.close()
    # the global scheme is not built at 1,000 robots
    assert built == [(20, None), (20, "global"), (100, None), (100, "global"), (1000, None)]
    recs = {r["workload"]: r for r in h.records}
    r100 = recs["swarm 100"]
    assert r100["default_scheme"] == "local"
    assert (r100["local_scheme"]["rate"], r100["global_scheme"]["rate"]) == (1500.0, 400.0)
    assert r100["ratio"] == 1.5
    assert recs["swarm 1000"]["global_scheme"]["text"].startswith("not run")
    lines = capsys.readouterr().out.splitlines()
    row100 = next(line for line in lines if line.startswith("| 100 "))
    assert row100.rstrip().endswith("**yes**; **yes** |")  # ≥ navground and global ≥ 300/s
    row1000 = next(line for line in lines if line.startswith("| 1000 "))
    assert row1000.rstrip().endswith("**yes** |")  # 150 ≥ 100/s


def test_bench_eig_quick_with_the_swarm_section(no_peers):
    out = _run([str(BENCH / "bench_eig.py"), "--quick", "--swarm"], no_peers)
    assert "crossover" in out
    assert "modes below the floor + one solve (default)" in out and "dstevd, every mode" in out
