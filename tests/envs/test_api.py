"""The ecosystem's own checkers on every scenario: PettingZoo (parallel and AEC), Gymnasium, SB3."""

import functools
import types
import warnings

import gymnasium
import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    state_test,
)

import formation_env
from formation_env.envs.parallel import reward_terms
from formation_env.render import HeadlessDisplayWarning

SCENARIOS = formation_env.list_scenarios()


def test_all_scenarios_are_shipped():
    assert set(SCENARIOS) >= {
        "paper_circle",
        "corridor",
        "u_trap",
        "unicycle_line",
        "towing_chain",
        "rigid_transport",
        "swarm",
        "moving_goal",
    }


@pytest.mark.parametrize("name", SCENARIOS)
def test_parallel_api(name):
    parallel_api_test(formation_env.parallel_env(name, max_cycles=150), num_cycles=300)


@pytest.mark.parametrize("name", SCENARIOS)
def test_parallel_seed(name):
    parallel_seed_test(
        functools.partial(formation_env.parallel_env, name, max_cycles=100), num_cycles=100
    )


@pytest.mark.parametrize("name", SCENARIOS)
def test_aec_api(name):
    api_test(formation_env.env(name, max_cycles=60), num_cycles=300)


@pytest.mark.parametrize("name", SCENARIOS)
def test_max_cycles(name):
    mod = types.SimpleNamespace(
        parallel_env=functools.partial(formation_env.parallel_env, name),
        env=functools.partial(formation_env.env, name),
    )
    max_cycles_test(mod)


@pytest.mark.parametrize("name", SCENARIOS)
def test_state(name):
    state_test(
        formation_env.env(name, max_cycles=50),
        formation_env.parallel_env(name, max_cycles=50),
        num_cycles=20,
    )


@pytest.mark.parametrize("name", SCENARIOS)
def test_gymnasium_check_env(name):
    """With the render check: it remakes the env in every render mode, human included, headless."""
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(f"formation_env/{name}-v0", max_cycles=50).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter(
            "error", category=UserWarning
        )  # the checker's complaints are failures here
        # ... but not the one the env gives where no display exists (human mode draws offscreen)
        warnings.simplefilter("ignore", category=HeadlessDisplayWarning)
        check_env(env)


@pytest.mark.parametrize("name", SCENARIOS)
def test_sb3_check_env(name):
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error", category=UserWarning)
        check_env(formation_env.CentralizedFormationEnv(name, max_cycles=50), warn=True)


def test_gymnasium_make_ids_exist():
    for name in SCENARIOS:
        env = gymnasium.make(f"formation_env/{name}-v0")
        obs, _ = env.reset(seed=1)
        assert env.observation_space.contains(obs)
        env.close()


def test_agents_and_metadata():
    env = formation_env.parallel_env("corridor")
    assert env.metadata["name"] == "formation_v0"
    assert set(env.metadata["render_modes"]) == {"rgb_array", "human"}
    assert env.possible_agents == [f"robot_{i}" for i in range(4)]
    obs, _infos = env.reset(seed=3)
    assert set(obs) == set(env.possible_agents)
    # spaces are cached objects: the same instance every call
    assert env.observation_space("robot_0") is env.observation_space("robot_0")
    assert env.action_space("robot_1") is env.action_space("robot_1")


REQUIRED_INFO = {
    "holonomic_residual",
    "velocity_residual",
    "clearance",
    "collisions",
    "saturation",
    "success",
}


@pytest.mark.parametrize("name", SCENARIOS)
def test_infos_carry_diagnostics(name):
    env = formation_env.parallel_env(name)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(5):
        acts = {
            a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents
        }
        _, rew, _, _, infos = env.step(acts)
    for a, info in infos.items():
        assert REQUIRED_INFO <= set(info)
        assert all(isinstance(v, bool | int | float) for v in info.values())  # flat (TorchRL)
        assert set(reward_terms(info)) == {
            "progress",
            "formation",
            "collision",
            "residual",
            "energy",
            "success",
        }
        np.testing.assert_allclose(sum(reward_terms(info).values()), rew[a], rtol=1e-12, atol=1e-12)
        assert info["holonomic_residual"] <= 1e-9 and info["velocity_residual"] <= 1e-9
        assert info["clearance"] >= -1e-9
