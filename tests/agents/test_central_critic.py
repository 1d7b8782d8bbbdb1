"""The centralised critic (``ppo.central_critic``): the critic sees the team and the global
state, the actor only its robot's observation, so a trained model acts on plain observations."""

import numpy as np
import pytest
import torch
from formation_env.agents.critic import CentralCriticObs, central_dim
from formation_env.agents.evaluate import evaluate
from formation_env.agents.policies import SB3Policy
from formation_env.agents.train import load_recipe, make_model, train

from formation_env import load_config, make_vec_env
from formation_env.errors import ConfigError

PPO = {"n_steps": 16, "batch_size": 32, "use_sde": True, "squash_output": True, "central_critic": True}


def _setup(scenario="u_trap", envs=2, **cfg_over):
    recipe = load_recipe({"name": "t", "scenario": scenario, "num_envs": envs, "ppo": PPO})
    cfg = load_config(scenario, {**recipe.scenario_overrides(), **cfg_over})
    venv = CentralCriticObs(make_vec_env(cfg, envs, seed=0))
    return recipe, cfg, venv


def test_observation_holds_own_team_state_and_index():
    _, _, venv = _setup()
    inner = venv.venv
    n, d, s = inner.num_robots, inner.core.obs_dim, inner.core.state_dim
    obs = venv.reset()
    assert obs.shape == (inner.num_envs, central_dim(d, s, n))
    assert venv.observation_space.shape == (central_dim(d, s, n),)
    plain = inner.core.observe(inner._state).reshape(inner.batch, n, d)
    state = inner.core.global_state(inner._state)
    for b in range(inner.batch):
        for i in range(n):
            row = obs[b * n + i]
            np.testing.assert_array_equal(row[:d], plain[b, i])
            np.testing.assert_array_equal(row[d : d + n * d], plain[b].reshape(-1))
            np.testing.assert_array_equal(row[d + n * d : d + n * d + s], state[b])
            np.testing.assert_array_equal(row[-n:], np.eye(n)[i])


def test_terminal_observation_is_the_augmented_end_state():
    _, _, venv = _setup(**{"episode.max_cycles": 3})
    inner = venv.venv
    n, d = inner.num_robots, inner.core.obs_dim
    venv.reset()
    acts = np.zeros((inner.num_envs, inner.action_space.shape[0]), np.float32)
    for _ in range(2):
        venv.step(acts)
    end_state = inner.core.global_state(inner._state)  # before the step that ends the episodes
    obs, _, dones, infos = venv.step(acts)
    assert dones.all()
    for k, inf in enumerate(infos):
        t = inf["terminal_observation"]
        assert t.shape == obs[k].shape
        b = k // n
        # the end state is one step past end_state: time advanced by one step of max_cycles
        np.testing.assert_allclose(t[d + n * d + inner.core.state_dim - 1], 3 / 3)
        assert not np.array_equal(t[d + n * d :], obs[k][d + n * d :])  # not the reset state
        np.testing.assert_array_equal(inf["terminal_state"], t[d + n * d : d + n * d + inner.core.state_dim])
        assert end_state[b, -1] == pytest.approx(2 / 3)


def test_actor_reads_only_the_robot_observation_and_starts_as_the_law():
    recipe, _, venv = _setup()
    model = make_model(recipe, venv)
    obs = venv.reset()
    act, _ = model.predict(obs, deterministic=True)
    assert np.all(act == 0.0)  # the pure law
    model.learn(64)
    d = venv.local_dim
    other = obs.copy()
    other[:, d:] = np.random.default_rng(1).normal(0.0, 3.0, other[:, d:].shape)
    a1, _ = model.predict(obs, deterministic=True)
    a2, _ = model.predict(other, deterministic=True)
    assert np.any(a1 != 0.0)  # it learned something ...
    np.testing.assert_array_equal(a1, a2)  # ... and the critic's part does not move the actor
    with torch.no_grad():
        v1 = model.policy.predict_values(torch.as_tensor(obs))
        v2 = model.policy.predict_values(torch.as_tensor(other))
    assert not torch.equal(v1, v2)  # the critic reads it


def test_trained_central_model_evaluates_on_plain_observations(tmp_path):
    spec = {
        "name": "cc",
        "scenario": "u_trap",
        "num_envs": 2,
        "timesteps": 256,
        "overrides": {"episode.max_cycles": 40},
        "ppo": PPO,
        "eval": {"every": 128, "episodes": 2},
    }
    best = train(load_recipe(spec), tmp_path / "run")
    cfg = load_config(tmp_path / "run" / "config.yaml")
    policy = SB3Policy(best)
    res = evaluate(cfg, policy, episodes=2, seed=3)
    assert len(res) == 2
    # padding is exactly what the actor ignores: the same actions as with random critic inputs
    venv = make_vec_env(cfg, 1, seed=0)
    obs = venv.reset()
    policy.bind(venv.core)
    extra = policy.model.observation_space.shape[0] - obs.shape[1]
    pad = np.random.default_rng(0).normal(size=(obs.shape[0], extra)).astype(np.float32)
    full = np.concatenate([obs, pad], axis=1)
    np.testing.assert_array_equal(policy(obs), policy.model.predict(full, deterministic=True)[0])


def test_team_actor_reads_teammates_but_not_the_global_state(tmp_path):
    recipe = load_recipe(
        {"name": "t", "scenario": "u_trap", "num_envs": 2, "ppo": {**PPO, "actor_team": True}}
    )
    cfg = load_config("u_trap", recipe.scenario_overrides())
    venv = CentralCriticObs(make_vec_env(cfg, 2, seed=0))
    model = make_model(recipe, venv)
    obs = venv.reset()
    assert np.all(model.predict(obs, deterministic=True)[0] == 0.0)  # starts as the law
    model.learn(64)
    d, n, s = venv.local_dim, venv.n, venv.state_dim
    rng = np.random.default_rng(2)
    state_changed = obs.copy()
    state_changed[:, d + n * d : d + n * d + s] = rng.normal(size=(obs.shape[0], s))
    mate_changed = obs.copy()
    mate_changed[:, d : d + n * d] += rng.normal(size=(obs.shape[0], n * d)).astype(np.float32)
    a = model.predict(obs, deterministic=True)[0]
    np.testing.assert_array_equal(a, model.predict(state_changed, deterministic=True)[0])
    assert not np.array_equal(a, model.predict(mate_changed, deterministic=True)[0])
    # SB3Policy rebuilds the actor's input from a batch of whole teams' plain observations
    model.save(str(tmp_path / "m.zip"))
    policy = SB3Policy(tmp_path / "m.zip").bind(venv.venv.core)
    plain = obs.reshape(-1, n, obs.shape[1])[:, :, :d].reshape(-1, d)
    np.testing.assert_array_equal(policy(plain), a)
    with pytest.raises(ConfigError, match="whole teams"):
        policy(plain[:-1])


def test_actor_team_needs_the_central_critic():
    with pytest.raises(ConfigError, match="actor_team"):
        load_recipe({"name": "t", "scenario": "u_trap", "ppo": {"actor_team": True}})


@pytest.mark.parametrize("scenario", ["towing_chain", "moving_goal"])
def test_global_state_of_some_rows_is_those_rows_of_the_whole(scenario):
    venv = make_vec_env(scenario, 5, seed=1)
    venv.reset()
    acts = np.random.default_rng(0).uniform(-1, 1, (venv.num_envs, venv.action_space.shape[0]))
    for _ in range(7):
        venv.step(acts.astype(np.float32))
    core, st = venv.core, venv.core_state
    rows = np.array([4, 1])
    np.testing.assert_array_equal(core.global_state(st, rows), core.global_state(st)[rows])
