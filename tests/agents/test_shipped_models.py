"""The shipped PPO models reproduce the committed results table on their first seeds.

A learned policy acts through torch's float32 kernels, which torch and MKL pick by the CPU's
instruction set: on another kind of CPU (measured: an AMD EPYC with AVX2 against the machine the
table was made on, whose CPU the table does not record) its actions differ in the last bits and a closed loop of hundreds of steps turns
that into returns a few tenths of a percent apart and, now and then, another episode length.
(The pure law is compiled without fast-math and reproduces the table bit for bit everywhere:
tested below.) So a model's first episodes must reproduce, to 1e-6, either the table or a
re-run recorded on another machine class (``docs/results/reruns.json``, made by
``scripts/record_reruns.py``). On a machine class with no record — or with the numpy reference
(FORMATION_ENV_JIT=0), which differs from the kernels by rounding too — the outcomes must agree
on all but one episode and the mean return within 5%.
"""

import csv
import json
import math
import statistics
from pathlib import Path

import pytest
from formation_env.agents.evaluate import evaluate
from formation_env.agents.train import load_recipe

from formation_env import _jit, load_config
from formation_env.law import _constrained

ROOT = Path(__file__).resolve().parents[2]
MODELS = sorted((ROOT / "models").glob("*.zip"))
#: shipped ensembles ``models/<scenario>_<mode>.ensemble.yaml`` (results label ``PPO <mode> ensemble``)
ENSEMBLES = sorted((ROOT / "models").glob("*.ensemble.yaml"))
FIRST = 6  # episodes re-run per model (the committed CSVs hold all of them)
#: {machine class: {"<scenario>__<label>": [[seed, success, steps, return], ...]}}
RERUNS = json.loads((ROOT / "docs" / "results" / "reruns.json").read_text())


def _shipped(path: Path) -> tuple[str, str, str]:
    """(scenario, mode, results label) of a shipped model or ensemble."""
    if path.name.endswith(".ensemble.yaml"):
        scenario, mode = path.name[: -len(".ensemble.yaml")].rsplit("_", 1)
        return scenario, mode, f"PPO_{mode}_ensemble"
    scenario, mode = path.stem.rsplit("_", 1)
    return scenario, mode, f"PPO_{mode}"


def test_models_are_shipped():
    names = {p.stem for p in MODELS}
    assert {"u_trap_lambda"} <= names, "the u_trap λ model is part of the results"


def test_procedural_ensemble_is_shipped():
    assert ROOT / "models" / "procedural_traps_lambda.ensemble.yaml" in ENSEMBLES


def _rows(table: Path) -> list[tuple[int, bool, int, float]]:
    return [
        (int(r["seed"]), r["success"] == "True", int(r["steps"]), float(r["episode_return"]))
        for r in list(csv.DictReader(table.open()))[:FIRST]
    ]


def _same(got, want) -> bool:
    """Every episode with the same seed, outcome and length, and the return to 1e-6."""
    return len(got) == len(want) and all(
        g[:3] == tuple(w[:3]) and math.isclose(g[3], w[3], rel_tol=1e-6, abs_tol=1e-6)
        for g, w in zip(got, want)
    )


@pytest.mark.parametrize("model", MODELS + ENSEMBLES, ids=[p.name for p in MODELS + ENSEMBLES])
def test_eval_reproduces_committed_rows(model):
    scenario, mode, label = _shipped(model)
    table = ROOT / "docs" / "results" / f"{scenario}__{label}.csv"
    want = _rows(table)
    cfg = load_config(scenario, load_recipe(f"{scenario}_{mode}").scenario_overrides())
    res = evaluate(cfg, str(model), episodes=FIRST, seed=want[0][0])
    got = [(r.seed, bool(r.success), int(r.steps), float(r.episode_return)) for r in res]
    assert [g[0] for g in got] == [w[0] for w in want]
    records = {"the results table": want} | {
        machine: rows[f"{scenario}__{label}"] for machine, rows in RERUNS.items() if f"{scenario}__{label}" in rows
    }
    exact = [name for name, rows in records.items() if _same(got, rows)]
    if _jit.enabled() and _constrained.enabled() and exact:
        return
    # another machine class (or the numpy reference): the same behaviour, not the same bits
    agree = sum(g[1] == w[1] for g, w in zip(got, want))
    assert agree >= FIRST - 1, f"{model.name}: outcomes {[g[1] for g in got]}, table {[w[1] for w in want]}"
    mean_got, mean_want = statistics.fmean(g[3] for g in got), statistics.fmean(w[3] for w in want)
    assert math.isclose(mean_got, mean_want, rel_tol=5e-2, abs_tol=5e-2), (
        f"{model.name}: mean return {mean_got:.4g} against the table's {mean_want:.4g}"
    )


def test_reruns_cover_every_shipped_model():
    """Each recorded machine class re-ran every shipped model, on the table's first seeds."""
    assert RERUNS, "docs/results/reruns.json records no machine"
    for machine, rows in RERUNS.items():
        for model in MODELS + ENSEMBLES:
            scenario, _, label = _shipped(model)
            key = f"{scenario}__{label}"
            assert key in rows, f"{machine}: no re-run of {model.name}"
            assert [r[0] for r in rows[key]] == [w[0] for w in _rows(ROOT / "docs" / "results" / f"{key}.csv")]


@pytest.mark.parametrize("scenario", ["corridor", "u_trap", "procedural_traps"])
def test_the_pure_law_reproduces_the_table_bit_for_bit(scenario):
    """No torch in the loop: the law's kernels give the committed rows exactly on every machine."""
    want = _rows(ROOT / "docs" / "results" / f"{scenario}__pure.csv")
    cfg = load_config(scenario, load_recipe(f"{scenario}_lambda").scenario_overrides())
    res = evaluate(cfg, "pure", episodes=FIRST, seed=want[0][0])
    got = [(r.seed, bool(r.success), int(r.steps), float(r.episode_return)) for r in res]
    if _jit.enabled() and _constrained.enabled():
        assert got == want
    else:
        assert [g[:3] for g in got] == [w[:3] for w in want]


def _rates(path: Path) -> tuple[float, float]:
    rows = list(csv.DictReader(path.open()))
    return (
        sum(r["success"] == "True" for r in rows) / len(rows),
        sum(r["collided"] == "True" for r in rows) / len(rows),
    )


@pytest.mark.parametrize("model", MODELS + ENSEMBLES, ids=[p.name for p in MODELS + ENSEMBLES])
def test_shipped_models_do_no_worse_than_the_pure_law(model):
    """On the committed 100 held-out episodes: success at least the pure law's, collisions at most
    the pure law's + 0.05 (issue 14's bar for every shipped model)."""
    scenario, _, label = _shipped(model)
    results = ROOT / "docs" / "results"
    ok, hit = _rates(results / f"{scenario}__{label}.csv")
    ok_law, hit_law = _rates(results / f"{scenario}__pure.csv")
    assert ok >= ok_law, f"{model.name}: success {ok:.2f} below the pure law's {ok_law:.2f}"
    assert hit <= hit_law + 0.05, f"{model.name}: collisions {hit:.2f} above the pure law's {hit_law:.2f} + 0.05"
