"""The env step's fused bookkeeping kernel equals the separate kernels and glue it replaces.

``FormationCore.step`` computes the team errors, the progress distance, the rewards, the robots'
own curvature and the new observation in one compiled pass (``envs._kernels.bookkeeping_kernel``)
with the same per-row functions as ``team_kernel``, ``reward_kernel``, ``block_curvature_kernel``
and ``observe_kernel``: the results must be theirs bit for bit, and the observation it caches
must be what ``observe`` computes (handed out once, then recomputed).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import formation_env
from formation_env import _jit
from formation_env.envs.core import CoreState, FormationCore

pytestmark = pytest.mark.skipif(not _jit.enabled(), reason="numba kernels switched off")

CASES = [
    ("corridor", {}),
    ("paper_circle", {}),
    ("towing_chain", {}),
    ("unicycle_line", {}),
    ("moving_goal", {}),
    ("swarm", {"robots.count": 6, "observation.neighbours": 3}),
    ("corridor", {"observation.lidar.rays": 5, "reward.progress_metric": "geodesic"}),
    ("rigid_transport", {"reward.shared": False, "observation.spectrum": False}),
]


def _separate(core: FormationCore, prev: CoreState, new: CoreState, out, actions):
    """What the step computed before the fusion: the separate kernels and their glue."""
    law = new.law
    goal_now = core.scenario.goal_position(prev.goal, law.t)
    dist, ferr_vec, ferr = core._team_errors(law.pos, goal_now, new.shift)
    pdist = core._progress_distance(law.pos, goal_now, new.shift, dist)
    before = prev.reached if prev.reached is not None else np.zeros(core.num_envs, bool)
    terms, reward, success, ret, _ = core._rewards(
        dist, pdist, prev.distance, ferr, out.collisions, out.holonomic_residual + out.velocity_residual,
        actions, before, prev.episode_return,
    )  # fmt: skip
    curv = core._curvature(new.diag.fields.hess)
    plain = dataclasses.replace(new, obs_cache=None)
    return dict(
        ferr_vec=ferr_vec, ferr=ferr, pdist=pdist, terms=terms, reward=reward, success=success, ret=ret,
        curv=curv, obs=core.observe(plain),
    )  # fmt: skip


@pytest.mark.parametrize("name, overrides", CASES, ids=[f"{c[0]}{'+' if c[1] else ''}" for c in CASES])
def test_fused_bookkeeping_equals_the_separate_kernels_bit_for_bit(name, overrides):
    cfg = formation_env.load_config(name, overrides or None)
    for b in (3, 70):  # the serial and the parallel builds
        core = FormationCore(cfg, b)
        state = core.initial_state([np.random.default_rng(40 + i) for i in range(b)])
        rng = np.random.default_rng(1)
        for _ in range(6):
            acts = rng.uniform(-1, 1, (b, core.num_robots, core.action_dim))
            new, out = core.step(state, acts)
            want = _separate(core, state, new, out, acts)
            assert np.array_equal(new.formation_error, want["ferr_vec"])
            assert np.array_equal(out.formation_error, want["ferr"])
            assert np.array_equal(new.distance, want["pdist"])
            assert set(out.terms) == set(want["terms"])
            for k in out.terms:
                assert np.array_equal(out.terms[k], want["terms"][k]), k
            assert np.array_equal(out.reward, want["reward"])
            assert np.array_equal(new.success, want["success"])
            assert np.array_equal(new.episode_return, want["ret"])
            assert np.array_equal(new.local_curv, want["curv"])
            assert np.array_equal(core.observe(new), want["obs"])
            assert out.collisions.dtype == np.int64
            steps = state.steps + 1
            ep = cfg.episode
            term = (new.success & ep.terminate_on_success) | (np.any(out.collisions > 0, 1) & ep.terminate_on_collision)
            assert np.array_equal(new.steps, steps) and np.array_equal(out.terminated, term)
            assert np.array_equal(out.truncated, (steps >= core.max_cycles) & ~term)
            before = state.reached if state.reached is not None else False
            assert np.array_equal(new.reached, before | new.success)
            state = new


@pytest.mark.parametrize("name", ["paper_circle", "rigid_transport", "unicycle_line"])
def test_holonomic_residual_in_the_bookkeeping_pass(monkeypatch, name):
    """With the compiled law on, the step's max |c(X)| comes from the bookkeeping pass: the
    numpy constraints' residual to rounding."""
    from formation_env.law import _constrained
    from formation_env.law.constraints import holonomic_residuals

    monkeypatch.setattr(_constrained, "_enabled", True)
    core = FormationCore(formation_env.load_config(name), 4)
    state = core.initial_state([np.random.default_rng(i) for i in range(4)])
    rng = np.random.default_rng(2)
    for _ in range(5):
        state, out = core.step(state, rng.uniform(-1, 1, (4, core.num_robots, core.action_dim)))
        want = np.max(np.abs(holonomic_residuals(core.model.holonomic, state.law.pos)), axis=1)
        np.testing.assert_allclose(out.holonomic_residual, want, rtol=1e-12, atol=1e-15)


def test_the_cached_observation_is_handed_out_once():
    core = FormationCore(formation_env.load_config("paper_circle"), 2)
    state = core.initial_state([np.random.default_rng(i) for i in range(2)])
    new, _ = core.step(state, np.zeros((2, core.num_robots, core.action_dim)))
    cached = new.obs_cache[0]
    first = core.observe(new)
    assert first is cached and not new.obs_cache
    first[:] = 0.0  # the caller owns what it got: a later observe recomputes
    again = core.observe(new)
    assert again is not first and np.array_equal(again, core.observe(dataclasses.replace(new, obs_cache=None)))
    assert not np.array_equal(again, first)


def test_parallel_env_infos_keep_their_keys_and_order():
    env = formation_env.parallel_env("towing_chain")
    env.reset(seed=3)
    _, _, _, _, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
    keys = list(next(iter(infos.values())))
    assert keys == [
        "reward_progress", "reward_formation", "reward_collision", "reward_residual", "reward_energy",
        "reward_success", "holonomic_residual", "velocity_residual", "clearance", "collisions", "crushed",
        "saturation", "formation_error", "success",
    ]  # fmt: skip
    assert all(list(i) == keys for i in infos.values())
