"""Re-run every shipped model's first results episodes on this machine and record them.

    python scripts/record_reruns.py [--episodes 6]

A learned policy acts through torch's float32 kernels, which torch and MKL choose by the CPU's
instruction set (AVX-512, AVX2, …): on another kind of CPU the same model gives actions that
differ in the last bits, and a closed loop of hundreds of steps turns that into other returns
and, now and then, another episode length. (The law alone is compiled without fast-math and
reproduces bit for bit across these machines.) ``tests/agents/test_shipped_models.py`` therefore
accepts an exact reproduction of the committed results table *or* of a re-run recorded here
for another machine class; elsewhere it checks outcomes and returns within tolerances.

Writes ``docs/results/reruns.json``: ``{machine: {"<scenario>__<label>": [[seed, success,
steps, episode_return], ...]}}``, the machine named by its CPU model and torch's CPU capability.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from formation_env.agents.evaluate import evaluate  # noqa: E402
from formation_env.agents.train import load_recipe  # noqa: E402

from formation_env import load_config  # noqa: E402

OUT = ROOT / "docs" / "results" / "reruns.json"


def machine() -> str:
    """``<CPU model> / torch <capability>`` (the key of this machine's re-runs)."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu} / torch {torch.backends.cpu.get_cpu_capability()}"


def shipped() -> list[tuple[Path, str, str, str]]:
    """(path, scenario, mode, results label) of every shipped model and ensemble."""
    out = []
    for path in sorted((ROOT / "models").glob("*.zip")) + sorted((ROOT / "models").glob("*.ensemble.yaml")):
        if path.name.endswith(".ensemble.yaml"):
            scenario, mode = path.name[: -len(".ensemble.yaml")].rsplit("_", 1)
            out.append((path, scenario, mode, f"PPO_{mode}_ensemble"))
        else:
            scenario, mode = path.stem.rsplit("_", 1)
            out.append((path, scenario, mode, f"PPO_{mode}"))
    return out


def rerun(path: Path, scenario: str, mode: str, label: str, episodes: int) -> list[list]:
    """The first ``episodes`` rows of ``docs/results/<scenario>__<label>.csv``, re-run here."""
    import csv

    rows = list(csv.DictReader((ROOT / "docs" / "results" / f"{scenario}__{label}.csv").open()))
    cfg = load_config(scenario, load_recipe(f"{scenario}_{mode}").scenario_overrides())
    res = evaluate(cfg, str(path), episodes=episodes, seed=int(rows[0]["seed"]))
    return [[r.seed, bool(r.success), int(r.steps), float(r.episode_return)] for r in res]


def _dump(data: dict) -> str:
    """The JSON with one line per episode row."""
    lines = ["{"]
    for i, (key, models) in enumerate(sorted(data.items())):
        lines.append(f" {json.dumps(key)}: {{")
        for j, (name, rows) in enumerate(sorted(models.items())):
            body = ",\n".join(f"   {json.dumps(r)}" for r in rows)
            lines.append(f"  {json.dumps(name)}: [\n{body}\n  ]" + ("," if j < len(models) - 1 else ""))
        lines.append(" }" + ("," if i < len(data) - 1 else ""))
    lines.append("}")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=6)
    args = ap.parse_args()
    data = json.loads(OUT.read_text()) if OUT.is_file() else {}
    key = machine()
    data[key] = {
        f"{scenario}__{label}": rerun(path, scenario, mode, label, args.episodes)
        for path, scenario, mode, label in shipped()
    }
    OUT.write_text(_dump(data))
    print(f"{OUT.relative_to(ROOT)}: {len(data[key])} models re-run on {key}")


if __name__ == "__main__":
    main()
