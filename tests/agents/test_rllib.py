"""RLlib on Ray: a tiny training run through the CLI, its checkpoint through ``formation-env eval``.

Needs the ``rllib`` extra; skipped with the reason where ray is not installed (``.ci/run`` runs
these in a second venv that has it). The error a user without ray gets is tested either way.
"""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest
import yaml

import formation_env
from formation_env.cli import main
from formation_env.envs.core import FormationCore
from formation_env.errors import ConfigError

HAVE_RLLIB = importlib.util.find_spec("ray") is not None and (
    importlib.util.find_spec("ray.rllib") is not None
)
needs_rllib = pytest.mark.skipif(
    not HAVE_RLLIB,
    reason="ray[rllib] is not installed (pip install 'formation_env[rllib]'); "
    ".ci/run's optional-dependency venv runs this test",
)

TINY = {
    "num_envs": 2,
    "timesteps": 1,  # stop after the first iteration
    "ppo": {"n_steps": 40, "batch_size": 80, "n_epochs": 1, "net_arch": [16, 16]},
    "eval": {"episodes": 2, "seed": 500},
}


@pytest.mark.skipif(HAVE_RLLIB, reason="checks the message a user without ray gets")
def test_without_ray_the_error_names_the_extra(tmp_path, capsys):
    code = main(["train", "--backend", "rllib", "--scenario", "corridor", "--out", str(tmp_path)])
    assert code == 2
    assert "formation_env[rllib]" in capsys.readouterr().err
    ckpt = tmp_path / "checkpoint"
    ckpt.mkdir()
    (ckpt / "rllib_checkpoint.json").write_text("{}")
    with pytest.raises(ConfigError, match=r"formation_env\[rllib\]"):
        formation_env.agents.make_policy(str(ckpt))


@needs_rllib
@pytest.mark.optional_deps
def test_cli_trains_with_an_env_runner_and_eval_reads_the_checkpoint(tmp_path, capsys):
    recipe = {"name": "tiny", "scenario": "corridor", "mode": "lambda", **TINY}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(recipe))
    out = tmp_path / "run"
    code = main(
        ["train", "--backend", "rllib", "--recipe", str(path), "--num-env-runners", "1",
         "--out", str(out), "--no-progress"]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    ckpt = out / "checkpoint"
    assert (ckpt / "rllib_checkpoint.json").is_file()
    for name in ("config.yaml", "recipe.yaml", "progress.csv", "eval.csv", "meta.json"):
        assert (out / name).is_file(), name
    meta = json.loads((out / "meta.json").read_text())
    assert meta["backend"] == "rllib" and meta["num_env_runners"] == 1
    assert meta["iterations"] == 1 and meta["timesteps"] >= 40 * 2 * 4  # env steps × robots
    capsys.readouterr()
    # the same evaluator as SB3 models; the scenario comes from the run's config.yaml
    code = main(["eval", "--policy", str(ckpt), "--episodes", "2", "--seed", "3"])
    assert code == 0, capsys.readouterr().err
    table = capsys.readouterr().out
    assert "| corridor | run | 2 |" in table


@needs_rllib
@pytest.mark.optional_deps
def test_central_critic_trains_and_acts_on_own_observations(tmp_path):
    from formation_env.agents.evaluate import evaluate
    from formation_env.agents.rllib import RLlibPolicy, train_rllib
    from formation_env.agents.train import load_recipe

    recipe = load_recipe({"name": "cc", "scenario": "paper_circle", "mode": "shaping", **TINY})
    ckpt = train_rllib(recipe, tmp_path / "cc", central_critic=True, max_iterations=1)
    policy = RLlibPolicy(ckpt)
    assert policy.module.__class__.__name__ == "CentralCriticModule"
    cfg = formation_env.load_config("paper_circle", {"control.mode": "shaping"})
    core = FormationCore(cfg, 1)
    policy.bind(core)
    obs = np.random.default_rng(0).normal(size=(5, core.obs_dim)).astype(np.float32)
    act = policy(obs)
    assert act.shape == (5, 3) and act.dtype == np.float32 and np.all(np.abs(act) <= 1)
    assert not np.allclose(act[0], act[1])  # it reads its input
    np.testing.assert_array_equal(policy(obs), act)  # deterministic
    results = evaluate(cfg, policy, episodes=2, seed=0)
    assert len(results) == 2
    with pytest.raises(ConfigError, match="trained on"):
        RLlibPolicy(ckpt).bind(FormationCore(formation_env.load_config("corridor"), 1))
