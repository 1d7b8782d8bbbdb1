"""Swarms of 100 to 1,000 robots (issue 15): the local scheme by default, O(N) neighbour queries,
and the pure law bringing the swarm to its goal without NaN, overlap or obstacle contact.

``test_swarm_reaches_its_goal_under_the_pure_law`` checks that no two robots ever overlap. The
robots are kept apart by their repulsion field alone until the world resolves robot–robot
contacts (DESIGN §4 step 9, the contacts work in ``formation_env/world``); the check stays as
it is either way.
"""

from __future__ import annotations

import numpy as np
import pytest

import formation_env
from formation_env import _jit
from formation_env.config import (
    GLOBAL_SCHEME_MAX_ROBOTS,
    LOCAL_SCHEME_FROM,
    MAX_ROBOTS,
    load_config,
)
from formation_env.envs.core import FormationCore
from formation_env.errors import ConfigError
from formation_env.law.neighbours import close_pairs
from formation_env.scenario import formation_edges, formation_slots


def test_swarm_runs_the_local_scheme_and_small_teams_the_global_one():
    assert load_config("swarm").law.scheme == "local"
    for name in ("corridor", "paper_circle", "towing_chain", "rigid_transport", "unicycle_line"):
        assert load_config(name).law.scheme == "global", name
    # unset, the scheme follows the team's size; set, it is kept
    assert load_config("corridor", {"robots.count": LOCAL_SCHEME_FROM}).law.scheme == "global"
    assert load_config("corridor", {"robots.count": LOCAL_SCHEME_FROM + 1}).law.scheme == "local"
    big = {"robots.count": 150, "law.scheme": "global", "formation.graph": "knn"}
    assert load_config("corridor", big).law.scheme == "global"
    assert load_config("swarm", {"robots.count": 1000}).law.scheme == "local"


def test_scheme_and_team_size_are_validated():
    with pytest.raises(ConfigError, match=r"law\.scheme: Input should be 'global' or 'local'"):
        load_config("swarm", {"law.scheme": "block"})
    with pytest.raises(ConfigError, match=rf"law\.scheme: 'global' .* at most {GLOBAL_SCHEME_MAX_ROBOTS} robots"):
        load_config("swarm", {"robots.count": GLOBAL_SCHEME_MAX_ROBOTS + 1, "law.scheme": "global"})
    with pytest.raises(ConfigError, match=rf"robots\.count: Input should be less than or equal to {MAX_ROBOTS}"):
        load_config("swarm", {"robots.count": MAX_ROBOTS + 1})


@pytest.mark.parametrize("n", [20, 100, 1000])
def test_knn_formation_graph_is_each_slots_nearest(n):
    # fixed by the config's slots when the scenario is built: each slot's k nearest slots, ties by
    # index (the brute-force definition the grid search must reproduce)
    cfg = load_config("swarm", {"robots.count": n})
    slots = formation_slots(cfg)
    d = np.linalg.norm(slots[:, None] - slots[None], axis=-1) + np.diag(np.full(n, np.inf))
    want = {(min(i, int(j)), max(i, int(j))) for i in range(n) for j in np.argsort(d[i], kind="stable")[:4]}
    np.testing.assert_array_equal(formation_edges(cfg, slots), np.array(sorted(want)))


@pytest.mark.skipif(not _jit.enabled(), reason="numba kernels switched off")
def test_large_team_observation_matches_the_reference(monkeypatch):
    # above 32 robots the neighbours come from the grid (O(N log N)), the same ones in the same order
    core = FormationCore(load_config("swarm", {"robots.count": 100, "observation.neighbours": 6}), 3)
    state = core.initial_state([np.random.default_rng(k) for k in range(3)])
    acts = np.random.default_rng(0).uniform(-1, 1, (3, 100, 2))
    for _ in range(5):
        state, _ = core.step(state, acts)
    got = core.observe(state)
    monkeypatch.setattr(_jit, "_enabled", False)
    want = core.observe(state)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


def test_reset_rows_keep_the_local_diagnosis_of_the_others():
    # a vec env resets a few rows and merges their diagnosis into the batch's: the next step
    # equals one from a diagnosis computed afresh
    b = 40
    core = FormationCore(load_config("swarm", {"robots.count": 70}), b)
    state = core.initial_state([np.random.default_rng(k) for k in range(b)])
    acts = np.random.default_rng(1).uniform(-1, 1, (b, 70, 2))
    for _ in range(3):
        state, _ = core.step(state, acts)
    rows = np.zeros(b, dtype=bool)
    rows[7] = True
    merged = core.reset(state, rows, [np.random.default_rng(100 + k) for k in range(b)])
    fresh = merged.__class__(**{**merged.__dict__, "diag": None})
    a, out_a = core.step(merged, acts)
    c, out_c = core.step(fresh, acts)
    np.testing.assert_array_equal(a.law.pos, c.law.pos)
    np.testing.assert_array_equal(out_a.reward, out_c.reward)


def test_parallel_env_with_a_hundred_agents():
    env = formation_env.parallel_env("swarm", overrides={"robots.count": 100})
    obs, infos = env.reset(seed=3)
    assert len(obs) == 100 and len(infos) == 100
    rng = np.random.default_rng(0)
    for _ in range(3):
        acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, _, _, _, infos = env.step(acts)
    assert all(o.shape == env.observation_space(a).shape for a, o in obs.items())
    assert all(np.isfinite(o).all() for o in obs.values())


def _pure_law_rollout(n: int, steps: int, seed: int):
    core = FormationCore(load_config("swarm", {"robots.count": n}), 1)
    state = core.initial_state([np.random.default_rng(seed)])
    zero = np.zeros((1, n, core.action_dim))  # the neutral action: λ = I, the pure law
    radius = core.scenario.radius
    reached_at = None
    worst_overlap, worst_clearance = 0.0, np.inf
    for k in range(steps):
        state, out = core.step(state, zero)
        pos = state.law.pos[0]
        assert np.all(np.isfinite(pos)), f"NaN at step {k}"
        pairs = close_pairs(pos, radius)
        if len(pairs):
            gap = np.linalg.norm(pos[pairs[:, 1]] - pos[pairs[:, 0]], axis=1) - radius[pairs].sum(axis=1)
            worst_overlap = min(worst_overlap, float(gap.min()))
        worst_clearance = min(worst_clearance, float(out.clearance.min()))
        if reached_at is None and state.success[0]:
            reached_at = k + 1
    return reached_at, worst_overlap, worst_clearance


@pytest.mark.slow
@pytest.mark.parametrize("n", [100, 1000])
def test_swarm_reaches_its_goal_under_the_pure_law(n):
    steps = 1000
    reached_at, worst_overlap, worst_clearance = _pure_law_rollout(n, steps, seed=1)
    assert reached_at is not None, f"{n} robots: not at the goal (in formation) after {steps} steps"
    assert worst_clearance >= 0.0, f"a robot entered an obstacle (clearance {worst_clearance:.3g})"
    assert worst_overlap >= 0.0, f"two robots overlapped by {-worst_overlap:.3g} m"
