"""Observation history (``ppo.frame_stack`` / ``ppo.frame_stride``): the policy input is the last
k observations s steps apart, oldest first, the first observation standing in for the missing
past; training envs and the evaluation's SB3Policy build the same input."""

import numpy as np
import pytest
from formation_env.agents.evaluate import evaluate
from formation_env.agents.history import History, ObservationHistory
from formation_env.agents.policies import SB3Policy
from formation_env.agents.train import load_recipe, train

from formation_env import load_config, make_vec_env
from formation_env.errors import ConfigError


def _expected(seq, t, frames, stride):
    """What the stack at step t holds for the sequence ``seq`` (seq[0] the episode's first)."""
    return np.concatenate([seq[max(t - (frames - 1 - j) * stride, 0)] for j in range(frames)], axis=-1)


@pytest.mark.parametrize(("frames", "stride"), [(1, 1), (3, 1), (3, 2), (4, 5)])
def test_history_stacks_oldest_first_and_repeats_the_first_observation(frames, stride):
    rng = np.random.default_rng(0)
    seq = rng.normal(size=(30, 4, 3))  # 30 steps of 4 rows
    h = History(frames, stride)
    for t in range(len(seq)):
        h.push(seq[t])  # the first push starts the history
        np.testing.assert_array_equal(h.stacked(), _expected(seq, t, frames, stride))
    h.clear()
    h.push(seq[5])
    np.testing.assert_array_equal(h.stacked(), np.tile(seq[5], frames))


def test_history_restarts_the_rows_it_is_told_to():
    h = History(3, 1)
    a, b = np.zeros((2, 2)), np.ones((2, 2))
    h.start(a)
    h.push(b)
    h.start(2 * b, rows=np.array([1]))
    got = h.stacked()
    np.testing.assert_array_equal(got[0], [0, 0, 0, 0, 1, 1])  # row 0 keeps its past
    np.testing.assert_array_equal(got[1], [2, 2, 2, 2, 2, 2])  # row 1 starts again


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_bad_history_names_the_field(bad):
    with pytest.raises(ConfigError, match="frame_stack"):
        History(bad, 1)
    with pytest.raises(ConfigError, match="frame_stride"):
        History(2, bad)


def test_recipe_validates_the_history_fields():
    with pytest.raises(ConfigError, match="frame_stack"):
        load_recipe({"name": "t", "scenario": "u_trap", "ppo": {"frame_stack": 0}})
    with pytest.raises(ConfigError, match="frame_stack"):
        load_recipe(
            {"name": "t", "scenario": "u_trap", "ppo": {"frame_stack": 2, "central_critic": True}}
        )


def test_wrapped_vec_env_stacks_its_observations_and_restarts_finished_rows():
    frames, stride = 3, 2
    inner = make_vec_env(load_config("u_trap", {"episode.max_cycles": 7}), 2, seed=0)
    venv = ObservationHistory(inner, frames, stride)
    d = inner.observation_space.shape[0]
    assert venv.observation_space.shape == (frames * d,)
    obs = venv.reset()
    seq = [obs[:, -d:]]
    np.testing.assert_array_equal(obs, np.tile(seq[0], frames))  # the first observation repeated
    rng = np.random.default_rng(1)
    for t in range(1, 8):
        act = rng.uniform(-1, 1, (inner.num_envs, inner.action_space.shape[0])).astype(np.float32)
        obs, _, dones, infos = venv.step(act)
        if not dones.any():
            seq.append(obs[:, -d:])
            np.testing.assert_array_equal(obs, _expected(seq, t, frames, stride))
    assert dones.all()  # max_cycles 7: every episode ended at the 7th step, none before
    for k, inf in enumerate(infos):
        term = inf["terminal_observation"]
        past = _expected([*seq, seq[-1]], len(seq), frames, stride)[k, :-d]  # steps 3 and 5
        np.testing.assert_array_equal(term[:-d], past)
        assert not np.array_equal(term[-d:], obs[k, -d:])  # the end, not the next episode's start
    # the new episodes' stacks are their first observation repeated
    np.testing.assert_array_equal(obs, np.tile(obs[:, -d:], frames))


def test_model_trained_on_histories_acts_on_plain_observations_with_the_same_input(tmp_path):
    spec = {
        "name": "fs",
        "scenario": "u_trap",
        "num_envs": 2,
        "timesteps": 256,
        "overrides": {"episode.max_cycles": 40},
        "ppo": {"n_steps": 16, "batch_size": 32, "use_sde": True, "squash_output": True,
                "frame_stack": 3, "frame_stride": 2},
        "eval": {"every": 128, "episodes": 2},
    }  # fmt: skip
    best = train(load_recipe(spec), tmp_path / "run")
    cfg = load_config(tmp_path / "run" / "config.yaml")
    policy = SB3Policy(best)
    assert len(evaluate(cfg, policy, episodes=2, seed=3)) == 2
    venv = make_vec_env(cfg, 1, seed=0)
    policy.bind(venv.core)
    d = venv.observation_space.shape[0]
    assert policy.model.observation_space.shape == (3 * d,)
    obs = venv.reset()
    seq, got, want = [], [], []
    act = np.zeros((venv.num_envs, venv.action_space.shape[0]), np.float32)
    for t in range(6):
        seq.append(obs)
        got.append(policy(obs))
        want.append(policy.model.predict(_expected(seq, t, 3, 2), deterministic=True)[0])
        obs = venv.step(act)[0]
    np.testing.assert_array_equal(np.array(got), np.array(want))
    # reset forgets: the next call sees its observation repeated, as at an episode's start
    policy.reset()
    np.testing.assert_array_equal(policy(obs), policy.model.predict(np.tile(obs, 3), deterministic=True)[0])
