"""The geodesic progress metric: distances around obstacles; it changes rewards, never dynamics."""

import numpy as np
import pytest

import formation_env
from formation_env.errors import ConfigError

OPEN = {
    "name": "open",
    "robots": {"count": 1, "spawn": {"center": [0.0, 0.0]}},
    "goal": {"type": "point", "point": [3.0, 0.0]},
    "render": {"bounds": [-2.0, -3.0, 5.0, 3.0]},
    "reward": {"progress_metric": "geodesic", "geodesic_resolution": 0.05},
}


def test_open_arena_geodesic_is_euclidean_to_grid_accuracy():
    env = formation_env.parallel_env(OPEN)
    f = env.core._geodesic
    pts = np.random.default_rng(0).uniform([-1.5, -2.5], [4.5, 2.5], (200, 2))
    euclid = np.linalg.norm(pts - np.array([3.0, 0.0]), axis=-1)
    d = f.distance(pts)
    # 8-connected grid paths are at most 1/cos(22.5°) ≈ 1.082 times longer than straight lines
    assert np.all(d >= euclid - 0.08) and np.all(d <= 1.09 * euclid + 0.08)


def test_wall_makes_the_path_longer():
    cfg = {
        **OPEN,
        "obstacles": [{"type": "segment", "a": [1.5, -2.0], "b": [1.5, 2.0], "thickness": 0.1}],
    }
    f = formation_env.parallel_env(cfg).core._geodesic
    d = float(f.distance(np.array([[0.0, 0.0]]))[0])
    around = 2 * np.hypot(1.5, 2.15)  # over the wall end (half thickness + inflation) and back down
    assert around - 0.1 < d < 1.09 * around + 0.1


def test_geodesic_changes_rewards_not_dynamics():
    a = formation_env.parallel_env("u_trap")
    b = formation_env.parallel_env("u_trap", overrides={"reward.progress_metric": "geodesic"})
    oa, _ = a.reset(seed=4)
    ob, _ = b.reset(seed=4)
    diff = 0.0
    for _ in range(80):
        acts = {k: np.array([0.5, 0.3], np.float32) for k in a.agents}
        oa, ra, *_ = a.step(acts)
        ob, rb, *_ = b.step(acts)
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
        diff += abs(ra["robot_0"] - rb["robot_0"])
    assert diff > 0.1


def test_geodesic_needs_a_fixed_goal_and_static_obstacles():
    with pytest.raises(ConfigError, match="'geodesic' needs a fixed goal"):
        formation_env.load_config("moving_goal", {"reward.progress_metric": "geodesic"})
    with pytest.raises(ConfigError, match="inside an obstacle"):
        formation_env.parallel_env(
            "u_trap", overrides={"reward.progress_metric": "geodesic", "goal.point": [4.0, 0.0]}
        )
