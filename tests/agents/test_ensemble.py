"""EnsemblePolicy: each team acts with the member whose critic expects the most of the team's
observations (team mean of the value), per step or chosen at the episode's start."""

import os

import numpy as np
import pytest
from formation_env.agents.evaluate import evaluate
from formation_env.agents.policies import EnsemblePolicy, SB3Policy, make_policy
from formation_env.agents.train import load_recipe, train

from formation_env import load_config, make_vec_env
from formation_env.errors import ConfigError


@pytest.fixture(scope="module")
def members(tmp_path_factory):
    """Two tiny models of u_trap (λ mode), the second with an observation history."""
    out = []
    for k, extra in enumerate([{}, {"frame_stack": 2, "frame_stride": 3}]):
        spec = {
            "name": f"m{k}",
            "scenario": "u_trap",
            "num_envs": 2,
            "timesteps": 128,
            "seed": k,
            "overrides": {"episode.max_cycles": 30},
            "ppo": {"n_steps": 16, "batch_size": 32, "use_sde": True, "squash_output": True, **extra},
            "eval": {"every": 10_000, "episodes": 1},
        }
        run = tmp_path_factory.mktemp(f"m{k}")
        train(load_recipe(spec), run / "run")
        out.append(str(run / "run" / "model.zip"))  # the last model: it has learned something
    return out


def _bound(paths, commit="step"):
    cfg = load_config(SB3Policy(paths[0]).config_path)
    venv = make_vec_env(cfg, 3, seed=0)
    ens = EnsemblePolicy(paths, commit=commit).bind(venv.core)
    return ens, venv


def test_each_team_acts_with_the_member_its_critics_value_most(members, monkeypatch):
    ens, venv = _bound(members)
    n = venv.num_robots
    obs = venv.reset()
    # reference members with their own histories, fed the same observations
    refs = [SB3Policy(p).bind(venv.core) for p in members]
    want = [r(obs) for r in refs]
    assert not np.array_equal(want[0], want[1])  # the members disagree
    # team values: member 0 best for team 0, member 1 for teams 1 and 2
    fake = [np.repeat([3.0, 0.0, -1.0], n), np.repeat([1.0, 2.0, 0.0], n)]
    for m, v in zip(ens.members, fake):
        monkeypatch.setattr(m, "values", lambda inp, v=v: v)
    got = ens(obs)
    pick = np.repeat([0, 1, 1], n)
    np.testing.assert_array_equal(got, np.stack(want)[pick, np.arange(len(obs))])


def test_the_real_critics_choose(members):
    ens, venv = _bound(members)
    obs = venv.reset()
    inputs = [m.model_input(obs) for m in ens.members]
    v = np.stack([m.values(x) for m, x in zip(ens.members, inputs)])
    assert v.shape == (2, obs.shape[0]) and np.all(np.isfinite(v))
    ens.reset()
    got = ens(obs)
    team = np.argmax(v.reshape(2, -1, venv.num_robots).mean(axis=2), axis=0)
    acts = np.stack([m.act(x) for m, x in zip(ens.members, inputs)])
    np.testing.assert_array_equal(got, acts[np.repeat(team, venv.num_robots), np.arange(len(obs))])


def test_episode_commit_keeps_the_first_choice_until_reset(members, monkeypatch):
    ens, venv = _bound(members, commit="episode")
    n = venv.num_robots
    obs = venv.reset()
    values = {"v": [np.full(3 * n, 1.0), np.full(3 * n, 0.0)]}
    for k, m in enumerate(ens.members):
        monkeypatch.setattr(m, "values", lambda inp, k=k: values["v"][k])
    ens(obs)
    np.testing.assert_array_equal(ens._choice, [0, 0, 0])
    values["v"] = [np.full(3 * n, 0.0), np.full(3 * n, 1.0)]  # member 1 now looks better ...
    obs = venv.step(np.zeros((len(obs), venv.action_space.shape[0]), np.float32))[0]
    ens(obs)
    np.testing.assert_array_equal(ens._choice, [0, 0, 0])  # ... but the episode's choice holds
    ens.reset()
    ens(obs)
    np.testing.assert_array_equal(ens._choice, [1, 1, 1])


def test_ensemble_evaluates_and_parses(members):
    cfg = load_config(SB3Policy(members[0]).config_path)
    pol = make_policy("ensemble:episode:" + ",".join(members))
    assert isinstance(pol, EnsemblePolicy) and pol.commit == "episode"
    assert len(evaluate(cfg, pol, episodes=2, seed=5)) == 2


def test_bad_ensembles_are_refused(members):
    with pytest.raises(ConfigError, match="at least two"):
        EnsemblePolicy(members[:1])
    with pytest.raises(ConfigError, match="commit"):
        EnsemblePolicy(members, commit="sometimes")
    ens, venv = _bound(members)
    obs = venv.reset()
    with pytest.raises(ConfigError, match="whole teams"):
        ens(obs[:-1])


def test_ensemble_manifest(members, tmp_path):
    from formation_env.agents.policies import saved_config

    man = tmp_path / "team.ensemble.yaml"
    rel = [os.path.relpath(m, tmp_path) for m in members]  # relative to the manifest
    man.write_text("members:\n" + "".join(f"  - {r}\n" for r in rel) + "commit: episode\n")
    pol = make_policy(str(man))
    assert isinstance(pol, EnsemblePolicy) and pol.commit == "episode" and pol.name == "team"
    assert saved_config(man).resolve() == saved_config(members[0]).resolve()
    bad = tmp_path / "bad.ensemble.yaml"
    bad.write_text("members: a.zip\n")
    with pytest.raises(ConfigError, match=r"bad\.ensemble\.yaml: members"):
        make_policy(str(bad))
    bad.write_text("members: [a.zip]\nvote: yes\n")
    with pytest.raises(ConfigError, match="unknown field"):
        make_policy(str(bad))
