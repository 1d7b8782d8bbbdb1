"""Rendering through the envs: PettingZoo's render_test, frame format, observations unchanged."""

from __future__ import annotations

import functools
import warnings

import gymnasium
import numpy as np
import pytest
from pettingzoo.test import render_test

import formation_env
from formation_env.render import HeadlessDisplayWarning, attach_renderer

SCENARIOS = formation_env.list_scenarios()


@pytest.mark.parametrize("name", SCENARIOS)
def test_pettingzoo_render_test(name):
    # render_test drives the AEC form through every render mode, "human" included (headless
    # here, with no variable of ours: human mode warns and draws offscreen), and checks
    # rgb_array frames are uint8 (H, W, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=HeadlessDisplayWarning)
        render_test(functools.partial(formation_env.env, name, max_cycles=20))


def test_rgb_array_frame_default_size_and_type():
    env = formation_env.parallel_env(
        "paper_circle", render_mode="rgb_array"
    )  # no render.size: default
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (512, 512, 3)
    assert frame.flags.writeable and frame.flags.c_contiguous
    env2 = formation_env.parallel_env(
        "corridor", render_mode="rgb_array"
    )  # render.size: [768, 384]
    env2.reset(seed=0)
    assert env2.render().shape == (384, 768, 3)


def test_render_without_mode_warns_and_returns_none():
    env = formation_env.parallel_env("corridor")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_gymnasium_env_forwards_rgb_array():
    env = gymnasium.make("formation_env/swarm-v0", render_mode="rgb_array")
    env.reset(seed=0)
    attach_renderer(env, size=(256, 128))
    frame = env.render()
    assert frame.shape == (128, 256, 3) and frame.dtype == np.uint8


def _rollout(name, render_mode, actions, overrides=None):
    env = formation_env.parallel_env(name, render_mode=render_mode, overrides=overrides)
    obs, _ = env.reset(seed=3)
    if render_mode is not None:
        attach_renderer(
            env, overlays="all"
        )  # every overlay queries the world: none may leak into obs
    trace = [np.stack([obs[a] for a in env.possible_agents])]
    for act in actions:
        if not env.agents:
            break
        obs, rew, _, _, _ = env.step({a: act[i] for i, a in enumerate(env.possible_agents)})
        if render_mode == "rgb_array":
            env.render()
        trace.append(np.stack([obs[a] for a in env.possible_agents]))
        trace.append(np.array([rew[a] for a in env.possible_agents]))
    trace.append(env.state())
    return trace


@pytest.mark.parametrize(
    ("name", "overrides"),
    [
        ("moving_goal", None),
        ("u_trap", {"observation.lidar.rays": 12, "observation.lidar.fov": 3.0}),
        ("towing_chain", None),
    ],
)
def test_observations_identical_in_every_render_mode(name, overrides):
    env = formation_env.parallel_env(name, overrides=overrides)
    n, a_dim = env.core.num_robots, env.core.action_dim
    actions = np.random.default_rng(0).uniform(-1, 1, (25, n, a_dim)).astype(np.float32)
    plain = _rollout(name, None, actions, overrides)
    drawn = _rollout(name, "rgb_array", actions, overrides)
    assert len(plain) == len(drawn)
    for x, y in zip(plain, drawn):
        np.testing.assert_array_equal(x, y)
