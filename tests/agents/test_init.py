"""Start from the law, keep the law: the initial policy is the zero action, and training keeps
the checkpoint with the best held-out success (collisions break ties, within a budget)."""

import numpy as np
import pytest
from formation_env.agents.evaluate import evaluate
from formation_env.agents.policies import SB3Policy
from formation_env.agents.train import load_recipe, make_model, select_checkpoint

from formation_env import load_config, make_vec_env


@pytest.mark.parametrize("mode", ["lambda", "shaping", "velocity"])
@pytest.mark.parametrize("sde", [True, False])
def test_initial_deterministic_action_is_exactly_zero(mode, sde):
    ppo = {"n_steps": 16, "batch_size": 32, "log_std_init": -2.0, "use_sde": sde, "squash_output": sde}
    recipe = load_recipe({"name": "t", "scenario": "u_trap", "mode": mode, "num_envs": 2, "ppo": ppo})
    venv = make_vec_env(load_config("u_trap", recipe.scenario_overrides()), 2, seed=0)
    model = make_model(recipe, venv)
    obs = np.random.default_rng(0).normal(0.0, 3.0, (256, venv.observation_space.shape[0]))
    act, _ = model.predict(obs.astype(np.float32), deterministic=True)
    assert act.shape == (256, venv.action_space.shape[0])
    assert np.all(act == 0.0)
    # ... while the stochastic policy explores around it
    noisy, _ = model.predict(obs.astype(np.float32), deterministic=False)
    assert np.any(noisy != 0.0)


def test_initial_model_reproduces_the_pure_law_episodes(tmp_path):
    recipe = load_recipe({"name": "t", "scenario": "u_trap", "num_envs": 2, "ppo": {"n_steps": 16, "batch_size": 32}})
    cfg = load_config("u_trap", {**recipe.scenario_overrides(), "episode.max_cycles": 60})
    model = make_model(recipe, make_vec_env(cfg, 2, seed=0))
    model.save(str(tmp_path / "m.zip"))
    a = evaluate(cfg, SB3Policy(tmp_path / "m.zip"), episodes=3, seed=5)
    b = evaluate(cfg, "pure", episodes=3, seed=5)
    assert a == b


def test_checkpoint_rule_on_a_synthetic_history():
    # (timesteps, success, collision); the first row is the initial policy (the pure law)
    h = [(0, 0.50, 0.00), (1, 0.90, 0.20), (2, 0.80, 0.03), (3, 0.80, 0.05), (4, 0.80, 0.03)]
    # 1 collides 0.20 > 0.00 + 0.05; 2, 3, 4 tie on success; 2 and 4 tie on collisions: later wins
    assert select_checkpoint(h, 0.05) == 4
    assert select_checkpoint(h, None) == 1  # no budget: success first
    assert select_checkpoint(h[:2], 0.05) == 0  # nothing eligible beats the law
    assert select_checkpoint([(0, 1.0, 0.0), (1, 1.0, 0.0)], 0.05) == 1
    # collisions break a tie in success even without a budget
    assert select_checkpoint([(0, 0.2, 0.1), (1, 0.9, 0.4), (2, 0.9, 0.3), (3, 0.5, 0.0)], None) == 2
    with pytest.raises(ValueError):
        select_checkpoint([])


def test_linear_learning_rate_falls_to_zero_over_the_run():
    ppo = {"n_steps": 16, "batch_size": 32, "learning_rate": 1.0e-3, "lr_schedule": "linear"}
    recipe = load_recipe({"name": "t", "scenario": "u_trap", "num_envs": 2, "ppo": ppo})
    model = make_model(recipe, make_vec_env(load_config("u_trap", recipe.scenario_overrides()), 2, seed=0))
    assert model.lr_schedule(1.0) == pytest.approx(1.0e-3)
    assert model.lr_schedule(0.25) == pytest.approx(2.5e-4)
    model.learn(96)  # one rollout of 16 steps × 6 robot sub-envs: the last update at progress 0
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(Exception, match="lr_schedule"):
        load_recipe({"name": "t", "scenario": "u_trap", "ppo": {"lr_schedule": "cosine"}})
