"""The batched SB3 VecEnv: contract, auto-reset, seeding, equality with the PettingZoo env, SuperSuit."""

import numpy as np
import pytest

import formation_env
from formation_env.errors import ActionError, ConfigError


def test_vecenv_contract_and_autoreset():
    venv = formation_env.make_vec_env("corridor", 3, seed=5, overrides={"episode.max_cycles": 7})
    n = 4
    assert venv.num_envs == 3 * n
    obs = venv.reset()
    assert obs.shape == (12, venv.observation_space.shape[0]) and obs.dtype == np.float32
    assert venv.action_space.shape == (2,)
    rng = np.random.default_rng(0)
    for t in range(1, 15):
        obs, rew, dones, infos = venv.step(rng.uniform(-1, 1, (12, 2)).astype(np.float32))
        assert (
            obs.shape == (12, venv.observation_space.shape[0])
            and rew.shape == (12,)
            and dones.shape == (12,)
        )
        assert len(infos) == 12
        if t % 7 == 0:
            assert dones.all()
            for info in infos:
                assert "terminal_observation" in info and info["TimeLimit.truncated"] is True
                assert info["terminal_observation"].shape == venv.observation_space.shape
            assert np.all(venv.core_state.steps == 0)  # reset already happened
            # the returned observation is the new episode's first one, not the terminal one
            assert not np.array_equal(obs[0], infos[0]["terminal_observation"])
        else:
            assert not dones.any()
    assert venv.reset_infos == [{} for _ in range(12)]


def test_rows_equal_pettingzoo_envs_with_matching_seeds():
    b, seed, steps = 3, 40, 60
    venv = formation_env.make_vec_env(
        "towing_chain", b, seed=seed, overrides={"episode.max_cycles": 25}
    )
    envs = [formation_env.parallel_env("towing_chain", max_cycles=25) for _ in range(b)]
    vobs = venv.reset()
    pobs = [e.reset(seed=seed + k)[0] for k, e in enumerate(envs)]
    rng = np.random.default_rng(1)
    n = 4
    for _ in range(steps):
        acts = rng.uniform(-1, 1, (b * n, 2)).astype(np.float32)
        for k, e in enumerate(envs):
            np.testing.assert_array_equal(
                vobs[k * n : (k + 1) * n], np.stack([pobs[k][a] for a in e.possible_agents])
            )
        vobs, vrew, vdone, _ = venv.step(acts)
        for k, e in enumerate(envs):
            pobs_k, prew, pterm, ptrunc, _ = e.step(
                {f"robot_{i}": acts[k * n + i] for i in range(n)}
            )
            np.testing.assert_array_equal(
                vrew[k * n : (k + 1) * n],
                np.array([prew[f"robot_{i}"] for i in range(n)], np.float32),
            )
            done = pterm["robot_0"] or ptrunc["robot_0"]
            assert bool(vdone[k * n]) == done
            pobs[k] = e.reset()[0] if done else pobs_k


@pytest.mark.parametrize("scenario", ["corridor", "paper_circle", "swarm"])
def test_rows_of_a_large_batch_equal_those_of_a_small_one(scenario):
    """70 rows run the parallel builds, their rows in chunks (``_jit.nchunk``), 3 rows the serial
    ones: the rows they share step for step bit for bit (the free span, the bookkeeping pass and
    the observation kernels take their scratch per chunk, not per row)."""
    small, large = (formation_env.make_vec_env(scenario, b, seed=7) for b in (3, 70))
    n = small.num_robots
    k = 3 * n
    so, lo = small.reset(), large.reset()
    rng = np.random.default_rng(2)
    for _ in range(40):
        np.testing.assert_array_equal(so, lo[:k])
        acts = rng.uniform(-1, 1, (large.num_envs, large.action_space.shape[0])).astype(np.float32)
        so, srew, sdone, _ = small.step(acts[:k])
        lo, lrew, ldone, _ = large.step(acts)
        np.testing.assert_array_equal(srew, lrew[:k])
        np.testing.assert_array_equal(sdone, ldone[:k])
    np.testing.assert_array_equal(small.core_state.h, large.core_state.h[:3])
    np.testing.assert_array_equal(small.core_state.mu, large.core_state.mu[:3])


def test_row_streams_do_not_depend_on_batch_size():
    a = formation_env.make_vec_env("swarm", 2, seed=9).reset()
    c = formation_env.make_vec_env("swarm", 5, seed=9).reset()
    np.testing.assert_array_equal(a, c[: a.shape[0]])


def test_bad_actions():
    venv = formation_env.make_vec_env("corridor", 2, seed=0)
    venv.reset()
    with pytest.raises(ActionError, match=r"expected shape \(8, 2\)"):
        venv.step(np.zeros((4, 2)))
    bad = np.zeros((8, 2))
    bad[5, 1] = np.nan
    with pytest.raises(ActionError, match=r"sub-env 5 \(env 1, robot_1\)"):
        venv.step(bad)


def test_sb3_vecenv_checks_and_ppo_runs():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    venv = VecMonitor(formation_env.make_vec_env("u_trap", 2, overrides={"episode.max_cycles": 20}))
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=48, n_epochs=1, seed=3, device="cpu")
    model.learn(96)
    act, _ = model.predict(venv.reset(), deterministic=True)
    assert act.shape == (6, 2)


def test_supersuit_conversion_path():
    ss = pytest.importorskip(
        "supersuit", reason="SuperSuit is an optional (dev) dependency of this path"
    )
    from stable_baselines3 import PPO

    env = formation_env.parallel_env("u_trap", max_cycles=20)
    venv = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=0, base_class="stable_baselines3"
    )
    obs = venv.reset()
    assert obs.shape[0] == 6
    model = PPO(
        "MlpPolicy", venv, n_steps=16, batch_size=48, n_epochs=1, device="cpu"
    )  # no seed=: see README
    model.learn(96)


@pytest.mark.parametrize("scenario", ["corridor", "paper_circle", "moving_goal", "towing_chain"])
def test_partial_reset_keeps_a_consistent_diagnosis(scenario):
    """Resetting a few rows re-diagnoses only those; the merged diagnosis equals a full one."""
    from formation_env.envs.core import FormationCore

    b = 64  # two reset rows of 64: re-diagnosed one by one and merged
    core = FormationCore(formation_env.load_config(scenario), b)
    rngs = [np.random.default_rng(s) for s in range(b)]
    state = core.initial_state(rngs)
    act = np.random.default_rng(0).uniform(-1, 1, (b, core.num_robots, core.action_dim))
    for _ in range(3):
        state, _ = core.step(state, act)
    rows = np.zeros(b, bool)
    rows[[1, 40]] = True
    state = core.reset(state, rows, rngs)
    h, mu, curv, diag = core._diagnose(state.law, state.goal, state.shift, state.stiffness)
    assert np.array_equal(h, state.h) and np.array_equal(mu, state.mu)
    assert np.array_equal(curv, state.local_curv)
    assert np.array_equal(diag.fields.grad, state.diag.fields.grad)
    assert np.array_equal(diag.fields.hess, state.diag.fields.hess)
    if diag.geometry is not None:
        m = diag.geometry.mask
        k = m.shape[2]
        assert np.array_equal(m, state.diag.geometry.mask[:, :, :k])
        assert not state.diag.geometry.mask[:, :, k:].any()
        assert np.array_equal(diag.geometry.distance[m], state.diag.geometry.distance[:, :, :k][m])


@pytest.mark.parametrize(
    "scenario, overrides, redraws",
    [
        ("paper_circle", {}, False),
        ("rigid_transport", {}, False),
        ("corridor", {}, False),
        ("u_trap", {}, False),
        ("swarm", {"robots.spawn.heading": "random", "robots.spawn.heading_jitter": 0.3}, False),
        ("towing_chain", {"robots.spawn.heading": 0.4, "robots.spawn.heading_jitter": 0.2}, False),
        # wide jitter: starts that overlap an obstacle or each other, so rows draw again
        ("paper_circle", {"robots.spawn.jitter": 2.0, "robots.spawn.center_jitter": [3.0, 3.0]}, True),
        ("rigid_transport", {"robots.spawn.jitter": 0.5, "robots.spawn.center_jitter": [2.0, 2.0]}, True),
        ("corridor", {"robots.spawn.jitter": 0.4, "robots.spawn.center_jitter": [1.0, 2.0]}, True),
    ],
)
def test_rows_reset_together_draw_what_they_draw_alone(scenario, overrides, redraws, monkeypatch):
    """A reset samples its rows' starts together (candidates projected and checked at once):
    each row's goal, start and heading, and its generator's state after, are those of the row
    sampled alone."""
    from formation_env.envs.core import FormationCore

    core = FormationCore(formation_env.load_config(scenario, overrides=overrides), 24)
    draws = []
    original = FormationCore._draw_spawn
    monkeypatch.setattr(
        FormationCore, "_draw_spawn", lambda self, rng: draws.append(1) or original(self, rng)
    )
    idx = np.arange(3, 24, 2)
    together = [np.random.default_rng(100 + b) for b in range(24)]
    pos, heading, goal = core._sample_rows(idx, together, None)
    if redraws:
        assert len(draws) > len(idx)  # some rows drew again: the redraw path ran
    for j, b in enumerate(idx):
        alone = np.random.default_rng(100 + b)
        p, h, g = core._sample_row(alone, None, int(b))
        assert np.array_equal(p, pos[j]) and np.array_equal(h, heading[j]) and np.array_equal(g, goal[j])
        assert alone.bit_generator.state == together[b].bit_generator.state


def test_rows_sharing_a_generator_reset_one_after_the_other():
    """Rows given the same generator draw in row order, as they always did."""
    from formation_env.envs.core import FormationCore

    core = FormationCore(formation_env.load_config("paper_circle"), 4)
    shared = np.random.default_rng(7)
    state = core.initial_state([shared] * 4)
    again = np.random.default_rng(7)
    for b in range(4):
        p, h, g = core._sample_row(again, None, b)
        assert np.array_equal(p, state.law.pos[b]) and np.array_equal(h, state.law.heading[b])
        assert np.array_equal(g, state.goal[b])


def test_observe_rows_equals_rows_of_observe():
    from formation_env.envs.core import FormationCore

    core = FormationCore(formation_env.load_config("moving_goal"), 6)
    state = core.initial_state([np.random.default_rng(s) for s in range(6)])
    state, _ = core.step(state, np.full((6, core.num_robots, core.action_dim), 0.3))
    idx = np.array([0, 4])
    assert np.array_equal(core.observe(state, idx), core.observe(state)[idx])
    lidar = FormationCore(formation_env.load_config("corridor", {"observation.lidar.rays": 8}), 2)
    assert not lidar.observes_rows
    with pytest.raises(formation_env.errors.FormationError, match="lidar"):
        lidar.observe(lidar.initial_state([np.random.default_rng(0)] * 2), idx[:1])


def test_one_row_resetting_in_a_large_batch():
    """A lone auto-reset row is re-diagnosed and re-observed alone; the result equals a full pass."""
    import dataclasses

    b = 64
    venv = formation_env.make_vec_env("corridor", b, seed=3, overrides={"episode.max_cycles": 50})
    venv.reset()
    acts = np.random.default_rng(2).uniform(-1, 1, (b * 4, 2)).astype(np.float32)
    venv.step(acts)
    steps = venv._state.steps.copy()
    steps[5] = 49  # row 5 reaches max_cycles at the next step
    venv._state = dataclasses.replace(venv._state, steps=steps)
    obs, _, dones, infos = venv.step(acts)
    assert dones.reshape(b, 4)[:, 0].tolist() == [k == 5 for k in range(b)]
    assert "terminal_observation" in infos[5 * 4]
    np.testing.assert_array_equal(obs, venv.core.observe(venv._state).reshape(b * 4, -1))
    st = venv._state
    h, mu, curv, _ = venv.core._diagnose(st.law, st.goal, st.shift, st.stiffness)
    assert np.array_equal(h, st.h) and np.array_equal(mu, st.mu) and np.array_equal(curv, st.local_curv)


def test_resets_that_find_no_clear_start_say_so_batched_or_alone(monkeypatch):
    """Where no candidate start is ever clear of the obstacles, the batched reset (three rows)
    and one env raise the same ConfigError naming ``robots.spawn`` after their 100 draws."""
    for b in (3, 1):
        venv = formation_env.make_vec_env("paper_circle", b, seed=0)
        sw = venv.core._spawn_world
        monkeypatch.setattr(sw, "clearance", lambda pos, t, check=True: np.full(pos.shape[:2], -1.0))
        with pytest.raises(ConfigError, match=r"robots\.spawn: no collision-free start found in 100 draws"):
            venv.reset()
