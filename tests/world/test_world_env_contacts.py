"""Solid robots through the env (``parallel_env``): the issue's repro, ``crushed`` in infos,
``episode.terminate_on_crush``, collisions counted as events, and the invariants at every step
for every vehicle kind, with groups and free robots, at up to 50 robot radii per step."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import formation_env

SKIN = 1e-5


def _pinned_under_a_box(**episode) -> dict:
    """Robot 0 pinned where a box drives over it; robot 1 free, out of the way."""
    return {
        "name": "pinned_under_box",
        "robots": {"count": 2, "radius": 0.15, "spawn": {"positions": [[0.0, 0.0], [0.0, 2.0]]}},
        "formation": {"kind": "none"},
        "constraints": [{"type": "pin", "robot": 0}],
        "obstacles": [
            {
                "type": "box",
                "center": [-3.0, 0.0],
                "size": [1.0, 1.0],
                "motion": {"type": "velocity", "velocity": [1.0, 0.0]},
            }
        ],
        "goal": {"type": "point", "point": [0.0, 3.0]},
        "law": {"dt": 0.05},
        "episode": {"max_cycles": 150, "terminate_on_success": False, **episode},
    }


def _pair_gaps(pos: np.ndarray, radius: np.ndarray) -> np.ndarray:
    n = pos.shape[0]
    gap = np.linalg.norm(pos[:, None] - pos[None], axis=-1) - (radius[:, None] + radius)
    gap[np.arange(n), np.arange(n)] = np.inf
    return gap


def test_regression_a_box_driven_over_a_pinned_robot_reports_crushed_and_never_holds_it() -> None:
    """The issue's repro: a box driven over a pinned robot left its centre inside the box for
    24 steps (clearance −0.45) and nothing reported it."""
    env = formation_env.parallel_env(_pinned_under_a_box())
    env.reset(seed=0)
    crushed, worst = 0, np.inf
    for _ in range(150):
        _, _, term, trunc, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        info = infos["robot_0"]
        worst = min(worst, info["clearance"])
        if info["crushed"]:
            crushed += 1
            assert info["collisions"] >= 2  # the hit and the crush
        assert not infos["robot_1"]["crushed"]
        if any(term.values()) or any(trunc.values()):
            break
    assert crushed > 0
    assert worst >= -SKIN  # never inside the box


def test_terminate_on_crush_ends_the_episode() -> None:
    env = formation_env.parallel_env(_pinned_under_a_box(terminate_on_crush=True))
    env.reset(seed=0)
    for k in range(150):
        _, _, term, trunc, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        if term["robot_0"]:
            assert infos["robot_0"]["crushed"] and not trunc["robot_0"]
            assert k > 20  # the box needs time to arrive
            return
    raise AssertionError("the crush did not end the episode")


def test_robots_driven_into_each_other_count_contact_events_and_never_overlap() -> None:
    cfg = {
        "name": "head_on",
        "robots": {"count": 2, "radius": 0.2, "spawn": {"positions": [[0.0, 0.0], [2.0, 0.0]]}},
        "formation": {"kind": "none"},
        "goal": {"type": "point", "point": [1.0, 5.0]},
        "control": {"mode": "velocity"},
        "law": {"dt": 0.1, "v_max": 20.0},  # 2 m = 10 radii per step
        "episode": {"max_cycles": 20, "terminate_on_success": False},
    }
    env = formation_env.parallel_env(cfg)
    env.reset(seed=0)
    push = {
        "robot_0": np.array([1.0, 0.0], np.float32),
        "robot_1": np.array([-1.0, 0.0], np.float32),
    }
    total = 0
    for _ in range(5):
        _, _, _, _, infos = env.step(push)
        pos = env.core_state.law.pos[0]
        assert _pair_gaps(pos, np.array([0.2, 0.2])).min() >= -SKIN
        total += infos["robot_0"]["collisions"]
        assert infos["robot_0"]["collisions"] == infos["robot_1"]["collisions"]
    assert total >= 5  # pressed together at every step: a contact event each
    off = formation_env.parallel_env({**cfg, "world": {"robot_contact": "off"}})
    off.reset(seed=0)
    off.step(push)
    pos = off.core_state.law.pos[0]
    assert pos[0, 0] > pos[1, 0]  # with contacts off they pass through each other


VEHICLES = ["holonomic", "unicycle", "diff_drive", "car"]


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    vehicle=st.sampled_from(VEHICLES),
    count=st.integers(2, 6),
    constraint=st.sampled_from(["none", "rigid", "distance"]),
    speed=st.floats(0.5, 50.0),
    extreme=st.booleans(),
    contact=st.sampled_from(["slide", "stop"]),
)
def test_property_env_steps_keep_robots_apart_and_outside_obstacles(
    seed, vehicle, count, constraint, speed, extreme, contact
) -> None:
    """Every vehicle kind, a rigid or bar group beside free robots, random or extreme (±1)
    velocity actions at up to ``speed`` = 50 robot radii per step: after every step every pair's
    centre distance ≥ r_i + r_j − skin and every clearance ≥ −skin."""
    radius, dt = 0.1, 0.05
    cons = []
    if constraint == "rigid":
        cons = [{"type": "rigid", "robots": [0, 1], "pairs": "complete"}]
    elif constraint == "distance":
        cons = [{"type": "distance", "robots": [0, 1]}]
    cfg = {
        "name": "solid_property",
        "robots": {
            "count": count,
            "radius": radius,
            "vehicle": vehicle,
            "limits": {"omega_max": 20.0, "wheel_speed_max": 200.0},
            "spawn": {"center": [0.0, 0.0], "center_jitter": [0.3, 0.3], "jitter": 0.05,
                      "heading": "random"},
        },
        "formation": {"shape": "grid", "spacing": 0.35, "kind": "none"},
        "constraints": cons,
        "obstacles": [
            {"type": "walls", "bounds": [-2.0, -2.0, 2.0, 2.0]},
            {"type": "circle", "center": [1.0, 1.0], "radius": 0.3},
            {
                "type": "box",
                "center": [-1.3, 0.0],
                "size": [0.3, 0.6],
                "motion": {"type": "waypoints", "waypoints": [[1.3, -0.5], [-1.0, 0.6]],
                           "speed": 3.0},
            },
        ],
        "goal": {"type": "point", "point": [1.5, -1.5]},
        "control": {"mode": "velocity"},
        "law": {"dt": dt, "v_max": speed * radius / dt},
        "world": {"robot_contact": contact},
        "episode": {"max_cycles": 1000, "terminate_on_success": False},
    }  # fmt: skip
    env = formation_env.parallel_env(cfg)
    env.reset(seed=seed % 1000)
    rng = np.random.default_rng(seed)
    r = env.core.scenario.radius
    world = env.core.world
    for _ in range(15):
        if extreme:
            acts = {a: rng.choice([-1.0, 1.0], 2).astype(np.float32) for a in env.agents}
        else:
            acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        env.step(acts)
        law = env.core_state.law
        assert _pair_gaps(law.pos[0], r).min() >= -SKIN
        assert world.clearance(law.pos, law.t).min() >= -SKIN


@pytest.mark.parametrize("name", formation_env.list_scenarios())
def test_shipped_scenarios_keep_robots_apart_under_random_actions(name: str) -> None:
    """A short random rollout of every shipped scenario (the long ones are in
    ``scripts/contact_rollouts.py``)."""
    env = formation_env.parallel_env(name)
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    r = env.core.scenario.radius
    for _ in range(60):
        if not env.agents:
            env.reset()
        acts = {
            a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents
        }
        env.step(acts)
        law = env.core_state.law
        assert _pair_gaps(law.pos[0], r).min() >= -SKIN
        assert env.core.world.clearance(law.pos, law.t).min() >= -SKIN
