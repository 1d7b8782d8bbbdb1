"""The shipped PPO models reproduce the committed results table on their first seeds.

The table was made with the compiled kernels (the default), which it reproduces to 1e-6.
The numpy reference (FORMATION_ENV_JIT=0) differs from them at the rounding level, and
closed-loop episodes of 500 steps amplify that: there the outcomes (success, episode
length) must still match exactly and the returns to 5% (measured worst case 2.8%: the
corridor shaping policy, which wanders for all 500 steps without reaching the goal).
"""

import csv
import math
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


@pytest.mark.parametrize("model", MODELS + ENSEMBLES, ids=[p.name for p in MODELS + ENSEMBLES])
def test_eval_reproduces_committed_rows(model):
    scenario, mode, label = _shipped(model)
    table = ROOT / "docs" / "results" / f"{scenario}__{label}.csv"
    rows = list(csv.DictReader(table.open()))
    seed = int(rows[0]["seed"])
    cfg = load_config(scenario, load_recipe(f"{scenario}_{mode}").scenario_overrides())
    res = evaluate(cfg, str(model), episodes=FIRST, seed=seed)
    for r, row in zip(res, rows[:FIRST]):
        assert r.seed == int(row["seed"])
        assert r.success == (row["success"] == "True")
        assert r.steps == int(row["steps"])
        # the rows were recorded with every kernel on (the default); the numpy reference (or the
        # numpy constrained law, FORMATION_ENV_CONSTRAINED_JIT=0) differs by rounding, which a
        # closed loop amplifies: same outcome and length, the return within 5%
        tol = 1e-6 if _jit.enabled() and _constrained.enabled() else 5e-2
        assert math.isclose(r.episode_return, float(row["episode_return"]), rel_tol=tol, abs_tol=tol)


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
