"""Video and the CLI: files imageio reads back, clear errors before any heavy work."""

from __future__ import annotations

import shutil
import subprocess
import sys
import warnings

import imageio.v3 as iio
import numpy as np
import pytest

import formation_env
from formation_env.cli import COMMANDS, main
from formation_env.envs import core as core_module
from formation_env.errors import ConfigError, FormationError
from formation_env.render import (
    HeadlessDisplayWarning,
    MissingDependencyError,
    Renderer,
    RenderError,
    record_episode,
)


def test_cli_writes_mp4_with_expected_frames_and_size(tmp_path, capsys):
    out = tmp_path / "episode.mp4"
    code = main(
        [
            "render",
            "--scenario",
            "corridor",
            "--max-steps",
            "6",
            "--out",
            str(out),
            "--size",
            "320",
            "240",
            "--seed",
            "2",
            "--overlays",
            "heatmap",
            "text",
        ]
    )
    assert code == 0
    frames = iio.imread(out)
    assert frames.shape == (7, 240, 320, 3)  # the reset frame + one per step
    assert "7 frames" in capsys.readouterr().out
    # the video shows what the renderer draws (up to H.264 compression)
    want = record_episode(
        "corridor", "pure", max_steps=6, seed=2, size=(320, 240), overlays=["heatmap", "text"]
    )
    assert np.mean(np.abs(frames.astype(float) - want.astype(float))) < 4.0


def test_cli_writes_gif(tmp_path):
    out = tmp_path / "episode.gif"
    assert (
        main(
            [
                "render",
                "--scenario",
                "swarm",
                "--policy",
                "random",
                "--max-steps",
                "3",
                "--out",
                str(out),
                "--size",
                "160",
                "80",
                "--fps",
                "10",
            ]
        )
        == 0
    )
    frames = iio.imread(out)
    assert frames.shape[:3] == (4, 80, 160)
    assert iio.immeta(out)["duration"] == 100  # ms per frame at 10 fps


def test_console_script_is_installed(tmp_path):
    exe = shutil.which("formation-env")
    cmd = [exe] if exe else [sys.executable, "-m", "formation_env.cli"]
    res = subprocess.run([*cmd, "render", "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "--scenario" in res.stdout
    assert set(COMMANDS) >= {"render"}


def test_record_episode_returns_frames_and_is_deterministic():
    a = record_episode("towing_chain", "random", max_steps=4, seed=5, size=(128, 96))
    b = record_episode("towing_chain", "random", max_steps=4, seed=5, size=(128, 96))
    assert a.shape == (5, 96, 128, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)


def test_record_episode_stops_when_the_episode_ends(tmp_path):
    env = formation_env.parallel_env("paper_circle", max_cycles=5)
    rec = record_episode(
        env, lambda obs: {a: np.zeros(2, np.float32) for a in obs}, tmp_path / "e.mp4", fps=5
    )
    assert rec.steps == 5 and rec.num_frames == 6
    assert iio.imread(rec.path).shape[0] == 6


def test_sb3_policy_path(tmp_path):
    pytest.importorskip("stable_baselines3")
    import gymnasium
    from stable_baselines3 import PPO

    env = formation_env.parallel_env("corridor")
    agent = env.possible_agents[0]

    class OneAgent(gymnasium.Env):
        observation_space = env.observation_space(agent)
        action_space = env.action_space(agent)

        def reset(self, *, seed=None, options=None):
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, True, False, {}

    model_path = tmp_path / "policy.zip"
    PPO("MlpPolicy", OneAgent(), n_steps=8, batch_size=8, device="cpu").save(model_path)
    out = tmp_path / "sb3.mp4"
    assert (
        main(
            [
                "render",
                "--scenario",
                "corridor",
                "--policy",
                str(model_path),
                "--max-steps",
                "3",
                "--out",
                str(out),
                "--size",
                "128",
                "64",
            ]
        )
        == 0
    )
    assert iio.imread(out).shape == (4, 64, 128, 3)
    # a model for other spaces is refused with both shapes named
    from formation_env.agents.policies import make_policy

    with pytest.raises(ConfigError, match="expects observations"):
        record_episode("swarm", make_policy(model_path), max_steps=1)


def test_record_episode_takes_batched_agents_policies():
    from formation_env.agents.policies import make_policy

    frames = record_episode("u_trap", make_policy("heuristic"), max_steps=3, size=(96, 96))
    assert frames.shape == (4, 96, 96, 3)


@pytest.fixture
def no_heavy_work(monkeypatch):
    """Fail loudly if an env core gets built: bad arguments must be caught before that."""

    def boom(*args, **kwargs):
        raise AssertionError("an env was built before the arguments were checked")

    monkeypatch.setattr(core_module.FormationCore, "__init__", boom)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--size", "0", "240"], "--size"),
        (["--size", "320", "-4"], "--size"),
        (["--fps", "0"], "--fps"),
        (["--fps", "-2.5"], "--fps"),
        (["--fps", "nan"], "--fps"),
        (["--max-steps", "0"], "--max-steps"),
        (["--out", "{tmp}/missing/episode.mp4"], "does not exist"),
        (["--out", "{tmp}/a_file.txt/episode.mp4"], "is not a directory"),
        (["--out", "{tmp}"], "expected a file ending in"),
        (["--out", "{tmp}/episode.avi"], "expected a file ending in"),
        (["--out", "{tmp}/adir.mp4"], "is a directory"),
        (["--overlays", "heatmap", "sparkles"], "unknown overlay"),
        (["--policy", "greedy"], "expected 'pure', 'random', 'heuristic' or a path"),
        (["--policy", "{tmp}/missing.zip"], "no model file"),
        (["--set", "law.v_max"], "dotted.path=value"),
    ],
)
def test_cli_bad_input_gives_a_clear_error_before_heavy_work(
    args, message, tmp_path, capsys, no_heavy_work
):
    (tmp_path / "a_file.txt").write_text("x")
    (tmp_path / "adir.mp4").mkdir()
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    code = main(["render", "--scenario", "corridor", *args])
    err = capsys.readouterr().err
    assert code == 2
    assert "formation-env render: error:" in err and message in err
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "a_file.txt",
        "adir.mp4",
    ]  # no probe file left


def test_cli_unknown_scenario(capsys):
    assert main(["render", "--scenario", "no_such_scenario"]) == 2
    assert "unknown scenario" in capsys.readouterr().err


def test_read_only_output_is_refused(tmp_path):
    import os
    import sys

    if hasattr(os, "geteuid") and os.geteuid() == 0:
        # root ignores permission bits; /proc refuses new files even to root
        if not sys.platform.startswith("linux"):
            pytest.fail("running as root outside Linux: no read-only location to test with")
        target = "/proc/formation_env_test.mp4"
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        target = ro / "e.mp4"
    with pytest.raises(RenderError, match="not writable"):
        record_episode("corridor", "pure", target, max_steps=1)


def test_record_episode_bad_arguments(tmp_path):
    with pytest.raises(RenderError, match="fps"):
        record_episode("corridor", fps=0)
    with pytest.raises(RenderError, match="max_steps"):
        record_episode("corridor", max_steps=-1)
    with pytest.raises(RenderError, match="policy"):
        record_episode("corridor", policy=42)
    with pytest.raises(RenderError, match=r"agents\.make_policy"):
        record_episode("corridor", policy="model.zip")
    with pytest.raises(RenderError, match="size"):
        record_episode("corridor", size=(10, 0))
    assert issubclass(RenderError, FormationError)


def test_unknown_render_mode_is_a_config_error():
    with pytest.raises(ConfigError, match="render_mode"):
        formation_env.parallel_env("corridor", render_mode="ascii")


def test_human_mode_without_display_warns_once_and_draws_offscreen(monkeypatch):
    from formation_env.render import _backend

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    # as on a headless Linux machine where the user set nothing: the driver is the one we pinned
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setattr(_backend, "_DRIVER_SET_HERE", True)
    monkeypatch.setattr(_backend, "_WARNED", False)
    if not sys.platform.startswith("linux"):
        pytest.skip("no-display detection by DISPLAY / WAYLAND_DISPLAY is Linux's")
    env = formation_env.parallel_env("corridor", render_mode="human", overrides={"render.fps": 240})
    with pytest.warns(HeadlessDisplayWarning, match="rgb_array") as record:
        env.reset(seed=0)  # human mode renders on reset
    assert len(record) == 1
    message = str(record[0].message)
    assert (
        "DISPLAY" in message and "record_episode" in message and "SDL_VIDEODRIVER=dummy" in message
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once: neither later frames nor a second env warn again
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
        assert env.render() is None
        env2 = formation_env.parallel_env("paper_circle", render_mode="human")
        env2.reset(seed=0)
        assert env2.render() is None
    # observations do not depend on the render mode, with or without a display
    plain = formation_env.parallel_env("corridor")
    obs, _ = plain.reset(seed=0)
    obs_h, _ = formation_env.parallel_env("corridor", render_mode="human").reset(seed=0)
    assert all(np.array_equal(obs[a], obs_h[a]) for a in obs)
    env.close()
    env2.close()


def test_explicit_dummy_driver_is_honoured_without_a_warning(monkeypatch):
    from formation_env.render import _backend

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setattr(_backend, "_DRIVER_SET_HERE", False)  # the user's choice
    monkeypatch.setattr(_backend, "_WARNED", False)
    env = formation_env.parallel_env("corridor", render_mode="human", overrides={"render.fps": 240})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(seed=0)
    assert env._renderer._window is not None  # a window on the dummy driver: the window path ran
    import pygame

    assert pygame.display.get_driver() == "dummy"
    env.close()


def test_human_mode_headless_in_a_fresh_process():
    """What a user sees: no display, no SDL or formation_env variable, the ecosystem's checkers."""
    import os

    code = (
        "import functools, warnings\n"
        "import gymnasium, formation_env\n"
        "from gymnasium.utils.env_checker import check_env\n"
        "from pettingzoo.test import render_test\n"
        "check_env(gymnasium.make('formation_env/paper_circle-v0', max_cycles=20).unwrapped)\n"
        "render_test(functools.partial(formation_env.env, 'paper_circle', max_cycles=20))\n"
        "print('checks passed')\n"
    )
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER")
        and not k.startswith("FORMATION_ENV")
    }
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    assert "checks passed" in proc.stdout
    if sys.platform.startswith("linux"):
        assert proc.stderr.count("no window opens") == 1, proc.stderr


def test_human_mode_runs_on_a_dummy_display(headless_human):
    env = formation_env.parallel_env(
        "paper_circle", render_mode="human", overrides={"render.fps": 240}
    )
    env.reset(seed=0)
    for _ in range(3):
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert env.render() is None
    env.close()


def test_missing_optional_packages_name_their_extra(monkeypatch, tmp_path, capsys):
    from formation_env.render import _backend

    env = formation_env.parallel_env("corridor")
    monkeypatch.setitem(sys.modules, "pygame", None)  # "import pygame" now raises ImportError
    with pytest.raises(MissingDependencyError, match=r"formation_env\[render\]") as info:
        Renderer(env.core)
    assert isinstance(info.value, ImportError) and isinstance(info.value, FormationError)
    monkeypatch.setitem(sys.modules, "imageio.v2", None)
    with pytest.raises(MissingDependencyError, match=r"formation_env\[render\]"):
        _backend.load_imageio()
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    model = tmp_path / "policy.zip"
    model.write_bytes(b"")  # exists: the stable-baselines3 import fails first
    assert (
        main(
            [
                "render",
                "--scenario",
                "corridor",
                "--policy",
                str(model),
                "--out",
                str(tmp_path / "e.mp4"),
            ]
        )
        == 2
    )
    assert "formation_env[train]" in capsys.readouterr().err
