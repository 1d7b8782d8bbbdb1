"""The escape heuristic: it gets out of traps the pure law stalls in, and is the law elsewhere."""

import numpy as np
import pytest
from formation_env.agents.evaluate import evaluate
from formation_env.agents.policies import GainSchedulePolicy, HeuristicPolicy, make_policy

from formation_env import load_config
from formation_env.envs.vec import FormationVecEnv


def _successes(cfg, policy, episodes):
    return sum(r.success for r in evaluate(cfg, policy, episodes=episodes, seed=1000))


@pytest.mark.slow  # about 3 s with the kernels, a minute on the numpy reference
def test_escapes_procedural_traps_the_pure_law_stalls_in():
    cfg = load_config("procedural_traps")
    pure, heur = _successes(cfg, "pure", 24), _successes(cfg, "heuristic", 24)
    assert heur >= pure + 5, (pure, heur)  # measured: 3 and 11 of 24


def test_escapes_u_trap_with_a_lidar_that_sees_the_trap_early():
    cfg = load_config("u_trap", {"observation.lidar.rays": 16, "observation.lidar.range": 5.0})
    assert _successes(cfg, "pure", 6) == 0
    assert _successes(cfg, "heuristic", 6) >= 2


def test_is_the_pure_law_where_nothing_blocks_the_way():
    cfg = load_config("u_trap", {"obstacles": [], "observation.lidar.rays": 16})
    assert evaluate(cfg, "heuristic", episodes=3, seed=4) == evaluate(cfg, "pure", episodes=3, seed=4)


def test_forgets_its_sub_goal_when_a_row_starts_a_new_episode():
    cfg = load_config("u_trap", {"observation.lidar.rays": 16, "observation.lidar.range": 5.0})
    venv = FormationVecEnv(cfg, 1, seed=1000)
    pol = HeuristicPolicy().bind(venv.core)
    obs = venv.reset()
    pol(obs)
    assert not np.isnan(pol._goal).any()  # the U is in sight from the start: sub-goals set
    far = obs.copy()
    lay = dict(pol.layout)
    far[:, lay["goal_offset"]] += 3.0  # the robots jumped: a new episode
    far[:, lay["lidar"]] = 1.0  # with nothing in sight
    pol(far)
    assert np.isnan(pol._goal).all()


def test_earlier_rule_kept_by_name():
    assert isinstance(make_policy("gain_schedule"), GainSchedulePolicy)
    assert isinstance(make_policy("heuristic"), HeuristicPolicy)
