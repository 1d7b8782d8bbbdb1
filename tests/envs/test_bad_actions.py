"""Bad input to step(): every rejection names the agent and changes nothing."""

import numpy as np
import pytest

import formation_env
from formation_env.errors import ActionError, ConfigError, EpisodeFinishedError, FormationError


@pytest.fixture
def env():
    e = formation_env.parallel_env("corridor", max_cycles=5)
    e.reset(seed=0)
    return e


def _zeros(env):
    return {a: np.zeros(2, np.float32) for a in env.agents}


def _snapshot(env):
    st = env.core_state
    return st.law.pos.copy(), st.law.heading.copy(), st.law.t.copy(), st.steps.copy()


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda a: a.pop("robot_2"), r"no action for live agent\(s\) \['robot_2'\]"),
        (lambda a: a.update(robot_9=np.zeros(2)), r"unknown agent\(s\) \['robot_9'\]"),
        (
            lambda a: a.update(robot_1=np.zeros(3, np.float32)),
            r"robot_1: action shape must be \(2,\), got \(3,\)",
        ),
        (
            lambda a: a.update(robot_0=np.zeros((1, 2), np.float32)),
            r"robot_0: action shape must be \(2,\), got \(1, 2\)",
        ),
        (
            lambda a: a.update(robot_3=np.array(["a", "b"])),
            r"robot_3: action dtype must be a real number type",
        ),
        (
            lambda a: a.update(robot_3=np.array([True, False])),
            r"robot_3: action dtype must be a real number type",
        ),
        (
            lambda a: a.update(robot_2=np.array([np.nan, 0.0], np.float32)),
            r"robot_2: action holds NaN or infinite",
        ),
        (
            lambda a: a.update(robot_1=np.array([np.inf, 0.0])),
            r"robot_1: action holds NaN or infinite",
        ),
        (lambda a: a.update(robot_0=[[1.0], [2.0, 3.0]]), r"robot_0: action is not an array"),
    ],
)
def test_bad_actions_raise_and_change_nothing(env, mutate, match):
    before = _snapshot(env)
    acts = _zeros(env)
    mutate(acts)
    with pytest.raises(ActionError, match=match):
        env.step(acts)
    for x, y in zip(before, _snapshot(env)):
        np.testing.assert_array_equal(x, y)
    env.step(_zeros(env))  # a good step still works afterwards


def test_not_a_dict(env):
    with pytest.raises(ActionError, match="expected a dict"):
        env.step([np.zeros(2)] * 4)


def test_errors_are_value_errors():
    assert issubclass(ActionError, ValueError) and issubclass(ConfigError, ValueError)
    assert issubclass(EpisodeFinishedError, FormationError)


def test_step_after_episode_end_needs_reset(env):
    for _ in range(5):
        env.step(_zeros(env))
    assert env.agents == []
    with pytest.raises(EpisodeFinishedError, match="call reset"):
        env.step({f"robot_{i}": np.zeros(2) for i in range(4)})
    env.reset()
    env.step(_zeros(env))


def test_step_before_reset():
    e = formation_env.parallel_env("corridor")
    with pytest.raises(EpisodeFinishedError, match="reset"):
        e.step({})


def test_out_of_bounds_finite_actions_are_clipped(env):
    e2 = formation_env.parallel_env("corridor", max_cycles=5)
    e2.reset(seed=0)
    big = {a: np.array([5.0, -7.0], np.float32) for a in env.agents}
    edge = {a: np.array([1.0, -1.0], np.float32) for a in env.agents}
    o1, r1, *_ = env.step(big)
    o2, r2, *_ = e2.step(edge)
    for a in o1:
        np.testing.assert_array_equal(o1[a], o2[a])
    # the energy term sees the clipped action too
    assert r1 == r2


def test_bad_constructor_arguments():
    with pytest.raises(ConfigError, match="render_mode"):
        formation_env.parallel_env("corridor", render_mode="ascii")
    with pytest.raises(ConfigError, match="max_cycles"):
        formation_env.parallel_env("corridor", max_cycles=0)
    with pytest.raises(ConfigError, match="unknown scenario 'nope'"):
        formation_env.parallel_env("nope")
    with pytest.raises(ConfigError, match=r"law\.v_max"):
        formation_env.parallel_env("corridor", overrides={"law.v_max": -1.0})
