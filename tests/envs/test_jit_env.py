"""The environment with compiled kernels against its numpy reference (FORMATION_ENV_JIT=0).

The reward kernel must reproduce the numpy bookkeeping on random inputs (shared and
per-robot rewards, goal subsets, the once-per-episode bonus), and whole rollouts of every
scenario must agree with the reference to rounding over their first steps (the dynamics
are chaotic over long horizons, so later steps are compared elsewhere only bit for bit
within one backend).
"""

from __future__ import annotations

import numpy as np
import pytest

import formation_env
from formation_env import _jit
from formation_env.envs.core import REWARD_TERMS, FormationCore

pytestmark = pytest.mark.skipif(not _jit.enabled(), reason="numba kernels switched off")


@pytest.mark.parametrize("shared", [True, False])
@pytest.mark.parametrize("scenario", ["corridor", "towing_chain", "moving_goal"])
@pytest.mark.parametrize("b", [1, 80])
def test_reward_kernel_matches_numpy(monkeypatch, scenario, shared, b):
    cfg = formation_env.load_config(scenario, {"reward.shared": shared, "reward.energy": 0.3})
    core = FormationCore(cfg, b)
    n, a = core.num_robots, core.action_dim
    rng = np.random.default_rng(3)
    tol = cfg.goal.tolerance
    dist = rng.uniform(0, 3 * tol, (b, n))
    dist[: b // 2] *= 0.2  # some rows at the goal
    args = (
        dist,
        rng.uniform(0, 2, (b, n)),
        rng.uniform(0, 2, (b, n)),
        rng.uniform(0, 2 * cfg.episode.formation_tolerance, (b, n)) * (rng.uniform(size=(b, 1)) < 0.5),
        rng.integers(0, 3, (b, n)),
        rng.uniform(0, 1e-6, b),
        rng.uniform(-1.5, 1.5, (b, n, a)),
        rng.uniform(size=b) < 0.3,
        rng.normal(size=b),
    )
    terms, reward, success, ret, hit = core._rewards(*args)
    ref_terms, ref_reward, ref_success, ref_ret, ref_hit = core._rewards_numpy(*args)
    np.testing.assert_allclose(ret, ref_ret, rtol=1e-12, atol=1e-12)
    assert np.array_equal(hit, ref_hit)
    assert list(terms) == list(REWARD_TERMS) == list(ref_terms)
    assert np.array_equal(success, ref_success)
    for k in REWARD_TERMS:
        np.testing.assert_allclose(terms[k], ref_terms[k], rtol=1e-12, atol=1e-12, err_msg=k)
    np.testing.assert_allclose(reward, ref_reward, rtol=1e-12, atol=1e-12)
    if b > 1:  # the inputs reach both outcomes
        assert success.any() and not success.all()


@pytest.mark.parametrize("scenario", formation_env.list_scenarios())
def test_rollout_matches_numpy_reference(monkeypatch, scenario):
    def rollout():
        env = formation_env.parallel_env(scenario)
        obs, _ = env.reset(seed=4)
        rng = np.random.default_rng(4)
        out = [np.stack([obs[a] for a in env.possible_agents])]
        for _ in range(15):
            act = {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents}
            obs, rew, *_ = env.step(act)
            out.append(np.stack([obs[a] for a in env.possible_agents]))
            out.append(np.array([rew[a] for a in env.possible_agents])[:, None])
        return out

    fast = rollout()
    monkeypatch.setattr(_jit, "_enabled", False)
    ref = rollout()
    for k, (x, y) in enumerate(zip(fast, ref)):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-5, err_msg=f"item {k}")


@pytest.mark.parametrize("target", ["slots", "centroid"])
@pytest.mark.parametrize("b", [1, 80])
def test_team_errors_kernel_matches_numpy(monkeypatch, target, b):
    cfg = formation_env.load_config("corridor", {"goal.target": target})
    core = FormationCore(cfg, b)
    rng = np.random.default_rng(5)
    pos = rng.normal(scale=2.0, size=(b, core.num_robots, 2))
    goal = rng.normal(size=(b, 2))
    shift = rng.normal(scale=0.2, size=(b, core.num_robots, 2))
    got = core._team_errors(pos, goal, shift)
    monkeypatch.setattr(_jit, "_enabled", False)
    want = core._team_errors(pos, goal, shift)
    for x, y in zip(got, want):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("mode", ["lambda", "velocity"])
@pytest.mark.parametrize("b", [1, 80])
def test_free_team_step_and_decode_match_numpy(monkeypatch, mode, b):
    """The compiled law step of an unconstrained holonomic team, and λ decoding, vs the general path."""
    cfg = formation_env.load_config("corridor", {"control.mode": mode})
    core = FormationCore(cfg, b)
    assert core.model.free_team
    for constrained in ("paper_circle", "unicycle_line", "towing_chain"):
        assert not FormationCore(formation_env.load_config(constrained), 1).model.free_team
    rng = np.random.default_rng(8)
    state = core.initial_state([np.random.default_rng(s) for s in range(b)])
    acts = rng.uniform(-1.6, 1.6, (b, core.num_robots, core.action_dim))  # some outside the Box
    got_dec, (got_state, got_out) = core.decode(acts), core.step(state, acts)
    monkeypatch.setattr(_jit, "_enabled", False)
    want_dec, (want_state, want_out) = core.decode(acts), core.step(state, acts)
    for k in want_dec:
        np.testing.assert_allclose(got_dec[k], want_dec[k], rtol=1e-14, atol=1e-14)
    for name in ("pos", "vel", "heading", "t"):
        np.testing.assert_allclose(
            getattr(got_state.law, name), getattr(want_state.law, name), rtol=1e-12, atol=1e-12
        )
    np.testing.assert_allclose(got_out.saturation, want_out.saturation, rtol=1e-12, atol=1e-12)
    assert (want_out.saturation < 1).any()  # the speed limit binds somewhere
    # every StepInfo field of the law step itself
    from formation_env.law import law_step

    dec = core.decode(acts)
    monkeypatch.setattr(_jit, "_enabled", True)
    got = law_step(core.model, state.law, lam=dec.get("lam"), vel_override=dec.get("vel_override"))
    monkeypatch.setattr(_jit, "_enabled", False)
    want = law_step(core.model, state.law, lam=dec.get("lam"), vel_override=dec.get("vel_override"))
    for name in want[1].__dataclass_fields__:
        np.testing.assert_allclose(
            getattr(got[1], name), getattr(want[1], name), rtol=1e-12, atol=1e-12, err_msg=name
        )


@pytest.mark.parametrize(
    "scenario, overrides",
    [
        ("corridor", {}),
        ("corridor", {"observation.neighbours": 2, "observation.lidar.rays": 8}),
        ("swarm", {"observation.neighbours": 3}),
        ("paper_circle", {"observation.spectrum": False}),
        ("towing_chain", {"control.mode": "shaping", "observation.clip": 0.5}),
    ],
)
def test_observe_kernel_matches_numpy(monkeypatch, scenario, overrides):
    core = FormationCore(formation_env.load_config(scenario, overrides), 5)
    state = core.initial_state([np.random.default_rng(s) for s in range(5)])
    acts = np.random.default_rng(0).uniform(-1, 1, (5, core.num_robots, core.action_dim))
    for _ in range(3):
        state, _ = core.step(state, acts)
    got = core.observe(state)
    want = core._observe_numpy(state)
    assert got.dtype == want.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
