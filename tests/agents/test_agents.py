"""Baselines, evaluation statistics and a tiny PPO run end to end."""

import math

import numpy as np
import pytest
from formation_env.agents.evaluate import _mean_ci, _wilson, evaluate, summarize, summary_table
from formation_env.agents.policies import (
    HeuristicPolicy,
    PurePolicy,
    RandomPolicy,
    SB3Policy,
    make_policy,
)
from formation_env.agents.train import load_recipe, train

from formation_env.errors import ConfigError


def test_wilson_interval_known_values():
    # 8 of 10: Wilson 95% interval (0.490, 0.943)
    p, lo, hi = _wilson(8, 10)
    assert p == 0.8 and abs(lo - 0.4902) < 1e-3 and abs(hi - 0.9433) < 1e-3
    p, lo, hi = _wilson(0, 50)
    assert p == 0.0 and lo == 0.0 and 0.06 < hi < 0.08
    m, lo, hi = _mean_ci([1.0, 2.0, 3.0, float("nan")])
    assert m == 2.0 and math.isclose(hi - m, 1.96 / math.sqrt(3))


def test_evaluation_is_seeded_and_batch_independent():
    short = {"episode.max_cycles": 40}
    a = evaluate("corridor", "random", episodes=5, seed=7, batch=5, overrides=short)
    b = evaluate("corridor", "random", episodes=5, seed=7, batch=2, overrides=short)
    assert [r.seed for r in a] == list(range(7, 12))
    # random actions are drawn per wave, so compare the pure law, which has no action noise
    c = evaluate("corridor", "pure", episodes=4, seed=3, batch=4)
    d = evaluate("corridor", "pure", episodes=4, seed=3, batch=1)
    assert c == d
    assert len(b) == 5


def test_pure_law_episode_matches_a_pettingzoo_rollout():
    import formation_env

    (res,) = evaluate("towing_chain", "pure", episodes=1, seed=21)
    env = formation_env.parallel_env("towing_chain")
    env.reset(seed=21)
    steps = 0
    ret = 0.0
    while env.agents:
        _, rew, _, _, info = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        ret += float(np.mean(list(rew.values())))
        steps += 1
    assert res.steps == steps and res.success == info["robot_0"]["success"]
    assert math.isclose(res.episode_return, ret, rel_tol=1e-9, abs_tol=1e-9)


def test_baselines_and_table():
    rows = []
    for pol in ("pure", "random", "heuristic"):
        res = evaluate("u_trap", pol, episodes=4, seed=0)
        rows.append(summarize(res, "u_trap", pol))
    table = summary_table(rows)
    assert table.count("\n") == 4 and "| u_trap | heuristic | 4 |" in table
    assert rows[0].success_rate[0] == 0.0  # the pure law stalls in the U


def test_policy_specs():
    assert isinstance(make_policy("pure"), PurePolicy)
    assert isinstance(make_policy("random"), RandomPolicy)
    assert isinstance(make_policy("heuristic"), HeuristicPolicy)
    with pytest.raises(ConfigError, match="expected 'pure', 'random', 'heuristic' or a path"):
        make_policy("greedy")
    with pytest.raises(ConfigError, match="no model file"):
        SB3Policy("missing.zip")


def test_recipes_load_and_reject_bad_fields():
    r = load_recipe("u_trap_lambda")
    assert r.scenario == "u_trap" and r.mode == "lambda"
    with pytest.raises(ConfigError, match=r"recipe: ppo\.gamma"):
        load_recipe({"name": "x", "scenario": "u_trap", "ppo": {"gamma": 2.0}})
    with pytest.raises(ConfigError, match="unknown recipe"):
        load_recipe("nope")


def test_tiny_ppo_learns_saves_loads_and_evaluates(tmp_path):
    recipe = load_recipe(
        {
            "name": "tiny",
            "scenario": "u_trap",
            "mode": "lambda",
            "num_envs": 2,
            "timesteps": 256,
            "overrides": {"episode.max_cycles": 20},
            "ppo": {"n_steps": 32, "batch_size": 64, "n_epochs": 1},
            "eval": {"every": 128, "episodes": 2},
        }
    )
    best = train(recipe, tmp_path)
    for f in (
        "model.zip",
        "best_model.zip",
        "config.yaml",
        "recipe.yaml",
        "meta.json",
        "eval.csv",
        "progress.csv",
    ):
        assert (tmp_path / f).is_file(), f
    lines = (tmp_path / "eval.csv").read_text().strip().splitlines()
    assert lines[0] == "timesteps,success_rate,collision_rate,return" and len(lines) >= 3
    res = evaluate("u_trap", str(best), episodes=2, seed=0, overrides={"episode.max_cycles": 20})
    assert len(res) == 2 and all(r.steps == 20 for r in res)
    with pytest.raises(ConfigError, match="expects observations"):
        evaluate("corridor", str(best), episodes=1)
