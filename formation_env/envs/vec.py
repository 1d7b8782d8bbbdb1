"""A batched stable-baselines3 ``VecEnv``: B envs × N robots as B·N sub-envs with a shared policy.

The whole batch runs as one :class:`~formation_env.envs.core.FormationCore` of batch size B —
one law step, one world query per step for all B envs, no per-env Python loop in the law.
Sub-env ``b * N + i`` is robot i of env b. All robots of an env finish together; a finished
env is reset automatically and its robots' infos carry ``terminal_observation`` and
``TimeLimit.truncated`` (SB3's conventions).

Per-step diagnostics (residuals, clearances, collisions, formation errors) are arrays in
``last_output`` rather than per-sub-env info dicts.

Seeding: ``seed(s)`` (or ``make_vec_env(..., seed=s)``) makes env b draw its episodes from
``np.random.default_rng(s + b)``, exactly as ``parallel_env(...).reset(seed=s + b)`` followed by
plain ``reset()`` calls does, so row b of the VecEnv reproduces that PettingZoo env step for step.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from formation_env.config import ScenarioConfig, load_config
from formation_env.envs._seeding import check_seed
from formation_env.envs.core import FormationCore
from formation_env.errors import ActionError, ConfigError

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "formation_env.make_vec_env needs stable-baselines3: pip install 'formation_env[train]'"
    ) from exc

__all__ = ["FormationVecEnv", "make_vec_env"]


class FormationVecEnv(VecEnv):
    """SB3 ``VecEnv`` over ``num_envs`` copies of a scenario, one sub-env per robot."""

    def __init__(self, config: ScenarioConfig, num_envs: int, *, seed: int | None = None) -> None:
        seed = check_seed(seed)  # before the (costly) core is built
        self.core = FormationCore(config, num_envs)
        self.config = config
        self.batch = self.core.num_envs
        self.num_robots = self.core.num_robots
        c = np.float32(config.observation.clip)
        obs_space = spaces.Box(-c, c, (self.core.obs_dim,), np.float32)
        act_space = spaces.Box(-1.0, 1.0, (self.core.action_dim,), np.float32)
        self.render_mode = None
        super().__init__(self.batch * self.num_robots, obs_space, act_space)
        self._row_seeds: list[int | None] = [None] * self.batch
        if seed is not None:
            self.seed(seed)
        self._rngs: list[np.random.Generator] = [np.random.default_rng() for _ in range(self.batch)]
        self._state = None
        self._actions: np.ndarray | None = None
        #: the batched :class:`~formation_env.envs.core.StepOutput` of the last step (rewards, residuals,
        #: clearances, collisions, formation errors as (B, N) or (B,) arrays)
        self.last_output = None
        self.last_success: np.ndarray | None = None

    # ------------------------------------------------------------------ seeding / reset
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        seed = check_seed(seed)
        if seed is None:
            seed = int(np.random.default_rng().integers(0, np.iinfo(np.uint32).max))
        self._row_seeds = [int(seed) + b for b in range(self.batch)]
        return [s for s in self._row_seeds for _ in range(self.num_robots)]

    def reset(self) -> np.ndarray:
        for b, s in enumerate(self._row_seeds):
            if s is not None or self._state is None:
                self._rngs[b] = np.random.default_rng(s)
        self._row_seeds = [None] * self.batch
        if self._state is None:
            self._state = self.core.initial_state(self._rngs)
        else:
            self._state = self.core.reset(self._state, np.ones(self.batch, bool), self._rngs)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._flat_obs()

    def _flat_obs(self) -> np.ndarray:
        return self.core.observe(self._state).reshape(self.num_envs, -1)

    # ------------------------------------------------------------------ stepping
    def step_async(self, actions: np.ndarray) -> None:
        arr = np.asarray(actions)
        want = (self.num_envs, self.core.action_dim)
        if arr.shape != want:
            raise ActionError(
                f"actions: expected shape {want} (num_envs · robots, action_dim), got {arr.shape}"
            )
        if (
            not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer))
            or arr.dtype == bool
        ):
            raise ActionError(f"actions: dtype must be a real number type, got {arr.dtype}")
        if not np.all(np.isfinite(arr)):
            bad = int(np.argwhere(~np.isfinite(arr))[0][0])
            raise ActionError(
                f"actions: NaN or infinite action for sub-env {bad} (env {bad // self.num_robots}, "
                f"robot_{bad % self.num_robots})"
            )
        self._actions = arr.astype(np.float64).reshape(self.batch, self.num_robots, -1)

    def step_wait(self):
        if self._state is None:
            raise ActionError("step: call reset() before the first step")
        if self._actions is None:
            raise ActionError("step_wait: call step_async(actions) first")
        self._state, out = self.core.step(self._state, self._actions)
        self._actions = None
        n = self.num_robots
        done_rows = out.terminated | out.truncated
        obs = self.core.observe(self._state)
        rewards = out.reward.reshape(-1).astype(np.float32)
        dones = np.repeat(done_rows, n)
        # per-step diagnostics stay in arrays (``last_output``): 4·B dicts of floats per step would
        # cost more than the law; SB3 needs only the episode-end keys
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for b in np.flatnonzero(done_rows):
            trunc = bool(out.truncated[b] and not out.terminated[b])
            for i in range(n):
                infos[b * n + i].update(
                    terminal_observation=obs[b, i].copy(),
                    **{"TimeLimit.truncated": trunc},
                    success=bool(self._state.success[b]),
                    episode_return=float(self._state.episode_return[b]),
                    episode_length=int(self._state.steps[b]),
                )
        self.last_output = out
        self.last_success = self._state.success.copy()
        if np.any(done_rows):
            self._state = self.core.reset(self._state, done_rows, self._rngs)
            idx = np.flatnonzero(done_rows)
            if self.core.observes_rows and idx.size * 4 <= self.batch:
                obs[idx] = self.core.observe(self._state, idx)  # the other rows are unchanged
            else:
                obs = self.core.observe(self._state)
        return obs.reshape(self.num_envs, -1), rewards, dones, infos

    # ------------------------------------------------------------------ VecEnv plumbing
    def close(self) -> None:
        self._state = None

    def _targets(self, indices) -> list[int]:
        return list(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        if attr_name == "render_mode":
            return [None for _ in self._targets(indices)]
        if not hasattr(self, attr_name):
            raise AttributeError(f"FormationVecEnv has no attribute {attr_name!r}")
        value = getattr(self, attr_name)
        return [value for _ in self._targets(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices=None, **method_kwargs
    ) -> list[Any]:
        fn = getattr(self, method_name)
        return [fn(*method_args, **method_kwargs) for _ in self._targets(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._targets(indices)]

    @property
    def core_state(self):
        """The current :class:`~formation_env.envs.core.CoreState` (B envs)."""
        return self._state


def make_vec_env(
    scenario: str | Path | Mapping[str, Any] | ScenarioConfig,
    num_envs: int,
    *,
    seed: int | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> FormationVecEnv:
    """An SB3 VecEnv of ``num_envs`` batched copies of ``scenario`` (``num_envs · N`` robot sub-envs)."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
        raise ConfigError(f"num_envs: expected a positive integer, got {num_envs!r}")
    seed = check_seed(seed)
    return FormationVecEnv(load_config(scenario, overrides), int(num_envs), seed=seed)
