"""The PettingZoo parallel environment: one agent per robot (``robot_0 … robot_{N-1}``).

The API layer translates, it does not compute: dicts ⇄ arrays around the batched
:class:`~formation_env.envs.core.FormationCore` with B = 1, cached spaces, float32
observations, reward terms in ``infos``. Invalid actions raise
:class:`~formation_env.errors.ActionError` naming the agent, before anything changes.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from formation_env.config import LIMIT, ScenarioConfig, load_config
from formation_env.envs._seeding import check_seed
from formation_env.envs.core import FormationCore, StepOutput
from formation_env.errors import ActionError, ConfigError, EpisodeFinishedError

__all__ = [
    "RESET_OPTIONS",
    "FormationParallelEnv",
    "check_action_array",
    "check_reset_options",
    "parallel_env",
    "reward_terms",
]

RENDER_MODES = ("rgb_array", "human")

#: keys ``reset(options=...)`` understands (the SB3 VecEnv's ``set_options`` passes the same)
RESET_OPTIONS = ("goal",)


def check_reset_options(options: object, config: ScenarioConfig) -> np.ndarray | None:
    """Validate ``reset(options=...)``; returns the episode's goal point (2,) [m] or ``None``.

    Unknown keys are ignored with a warning (the ecosystem's convention); a bad value of a
    known key raises :class:`~formation_env.errors.ConfigError` naming it.

    ``options["goal"]``: the goal point (x, y) [m] of the new episode, instead of the config's
    ``goal.point`` or a draw from ``goal.region`` (the spawn is the one the seed gives anyway).
    Point and region goals with the straight-line progress metric only: a path goal moves by
    itself and a geodesic progress field is computed once for the config's goal.
    """
    if options is None:
        return None
    if not isinstance(options, Mapping):
        raise ConfigError(f"reset options: expected a dict (or None), got {type(options).__name__}")
    unknown = sorted(str(k) for k in options if k not in RESET_OPTIONS)
    if unknown:
        # warned, not refused: Gymnasium and PettingZoo let an env ignore options it does not
        # know (pettingzoo.test.parallel_api_test passes one), so wrappers may forward theirs
        import warnings

        warnings.warn(
            f"reset options: ignoring unknown key(s) {unknown}; this env understands "
            f"{list(RESET_OPTIONS)}",
            UserWarning,
            stacklevel=3,
        )
    if options.get("goal") is None:
        return None
    if config.goal.type == "path":
        raise ConfigError(
            f"reset options.goal: scenario {config.name!r} has a path goal (goal.type: path), "
            "which moves by itself; a goal point applies to point and region goals"
        )
    if config.reward.progress_metric == "geodesic":
        raise ConfigError(
            f"reset options.goal: scenario {config.name!r} measures progress along a geodesic "
            "field built once for goal.point (reward.progress_metric: geodesic); "
            "a per-episode goal needs progress_metric: straight"
        )
    try:
        goal = np.asarray(options["goal"], dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(
            f"reset options.goal: expected two numbers (x, y) [m], got {options['goal']!r}"
        ) from None
    if goal.shape != (2,) or not np.all(np.isfinite(goal)) or np.any(np.abs(goal) > LIMIT):
        raise ConfigError(
            f"reset options.goal: expected two finite numbers (x, y) within ±{LIMIT:g} m, "
            f"got {options['goal']!r}"
        )
    return goal


def reward_terms(info: Mapping[str, Any]) -> dict[str, float]:
    """The weighted reward terms of one agent's info, by name (``info["reward_progress"]`` → ``"progress"``)."""
    return {k[len("reward_") :]: v for k, v in info.items() if k.startswith("reward_")}


#: the infos' keys after the reward terms, in order (:meth:`FormationParallelEnv._infos`)
_INFO_KEYS = (
    "holonomic_residual", "velocity_residual", "clearance", "collisions", "crushed", "saturation",
    "formation_error", "success",
)  # fmt: skip


@functools.lru_cache(maxsize=8)
def _info_keys(terms: tuple[str, ...]) -> tuple[str, ...]:
    """Every key of a robot's infos: ``reward_<term>`` per reward term, then :data:`_INFO_KEYS`
    (made once per term list)."""
    return tuple(f"reward_{k}" for k in terms) + _INFO_KEYS


def _neutral(value: Any) -> Any:
    """``value`` with every array zeroed (False, 0, 0.0), dicts and dataclasses walked."""
    if isinstance(value, np.ndarray):
        return np.zeros_like(value)
    if isinstance(value, dict):
        return {k: _neutral(v) for k, v in value.items()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.replace(
            value, **{f.name: _neutral(getattr(value, f.name)) for f in dataclasses.fields(value)}
        )
    return value


def check_action_array(agent: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """Validate one agent's action: a finite real array of ``shape`` (errors name the agent)."""
    try:
        arr = np.asarray(value)
    except Exception as exc:  # ragged lists and the like
        raise ActionError(f"{agent}: action is not an array ({exc})") from None
    if arr.dtype == bool or not (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    ):
        raise ActionError(
            f"{agent}: action dtype must be a real number type (float32 expected), got {arr.dtype}"
        )
    if arr.shape != shape:
        raise ActionError(f"{agent}: action shape must be {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ActionError(f"{agent}: action holds NaN or infinite values: {arr.tolist()}")
    return arr.astype(np.float64)


class FormationParallelEnv(ParallelEnv):
    """PettingZoo ``ParallelEnv`` over one formation scenario.

    Observations, actions and rewards are documented in the README (per control mode).
    Finite actions outside ``[-1, 1]`` are clipped to the Box.
    """

    metadata = {
        "name": "formation_v0",
        "render_modes": list(RENDER_MODES),
        "is_parallelizable": True,
        "render_fps": 20,
    }

    def __init__(
        self,
        config: ScenarioConfig,
        *,
        render_mode: str | None = None,
        max_cycles: int | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ConfigError(
                f"render_mode: expected one of {list(RENDER_MODES)} or None, got {render_mode!r}"
            )
        if max_cycles is not None:
            if (
                isinstance(max_cycles, bool)
                or not isinstance(max_cycles, int | np.integer)
                or max_cycles < 1
            ):
                raise ConfigError(f"max_cycles: expected a positive integer, got {max_cycles!r}")
            config = load_config(config, {"episode.max_cycles": int(max_cycles)})
        self.config = config
        self.core = FormationCore(config, 1)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": config.render.fps}
        n = self.core.num_robots
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        c = np.float32(config.observation.clip)
        obs_space = spaces.Box(-c, c, (self.core.obs_dim,), np.float32)
        act_space = spaces.Box(-1.0, 1.0, (self.core.action_dim,), np.float32)
        self._obs_spaces = {a: obs_space for a in self.possible_agents}
        self._act_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = spaces.Box(-c, c, (self.core.state_dim,), np.float32)
        self._rng = np.random.default_rng()
        self._state = None
        self._finished = False
        self._renderer: Any = None
        #: options of the renderer (``attach_renderer``), kept to rebuild it after unpickling
        self._renderer_options: dict[str, Any] = {}
        self._neutral_output: StepOutput | None = None
        self._last: dict[str, Any] = {}

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_spaces[agent]

    @property
    def num_agents(self) -> int:
        return len(self.agents)

    @property
    def max_num_agents(self) -> int:
        return len(self.possible_agents)

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``options`` as :func:`check_reset_options` (``{"goal": (x, y)}``).

        Reset infos carry the keys of step infos with neutral values (zeros, ``False``; no step
        has happened yet), built by the same code, so wrappers that take their info layout from
        ``reset`` (TorchRL's ``PettingZooWrapper``) keep every key.
        """
        seed = check_seed(seed)
        goal = check_reset_options(options, self.config)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        goals = None if goal is None else {0: goal}
        if self._state is None:
            self._state = self.core.initial_state([self._rng], goals)
        else:
            self._state = self.core.reset(self._state, np.ones(1, bool), [self._rng], goals)
        self.agents = list(self.possible_agents)
        self._finished = False
        self._last = {}
        if self._renderer is not None:
            self._renderer.reset()
        obs = self.core.observe(self._state)[0]
        infos = self._infos(self._neutral(), self.agents, list(range(len(self.agents))))
        if self.render_mode == "human":
            self.render()
        return {a: obs[i] for i, a in enumerate(self.agents)}, infos

    def _actions_array(self, actions: Mapping[str, Any]) -> np.ndarray:
        if self._state is None:
            raise EpisodeFinishedError("step: call reset() before the first step")
        if self._finished:
            raise EpisodeFinishedError(
                "step: the episode has ended (all agents are done); call reset() first"
            )
        if type(actions) is not dict and not isinstance(actions, Mapping):
            raise ActionError(
                f"step: expected a dict of agent name -> action, got {type(actions).__name__}"
            )
        if actions.keys() != self._live_keys():  # not one action per live agent: say which
            unknown = [a for a in actions if a not in self._index]
            if unknown:
                raise ActionError(
                    f"step: unknown agent(s) {unknown}; agents are {self.possible_agents}"
                )
            missing = [a for a in self.agents if a not in actions]
            if missing:
                raise ActionError(f"step: no action for live agent(s) {missing}")
        shape = (self.core.action_dim,)
        vals = [actions[a] for a in self.agents]
        if len(vals) == len(self._index) and all(
            type(v) is np.ndarray and v.dtype.kind == "f" and v.shape == shape for v in vals
        ):  # the common case: every agent (in index order), float arrays of the right shape
            arr = np.array(vals, dtype=np.float64)[None]
        else:
            arr = np.zeros((1, self.core.num_robots, self.core.action_dim))
            for a, v in zip(self.agents, vals):
                arr[0, self._index[a]] = check_action_array(a, v, shape)
        # finiteness at once: NaN and ±inf reach the sum (so may a huge finite overflow)
        if not math.isfinite(sum(arr.ravel().tolist())):
            for a in self.agents:  # raises, naming the first agent with a bad action
                check_action_array(a, actions[a], shape)
        return arr

    def _live_keys(self):
        """The agents that must act this step, as a set-like view (compared with the actions' keys)."""
        return self._index.keys() if len(self.agents) == len(self._index) else set(self.agents)

    def step(self, actions: Mapping[str, Any]):
        arr = self._actions_array(actions)  # validate everything before the state changes
        self._state, out = self.core.step(self._state, arr)
        obs = self.core.observe(self._state)[0]
        term = bool(out.terminated[0])
        trunc = bool(out.truncated[0])
        agents = self.agents
        index = [self._index[a] for a in agents]
        if agents == self.possible_agents:  # every agent, in order (always, during an episode)
            observations = dict(zip(agents, obs))
        else:
            observations = {a: obs[i] for a, i in zip(agents, index)}
        reward = out.reward[0].tolist()
        rewards = {a: reward[i] for a, i in zip(agents, index)}
        terminations = dict.fromkeys(agents, term)
        truncations = dict.fromkeys(agents, trunc)
        infos = self._infos(out, agents, index)
        self._last = {"out": out, "actions": arr}
        if term or trunc:
            self.agents = []
            self._finished = True
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _neutral(self) -> StepOutput:
        """A :class:`StepOutput` shaped like a real one with every value zero (cached per env).

        Reset infos are :meth:`_infos` of this, so they carry every key step infos carry,
        including keys added to :meth:`_infos` later. Made from one throw-away zero-action step
        of the fresh state (``core.step`` is pure: nothing changes).
        """
        if self._neutral_output is None:
            zero = np.zeros((1, self.core.num_robots, self.core.action_dim))
            _, out = self.core.step(self._state, zero)
            self._neutral_output = _neutral(out)
        return self._neutral_output

    def _infos(self, out, agents: list[str], index: list[int]) -> dict[str, dict[str, Any]]:
        """Per-agent infos, read from ``out`` with one conversion per array (step and reset infos).

        Flat: every value a number or a bool (TorchRL makes one tensor per key and cannot take
        a nested dict); the reward terms are ``reward_<term>`` (:func:`reward_terms` collects them).
        """
        keys = _info_keys(tuple(out.terms))
        n = out.collisions.shape[1]
        crush = [False] * n if out.crushed is None else out.crushed[0].tolist()
        # one list per key (one conversion per array), then one tuple per robot by zip(*columns)
        columns = [v[0].tolist() for v in out.terms.values()]
        columns += (
            [float(out.holonomic_residual[0])] * n,
            [float(out.velocity_residual[0])] * n,
            out.clearance[0].tolist(),
            out.collisions[0].tolist(),  # Python ints
            crush,
            out.saturation[0].tolist(),
            out.formation_error[0].tolist(),
            [bool(self._state.success[0])] * n,
        )
        rows = list(zip(*columns))
        return {a: dict(zip(keys, rows[i])) for a, i in zip(agents, index)}

    # ------------------------------------------------------------------ extras
    def state(self) -> np.ndarray:
        if self._state is None:
            raise EpisodeFinishedError("state: call reset() first")
        return self.core.global_state(self._state)[0]

    @property
    def core_state(self):
        """The current batched :class:`~formation_env.envs.core.CoreState` (B = 1)."""
        return self._state

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            import gymnasium

            gymnasium.logger.warn(
                "render() called without a render_mode; pass render_mode='rgb_array' or 'human'"
            )
            return None
        if self._state is None:
            raise EpisodeFinishedError("render: call reset() first")
        if self._renderer is None:  # built on demand: first render, and again after unpickling
            from formation_env.render import Renderer

            self._renderer = Renderer(self.core, mode=self.render_mode, **self._renderer_options)
        return self._renderer.render(self._state, self._last)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        # the renderer holds pygame surfaces (and a window): not picklable, and rebuilt on demand
        # by the next render() with the same options; trails start afresh
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state


def parallel_env(
    scenario: str | Path | Mapping[str, Any] | ScenarioConfig = "paper_circle",
    *,
    render_mode: str | None = None,
    max_cycles: int | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> FormationParallelEnv:
    """A PettingZoo parallel env for ``scenario`` (a name in ``configs/``, a YAML path, or a dict)."""
    return FormationParallelEnv(
        load_config(scenario, overrides), render_mode=render_mode, max_cycles=max_cycles
    )
