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
