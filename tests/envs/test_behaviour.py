"""Behaviour of the env: determinism, the pure law on the scenarios it should (and should not) solve."""

import numpy as np
import pytest

import formation_env


def _rollout(env, seed, steps, action_seed):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    trace = [np.concatenate([obs[a] for a in env.possible_agents])]
    rewards, infos = [], []
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        acts = {
            a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents
        }
        obs, rew, _, _, info = env.step(acts)
        trace.append(np.concatenate([obs[a] for a in env.possible_agents if a in obs]))
        rewards.append([rew[a] for a in sorted(rew)])
        infos.append(repr(sorted((a, sorted(i.items())) for a, i in info.items())))
    return trace, rewards, infos


@pytest.mark.parametrize("name", ["corridor", "unicycle_line", "towing_chain", "moving_goal"])
def test_same_seed_bit_identical_over_500_steps(name):
    a = _rollout(formation_env.parallel_env(name, max_cycles=200), 11, 500, 5)
    b = _rollout(formation_env.parallel_env(name, max_cycles=200), 11, 500, 5)
    assert len(a[0]) == len(b[0]) == 501
    for x, y in zip(a[0], b[0]):
        np.testing.assert_array_equal(x, y)
    assert a[1] == b[1]
    assert a[2] == b[2]
    c = _rollout(formation_env.parallel_env(name, max_cycles=200), 12, 50, 5)
    assert any(not np.array_equal(x, y) for x, y in zip(a[0][:51], c[0]))


def _pure_law(name, seed, max_cycles=None):
    env = formation_env.parallel_env(name, max_cycles=max_cycles)
    env.reset(seed=seed)
    info = {}
    steps = 0
    while env.agents:
        _, _, _, _, infos = env.step(
            {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents}
        )
        info = infos[env.possible_agents[0]]
        steps += 1
    return info["success"], steps


@pytest.mark.parametrize(
    "name", ["paper_circle", "corridor", "unicycle_line", "towing_chain", "rigid_transport"]
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pure_law_solves(name, seed):
    success, steps = _pure_law(name, seed)
    assert success, f"{name} seed {seed}: the pure law did not reach the goal in {steps} steps"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pure_law_stalls_in_u_trap(seed):
    success, _steps = _pure_law("u_trap", seed)
    assert not success
    env = formation_env.parallel_env("u_trap")
    env.reset(seed=seed)
    for _ in range(300):
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
    st = env.core_state
    # stalled inside the U: at rest, in front of its back wall, far from the goal
    assert np.max(np.abs(st.law.vel)) < 1e-2
    assert np.all(st.law.pos[0, :, 0] < 4.0) and np.all(st.law.pos[0, :, 0] > 2.0)
    assert np.min(st.distance) > 2.5


def test_lidar_observation_block():
    from formation_env.envs.core import observation_layout

    env = formation_env.parallel_env(
        "u_trap", overrides={"observation.lidar.rays": 16, "observation.lidar.range": 3.0}
    )
    obs, _ = env.reset(seed=0)
    layout = observation_layout(env.config, 3)
    start = sum(size for name, size in layout[: [n for n, _ in layout].index("lidar")])
    for _ in range(60):
        obs, *_ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    ranges = np.stack([obs[a][start : start + 16] for a in env.possible_agents])
    assert np.all((ranges >= 0) & (ranges <= 1))
    # in front of the U's back wall, the forward ray (ray 0, along the heading = +x) sees it within range
    assert np.all(ranges[:, 0] < 1.0) and np.any(ranges == 1.0)


def test_success_bonus_is_paid_once_per_episode():
    # moving_goal keeps running after success: the bonus must not be paid again at every step
    env = formation_env.parallel_env("moving_goal", max_cycles=600)
    env.reset(seed=0)
    bonus, successes = 0.0, 0
    while env.agents:
        _, _, _, _, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        bonus += infos["robot_0"]["reward_success"]
        successes += infos["robot_0"]["success"]
    assert successes > 10  # the team does track the goal within tolerance for many steps
    assert bonus == env.config.reward.success  # ... but is paid once
