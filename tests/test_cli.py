"""The formation-env command line: train, eval, demo, bench (render has its own tests)."""

import pytest

from formation_env.cli import main

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def test_eval_prints_table_and_writes_files(tmp_path, capsys):
    csv = tmp_path / "e.csv"
    md = tmp_path / "e.md"
    code = main(
        [
            "eval",
            "--scenario",
            "corridor",
            "--policy",
            "heuristic",
            "--episodes",
            "3",
            "--seed",
            "5",
            "--csv",
            str(csv),
            "--markdown",
            str(md),
            "--set",
            "episode.max_cycles=60",
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "| corridor | heuristic | 3 |" in out
    assert csv.read_text().count("\n") == 4 and md.read_text().startswith("| scenario |")


def test_train_then_eval_from_the_run_directory(tmp_path, capsys):
    run = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--scenario",
                "u_trap",
                "--mode",
                "lambda",
                "--timesteps",
                "300",
                "--num-envs",
                "2",
                "--out",
                str(run),
                "--no-progress",
            ]
        )
        == 0
    )
    assert (run / "best_model.zip").is_file() and (run / "config.yaml").is_file()
    # no --scenario: the config.yaml saved next to the model is used, so observations match
    assert main(["eval", "--policy", str(run / "best_model.zip"), "--episodes", "2"]) == 0
    assert "| u_trap | best_model | 2 |" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, match",
    [
        (
            ["eval", "--scenario", "corridor", "--episodes", "0"],
            "--episodes: expected a positive integer",
        ),
        (
            ["eval", "--policy", "greedy", "--scenario", "corridor"],
            "expected 'pure', 'random', 'heuristic'",
        ),
        (["eval", "--policy", "missing.zip"], "--scenario: required"),
        (["eval", "--scenario", "corridor", "--csv", "/nonexistent/dir/x.csv"], "--csv: directory"),
        (["train"], "give --scenario"),
        (
            ["train", "--scenario", "u_trap", "--timesteps", "0"],
            "--timesteps: expected a positive integer",
        ),
        (["train", "--recipe", "nope"], "unknown recipe"),
        (["bench", "nope"], None),
    ],
)
def test_bad_arguments_fail_clearly(argv, match, capsys):
    if match is None:
        with pytest.raises(SystemExit):
            main(argv)
        return
    assert main(argv) == 2
    assert match in capsys.readouterr().err


def test_eval_of_a_shipped_model_finds_its_config(capsys):
    # models/<name>.config.yaml holds the training config (16 lidar rays): no --scenario needed
    assert (
        main(
            [
                "eval",
                "--policy",
                str(ROOT / "models/u_trap_lambda.zip"),
                "--episodes",
                "2",
                "--seed",
                "1000",
            ]
        )
        == 0
    )
    assert "| u_trap | u_trap_lambda | 2 | 1.00" in capsys.readouterr().out
    # on the shipped scenario config the observation sizes differ; the error points to the right config
    assert (
        main(
            [
                "eval",
                "--scenario",
                "u_trap",
                "--policy",
                str(ROOT / "models/u_trap_lambda.zip"),
                "--episodes",
                "1",
            ]
        )
        == 2
    )
    assert "u_trap_lambda.config.yaml" in capsys.readouterr().err


# ----------------------------------------------------------------------------- train: run folder, steps


def _small_scenario(folder, name="my_corridor.yaml"):
    """u_trap with 20-step episodes (the end-of-training evaluation stays short)."""
    import yaml

    from formation_env.config import scenario_path

    raw = yaml.safe_load(scenario_path("u_trap").read_text())
    raw.pop("name")
    raw["episode"]["max_cycles"] = 20
    path = folder / name
    path.write_text(yaml.safe_dump(raw))
    return path


def test_train_from_a_yaml_path(tmp_path, monkeypatch, capsys):
    """Named by the file's stem, written under ./runs (not next to the YAML), an earlier run
    refused without --force, and exactly the announced steps trained (the bar's total)."""
    import json

    import stable_baselines3

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    scenario = _small_scenario(elsewhere).resolve()
    work = tmp_path / "work"
    run = work / "runs" / "my_corridor_lambda"
    run.mkdir(parents=True)
    (run / "model.zip").write_text("an earlier run")
    (run / "notes.txt").write_text("mine")
    monkeypatch.chdir(work)
    argv = ["train", "--scenario", str(scenario), "--timesteps", "500", "--num-envs", "1"]

    assert main([*argv, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "runs/my_corridor_lambda already holds a training run (model.zip)" in err
    assert "--force" in err and (run / "model.zip").read_text() == "an earlier run"

    learned = []
    real_learn = stable_baselines3.PPO.learn

    def spy(self, total_timesteps, *args, **kwargs):
        learned.append(total_timesteps)
        return real_learn(self, total_timesteps, *args, **kwargs)

    monkeypatch.setattr(stable_baselines3.PPO, "learn", spy)
    assert main([*argv, "--no-progress", "--force"]) == 0
    out = capsys.readouterr().out
    # a PPO rollout is 128 steps × 1 env × 3 robots = 384 robot steps: 500 -> 2 rollouts
    assert "training my_corridor_lambda: 768 steps (500 rounded up to 2 whole PPO rollouts of 384" in out
    assert "--force: the earlier run in runs/my_corridor_lambda was removed" in out
    assert learned == [768]  # what SB3's progress bar counts to
    meta = json.loads((run / "meta.json").read_text())
    assert meta["timesteps"] == 768 and meta["timesteps_requested"] == 500
    assert (run / "best_model.zip").stat().st_size > 1000  # a real model replaced the old file
    assert (run / "notes.txt").read_text() == "mine"  # --force removes run files only
    assert sorted(p.name for p in elsewhere.iterdir()) == ["my_corridor.yaml"]
    assert not (work / "runs" / "my_corridor.yaml_lambda").exists()


def test_a_yaml_named_like_a_shipped_recipe_is_not_that_recipe(tmp_path):
    import argparse

    from formation_env.cli import _resolve_recipe

    path = _small_scenario(tmp_path, "u_trap.yaml")
    args = argparse.Namespace(
        recipe=None, scenario=str(path), mode=None, timesteps=None, num_envs=None, seed=None
    )
    r = _resolve_recipe(args)
    assert r.name == "u_trap_lambda" and r.scenario == str(path.resolve()) and r.overrides == {}
    args.scenario = "u_trap"  # the shipped scenario name does pick the shipped recipe
    assert _resolve_recipe(args).overrides["reward.progress_metric"] == "geodesic"


def test_plan_says_what_is_trained():
    from formation_env.agents.train import load_recipe, plan_training

    exact = plan_training(load_recipe("u_trap_lambda", timesteps=6144 * 3))  # 16 envs × 3 robots
    assert not exact.rounded and exact.total == 18432 and exact.rollouts == 3
    assert exact.describe() == "18,432 steps (3 PPO rollouts of 128 steps × 16 envs × 3 robots)"
    r = plan_training(load_recipe("u_trap_lambda", timesteps=20000))
    assert r.rounded and r.total == 24576 and r.rollout == 6144
    assert r.describe().startswith("24,576 steps (20,000 rounded up to 4 whole PPO rollouts of 6,144")


def test_prepare_run_dir(tmp_path):
    from formation_env.agents.train import prepare_run_dir

    from formation_env.errors import ConfigError

    fresh = tmp_path / "a" / "b"
    assert prepare_run_dir(fresh) is False and fresh.is_dir()
    (fresh / "other.txt").write_text("x")
    assert prepare_run_dir(fresh) is False  # not a run: nothing of ours to overwrite
    (fresh / "eval.csv").write_text("x")
    with pytest.raises(ConfigError, match=r"already holds a training run \(eval\.csv\)"):
        prepare_run_dir(fresh)
    assert prepare_run_dir(fresh, force=True) is True
    assert sorted(p.name for p in fresh.iterdir()) == ["other.txt"]
    (tmp_path / "file").write_text("")
    with pytest.raises(ConfigError, match="exists and is not a directory"):
        prepare_run_dir(tmp_path / "file")


# ----------------------------------------------------------------------------- eval: progress and status


EVAL = ["eval", "--scenario", "corridor", "--policy", "heuristic", "--episodes", "3",
        "--set", "episode.max_cycles=30"]


def test_eval_says_what_it_does_and_shows_a_bar_when_asked(capsys):
    assert main([*EVAL, "--progress"]) == 0
    err = capsys.readouterr().err
    assert "formation-env: running 3 seeded episodes of corridor" in err
    assert "evaluating" in err and "episodes 3/3" in err and "100%" in err


def test_eval_bar_is_off_when_stderr_is_not_a_terminal(capsys):
    assert main(EVAL) == 0  # pytest's captured stderr is not a TTY
    err = capsys.readouterr().err
    assert "running 3 seeded episodes" in err and "3/3" not in err
    assert main([*EVAL, "--no-progress"]) == 0
    assert "3/3" not in capsys.readouterr().err


def test_progress_default_follows_the_terminal(monkeypatch):
    import sys

    from formation_env.cli import _progress

    monkeypatch.setattr(sys, "stderr", type("Tty", (), {"isatty": lambda self: True})())
    assert _progress(None) is True and _progress(False) is False
    monkeypatch.setattr(sys, "stderr", type("Pipe", (), {"isatty": lambda self: False})())
    assert _progress(None) is False and _progress(True) is True


def test_eval_of_a_model_says_it_loads_it(capsys):
    assert main(["eval", "--policy", str(ROOT / "models/u_trap_lambda.zip"), "--episodes", "1",
                 "--set", "episode.max_cycles=5"]) == 0
    assert "loading the model" in capsys.readouterr().err


def test_eval_of_the_shipped_ensemble_reads_its_members_config(capsys):
    man = str(ROOT / "models/procedural_traps_lambda.ensemble.yaml")
    assert main(["eval", "--policy", man, "--episodes", "1", "--set", "episode.max_cycles=5"]) == 0
    out = capsys.readouterr().out
    assert "| procedural_traps | procedural_traps_lambda |" in out  # the manifest's name labels it


def test_bad_seeds_for_eval_name_seed(capsys):
    assert main([*EVAL, "--seed", "-1"]) == 2
    assert "seed: expected None or a non-negative integer" in capsys.readouterr().err
