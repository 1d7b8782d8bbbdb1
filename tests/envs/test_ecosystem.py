"""What the wider ecosystem relies on: reset infos, registration, SB3's VecEnv contract, pickling,
and the layering of the renderer (TorchRL and RLlib themselves: tests/agents/test_rllib.py,
tests/envs/test_torchrl.py, which need the optional packages)."""

from __future__ import annotations

import ast
import pickle
from pathlib import Path

import cloudpickle
import gymnasium
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec

import formation_env
from formation_env.envs.parallel import FormationParallelEnv, reward_terms
from formation_env.envs.vec import SubEnvError
from formation_env.errors import ConfigError
from formation_env.render import attach_renderer

SCENARIOS = formation_env.list_scenarios()


def _zeros(env):
    return {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents}


def _random(env, rng):
    return {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents}


# ----------------------------------------------------------------------------- reset infos


@pytest.mark.parametrize("name", SCENARIOS)
def test_reset_infos_carry_the_step_info_keys_with_neutral_values(name):
    env = formation_env.parallel_env(name)
    _, reset_infos = env.reset(seed=0)
    _, _, _, _, step_infos = env.step(_zeros(env))
    for a in env.possible_agents:
        r, s = reset_infos[a], step_infos[a]
        assert set(r) == set(s)
        for k, v in r.items():
            assert type(v) is type(s[k]), k  # same types: TorchRL builds its spec from these
        assert set(reward_terms(r)) == set(reward_terms(s)) and len(reward_terms(r)) == 6
        assert all(v == 0.0 for v in reward_terms(r).values())
        assert r["collisions"] == 0 and r["success"] is False and r["clearance"] == 0.0


def test_keys_added_to_step_infos_appear_in_reset_infos():
    class WithExtra(FormationParallelEnv):
        def _infos(self, out, agents, index):
            infos = super()._infos(out, agents, index)
            crushed = out.collisions[0] > 0  # a later key read from the step output
            for a, i in zip(agents, index):
                infos[a]["crushed"] = bool(crushed[i])
            return infos

    env = WithExtra(formation_env.load_config("corridor"))
    _, infos = env.reset(seed=0)
    assert all(infos[a]["crushed"] is False for a in env.possible_agents)


def test_the_neutral_step_leaves_the_episode_alone():
    """Reset infos come from one throw-away step of the fresh state: the episode must not see it."""
    from formation_env.envs.core import FormationCore

    core = FormationCore(formation_env.load_config("corridor"), 1)
    state = core.initial_state([np.random.default_rng(9)])
    env = formation_env.parallel_env("corridor")
    obs, _ = env.reset(seed=9)
    np.testing.assert_array_equal(
        np.stack([obs[a] for a in env.possible_agents]), core.observe(state)[0]
    )
    rng = np.random.default_rng(1)
    for _ in range(20):
        acts = _random(env, rng)
        obs = env.step(acts)[0]
        state, _ = core.step(
            state, np.stack([acts[a] for a in env.possible_agents])[None].astype(float)
        )
    np.testing.assert_array_equal(
        np.stack([obs[a] for a in env.possible_agents]), core.observe(state)[0]
    )


def test_gymnasium_reset_info_has_the_step_info_keys():
    env = gymnasium.make("formation_env/corridor-v0")
    _, info0 = env.reset(seed=0)
    _, _, _, _, info1 = env.step(env.action_space.sample())
    assert set(info0) == set(info1) and set(info0["agents"]["robot_0"]) == set(
        info1["agents"]["robot_0"]
    )


# ----------------------------------------------------------------------------- reset options


def test_reset_option_goal_keeps_the_seeds_spawn():
    env = formation_env.parallel_env("corridor")
    env.reset(seed=2)
    pos1 = env.core_state.law.pos.copy()
    env.reset(seed=2, options={"goal": (1.5, 0.25)})
    np.testing.assert_array_equal(env.core_state.goal[0], [1.5, 0.25])
    np.testing.assert_array_equal(env.core_state.law.pos, pos1)
    env.reset(seed=2)  # options hold for one episode
    assert not np.array_equal(env.core_state.goal[0], [1.5, 0.25])


def test_reset_options_are_checked():
    env = formation_env.parallel_env("corridor")
    with pytest.warns(UserWarning, match=r"ignoring unknown key\(s\) \['goals'\]"):
        env.reset(options={"goals": (0, 0)})
    with pytest.raises(ConfigError, match=r"options\.goal"):
        env.reset(options={"goal": (np.nan, 0.0)})
    with pytest.raises(ConfigError, match=r"options\.goal"):
        env.reset(options={"goal": (1.0, 2.0, 3.0)})
    with pytest.raises(ConfigError, match="path goal"):
        formation_env.parallel_env("moving_goal").reset(options={"goal": (0.0, 0.0)})
    env.reset(options={})  # empty options are fine


# ----------------------------------------------------------------------------- registration


@pytest.mark.parametrize("name", SCENARIOS)
def test_spec_has_a_string_entry_point_and_round_trips_through_json(name):
    spec = gymnasium.spec(f"formation_env/{name}-v0")
    assert isinstance(spec.entry_point, str) and ":" in spec.entry_point
    assert spec.max_episode_steps == formation_env.load_config(name).episode.max_cycles
    again = EnvSpec.from_json(spec.to_json())
    assert again == spec
    env = again.make()
    assert isinstance(env.unwrapped, formation_env.CentralizedFormationEnv)
    env.close()


def test_time_limit_agrees_with_the_env():
    env = gymnasium.make("formation_env/paper_circle-v0")
    assert isinstance(env, gymnasium.wrappers.TimeLimit)
    short = gymnasium.make("formation_env/paper_circle-v0", max_cycles=7)  # the env's own limit
    short.reset(seed=0)
    flags = [short.step(np.zeros(short.action_space.shape, np.float32))[2:4] for _ in range(7)]
    assert flags[:6] == [(False, False)] * 6 and flags[6] == (False, True)


# ----------------------------------------------------------------------------- SB3 VecEnv contract


def _row_obs(name, seeds_then_resets):
    """Observations (N, obs) of a PettingZoo env after reset(seed=s) and then plain resets."""
    env = formation_env.parallel_env(name)
    obs = None
    for s in seeds_then_resets:
        obs, _ = env.reset(seed=s)
    return np.stack([obs[a] for a in env.possible_agents])


def test_env_method_seed_reseeds_only_the_named_robots_rows():
    venv = formation_env.make_vec_env("corridor", 3, seed=0)
    n = venv.num_robots
    venv.reset()
    out = venv.env_method("seed", 5, indices=[n + 1])  # robot 1 of row 1
    assert out == [5]
    obs = venv.reset().reshape(3, n, -1)
    np.testing.assert_array_equal(obs[1], _row_obs("corridor", [5]))
    np.testing.assert_array_equal(obs[0], _row_obs("corridor", [0, None]))  # its own stream
    np.testing.assert_array_equal(obs[2], _row_obs("corridor", [2, None]))


def test_env_method_reset_acts_on_whole_rows_only():
    venv = formation_env.make_vec_env("corridor", 2, seed=0)
    n = venv.num_robots
    venv.reset()
    for _ in range(3):
        venv.step(np.zeros((venv.num_envs, venv.core.action_dim), np.float32))
    res = venv.env_method("reset", seed=11, indices=list(range(n)))  # all robots of row 0
    assert len(res) == n
    np.testing.assert_array_equal(np.stack([o for o, _ in res]), _row_obs("corridor", [11]))
    assert venv.core_state.steps.tolist() == [0, 3]  # row 1 goes on
    with pytest.raises(SubEnvError, match=r"row 1.*not among the indices"):
        venv.env_method("reset", indices=[n, n + 1])
    with pytest.raises(SubEnvError, match="out of range"):
        venv.env_method("reset", indices=[2 * n])
    with pytest.raises(AttributeError, match="has the methods"):
        venv.env_method("close", indices=[0])


def test_get_attr_and_set_attr_honour_indices():
    venv = formation_env.make_vec_env("corridor", 2, seed=0)
    n = venv.num_robots
    assert venv.get_attr("row", indices=[0, n + 2]) == [0, 1]
    assert venv.get_attr("agent", indices=[n + 2]) == ["robot_2"]
    assert venv.get_attr("render_mode", indices=[1, 2]) == [None, None]
    with pytest.raises(SubEnvError, match="share one batched env"):
        venv.set_attr("curriculum_level", 3, indices=[0])
    assert not hasattr(venv, "curriculum_level")
    venv.set_attr("curriculum_level", 3)
    assert venv.get_attr("curriculum_level", indices=[5]) == [3]
    venv.set_attr("curriculum_level", 4, indices=list(range(venv.num_envs)))
    assert venv.curriculum_level == 4


def test_set_options_applies_at_the_next_reset_then_clears():
    venv = formation_env.make_vec_env("corridor", 2, seed=0)
    n = venv.num_robots
    venv.reset()
    pos_before = formation_env.make_vec_env("corridor", 2, seed=0)
    pos_before.reset()
    pos_before.reset()
    venv.set_options({"goal": (1.0, 0.0)})
    assert not np.array_equal(venv.core_state.goal[0], [1.0, 0.0])  # not before the reset
    venv.reset()
    np.testing.assert_array_equal(venv.core_state.goal, [[1.0, 0.0], [1.0, 0.0]])
    np.testing.assert_array_equal(venv.core_state.law.pos, pos_before.core_state.law.pos)
    venv.set_options([{"goal": (1.0, 0.5)}] * n + [{}] * n)  # row 0 gets a goal, row 1 none
    venv.reset()
    np.testing.assert_array_equal(venv.core_state.goal[0], [1.0, 0.5])
    default_goal = formation_env.load_config("corridor").goal.point
    np.testing.assert_array_equal(venv.core_state.goal[1], default_goal)
    venv.reset()
    np.testing.assert_array_equal(venv.core_state.goal[0], default_goal)  # cleared
    with pytest.raises(SubEnvError, match="row 0"):
        venv.set_options([{"goal": (1.0, 0.5)}] + [{}] * (2 * n - 1))
    with pytest.raises(SubEnvError, match=f"list of {2 * n}"):
        venv.set_options([{}])
    with pytest.warns(UserWarning, match="unknown key"):
        venv.set_options({"gaol": (0, 0)})


def test_get_images_gives_the_rows_frame_per_sub_env():
    venv = formation_env.make_vec_env("corridor", 2, seed=0, render_mode="rgb_array")
    n = venv.num_robots
    venv.reset()
    venv.step(np.zeros((venv.num_envs, venv.core.action_dim), np.float32))
    images = venv.get_images()
    assert len(images) == venv.num_envs
    assert all(images[k] is images[0] for k in range(n))
    assert all(images[n + k] is images[n] for k in range(n))
    assert images[0].shape == (384, 768, 3) and images[0].dtype == np.uint8
    assert not np.array_equal(images[0], images[n])  # rows seeded 0 and 1 differ
    # the row's frame is the PettingZoo env's frame of the same episode
    par = formation_env.parallel_env("corridor", render_mode="rgb_array")
    par.reset(seed=1)
    par.step(_zeros(par))
    np.testing.assert_array_equal(images[n], par.render())
    np.testing.assert_array_equal(venv.env_method("render", indices=[n])[0], images[n])


def test_get_images_without_render_mode_warns():
    venv = formation_env.make_vec_env("corridor", 1, seed=0)
    venv.reset()
    with pytest.warns(UserWarning, match="render_mode='rgb_array'"):
        assert venv.get_images() == [None] * venv.num_envs
    with pytest.raises(ConfigError, match="render_mode"):
        formation_env.make_vec_env("corridor", 1, render_mode="human")


def test_vec_video_recorder_records_a_video(tmp_path):
    pytest.importorskip("moviepy", reason="SB3's VecVideoRecorder writes through moviepy")
    import imageio.v3 as iio
    from stable_baselines3.common.vec_env import VecVideoRecorder

    venv = formation_env.make_vec_env("paper_circle", 2, seed=0, render_mode="rgb_array")
    rec = VecVideoRecorder(venv, str(tmp_path), lambda step: step == 0, video_length=6)
    rec.reset()
    h, w = venv.get_images()[0].shape[:2]
    for _ in range(8):
        rec.step(np.zeros((venv.num_envs, venv.core.action_dim), np.float32))
    rec.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1
    frames = iio.imread(videos[0])
    assert frames.shape[0] >= 6 and frames.shape[-1] == 3
    # 2 rows × 3 robots = 6 sub-env frames, tiled by SB3 three high and two wide
    assert frames.shape[1:3] == (3 * h, 2 * w)


# ----------------------------------------------------------------------------- pickling


@pytest.mark.parametrize("mode", ["rgb_array", "human"])
@pytest.mark.parametrize(
    "dumps,loads", [(pickle.dumps, pickle.loads), (cloudpickle.dumps, cloudpickle.loads)]
)
def test_pickle_after_render_mid_episode_gives_a_bit_identical_next_step(
    mode, dumps, loads, recwarn
):
    env = formation_env.parallel_env("corridor", render_mode=mode)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        env.step(_random(env, rng))
    env.render()
    copy = loads(dumps(env))
    act = _random(env, rng)
    a = env.step(act)
    b = copy.step(act)
    for k in a[0]:
        assert np.array_equal(a[0][k], b[0][k])
        assert a[1][k] == b[1][k] and a[4][k] == b[4][k]
    assert (copy.render() is None) == (mode == "human")  # the renderer is rebuilt on demand
    copy.close()
    env.close()


def test_pickle_keeps_the_attached_renderers_options():
    env = formation_env.parallel_env("corridor", render_mode="rgb_array")
    env.reset(seed=0)
    attach_renderer(env, size=(200, 100), overlays="none")
    assert env.render().shape == (100, 200, 3)
    copy = pickle.loads(pickle.dumps(env))
    assert copy.render().shape == (100, 200, 3)


def test_gymnasium_env_and_vec_env_pickle_after_render():
    env = gymnasium.make("formation_env/corridor-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    copy = pickle.loads(pickle.dumps(env))
    act = np.full(env.action_space.shape, 0.2, np.float32)
    np.testing.assert_array_equal(env.step(act)[0], copy.step(act)[0])
    venv = formation_env.make_vec_env("corridor", 2, seed=0, render_mode="rgb_array")
    venv.reset()
    venv.get_images()
    vcopy = cloudpickle.loads(cloudpickle.dumps(venv))
    acts = np.full((venv.num_envs, venv.core.action_dim), 0.1, np.float32)
    np.testing.assert_array_equal(venv.step(acts)[0], vcopy.step(acts)[0])
    assert len(vcopy.get_images()) == venv.num_envs


# ----------------------------------------------------------------------------- layering


def test_the_renderer_imports_nothing_from_the_envs():
    """Layers import downward: render/ sits above envs/ and must not import them (a cycle)."""
    render_dir = Path(formation_env.__file__).parent / "render"
    offenders = []
    for path in sorted(render_dir.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            offenders += [f"{path.name}: {m}" for m in names if m.startswith("formation_env.envs")]
    assert offenders == []
