"""A batched stable-baselines3 ``VecEnv``: B envs × N robots as B·N sub-envs with a shared policy.

The whole batch runs as one :class:`~formation_env.envs.core.FormationCore` of batch size B —
one law step, one world query per step for all B envs, no per-env Python loop in the law.
Sub-env ``b * N + i`` is robot i of env b. All robots of an env finish together; a finished
env is reset automatically and its robots' infos carry ``terminal_observation`` and
``TimeLimit.truncated`` (SB3's conventions), and ``terminal_state``, the row's global state
(``parallel_env(...).state()``) at the end, for centralised critics.

Per-step diagnostics (residuals, clearances, collisions, formation errors) are arrays in
``last_output`` rather than per-sub-env info dicts.

Seeding: ``seed(s)`` (or ``make_vec_env(..., seed=s)``) makes env b draw its episodes from
``np.random.default_rng(s + b)``, exactly as ``parallel_env(...).reset(seed=s + b)`` followed by
plain ``reset()`` calls does, so row b of the VecEnv reproduces that PettingZoo env step for step.

Per-sub-env calls (SB3's ``indices``): a sub-env is one robot of one batch row, and the robots
of a row share one episode. So a call on sub-env ``b * N + i`` acts on row b:

* ``env_method("seed", s, indices=...)`` — each named robot's row starts its next episode from
  ``np.random.default_rng(s)`` (as ``parallel_env(...).reset(seed=s)``), at the next reset;
* ``env_method("reset", seed=None, options=None, indices=...)`` — resets the named rows now and
  returns ``(observation, info)`` per named sub-env; it must name every robot of each row it
  touches (resetting some robots of an episode but not the others means nothing:
  :class:`SubEnvError`);
* ``env_method("render", indices=...)`` — the row's frame; ``env_method("state", ...)`` — the
  row's global state (``parallel_env(...).state()``);
* ``get_attr(name, indices)`` — one value per named sub-env: the batch's attribute (they share
  it), or the sub-env's own ``row`` / ``agent`` (``"robot_i"``);
* ``set_attr(name, value, indices)`` — attributes are the batch's, so only all sub-envs at once
  (``indices=None`` or every index); a subset raises :class:`SubEnvError`;
* ``set_options(options)`` — reset options (``{"goal": (x, y)}``, see
  :func:`~formation_env.envs.parallel.check_reset_options`) for the next ``reset()``, one dict
  for all or a list with one per sub-env, the same for every robot of a row;
* ``get_images()`` — one frame per sub-env, the row's (the same array for its N robots), with
  ``render_mode="rgb_array"``; SB3's ``VecVideoRecorder`` records the tiled frames.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from formation_env.config import ScenarioConfig, load_config
from formation_env.envs._seeding import check_seed
from formation_env.envs.core import FormationCore
from formation_env.envs.parallel import check_reset_options
from formation_env.errors import ActionError, ConfigError, EpisodeFinishedError, FormationError

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "formation_env.make_vec_env needs stable-baselines3: pip install 'formation_env[train]'"
    ) from exc

__all__ = ["SUBENV_METHODS", "FormationVecEnv", "SubEnvError", "make_vec_env"]

#: what ``env_method`` can call on a sub-env (see the module docstring)
SUBENV_METHODS = ("seed", "reset", "render", "state")


class SubEnvError(FormationError):
    """A per-sub-env VecEnv call that cannot mean anything for the robots it names."""


class FormationVecEnv(VecEnv):
    """SB3 ``VecEnv`` over ``num_envs`` copies of a scenario, one sub-env per robot.

    ``render_mode``: ``None`` or ``"rgb_array"`` (frames through ``get_images`` / ``render``).
    """

    def __init__(
        self,
        config: ScenarioConfig,
        num_envs: int,
        *,
        seed: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(
                f"render_mode: the VecEnv renders 'rgb_array' frames or nothing (None), got {render_mode!r}"
            )
        seed = check_seed(seed)  # before the (costly) core is built
        self.core = FormationCore(config, num_envs)
        self.config = config
        self.batch = self.core.num_envs
        self.num_robots = self.core.num_robots
        c = np.float32(config.observation.clip)
        obs_space = spaces.Box(-c, c, (self.core.obs_dim,), np.float32)
        act_space = spaces.Box(-1.0, 1.0, (self.core.action_dim,), np.float32)
        self.render_mode = render_mode
        super().__init__(self.batch * self.num_robots, obs_space, act_space)
        self.metadata = {**self.metadata, "render_fps": config.render.fps}
        self._row_seeds: list[int | None] = [None] * self.batch
        self._row_goals: list[np.ndarray | None] = [None] * self.batch
        self._renderers: dict[int, Any] = {}
        self._last: dict[str, Any] = {}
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
        """Reset every row, with the seeds of ``seed()`` and the options of ``set_options()`` (then cleared)."""
        for b, s in enumerate(self._row_seeds):
            if s is not None or self._state is None:
                self._rngs[b] = np.random.default_rng(s)
        goals = {b: g for b, g in enumerate(self._row_goals) if g is not None} or None
        self._row_seeds = [None] * self.batch
        self._row_goals = [None] * self.batch
        if self._state is None:
            self._state = self.core.initial_state(self._rngs, goals)
        else:
            self._state = self.core.reset(self._state, np.ones(self.batch, bool), self._rngs, goals)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._last = {}
        return self._flat_obs()

    def set_options(self, options: list[dict] | dict | None = None) -> None:
        """Reset options for the next ``reset()``: one dict for every sub-env, or one per sub-env.

        The robots of a row share their episode, so a list must give them the same options.
        Checked now (:func:`~formation_env.envs.parallel.check_reset_options`), applied at the
        next ``reset()``, then cleared (SB3's convention).
        """
        n = self.num_robots
        if options is None or isinstance(options, Mapping):
            goal = check_reset_options(options, self.config)
            self._row_goals = [goal] * self.batch
            return
        if not isinstance(options, Sequence) or len(options) != self.num_envs:
            raise SubEnvError(
                f"set_options: expected a dict or a list of {self.num_envs} dicts (one per sub-env), "
                f"got {type(options).__name__}"
                + (f" of length {len(options)}" if isinstance(options, Sequence) else "")
            )
        goals = [check_reset_options(o, self.config) for o in options]
        rows: list[np.ndarray | None] = []
        for b in range(self.batch):
            mine = goals[b * n : (b + 1) * n]
            if any(
                (g is None) != (mine[0] is None)
                or (g is not None and not np.array_equal(g, mine[0]))
                for g in mine
            ):
                raise SubEnvError(
                    f"set_options: sub-envs {b * n}..{(b + 1) * n - 1} are the robots of row {b}, "
                    f"which share one episode; give them the same options, got {options[b * n : (b + 1) * n]}"
                )
            rows.append(mine[0])
        self._row_goals = rows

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
        self._last_actions, self._actions = self._actions, None
        n = self.num_robots
        done_rows = out.terminated | out.truncated
        obs = self.core.observe(self._state)
        rewards = out.reward.reshape(-1).astype(np.float32)
        dones = np.repeat(done_rows, n)
        # per-step diagnostics stay in arrays (``last_output``): 4·B dicts of floats per step would
        # cost more than the law; SB3 needs only the episode-end keys
        infos: list[dict[str, Any]] = list(itertools.starmap(dict, itertools.repeat((), self.num_envs)))
        finished = np.flatnonzero(done_rows)
        # the finished rows' global state (PettingZoo's state()) for centralised critics
        term_state = self.core.global_state(self._state, finished) if finished.size else None
        for k, b in enumerate(finished):
            trunc = bool(out.truncated[b] and not out.terminated[b])
            for i in range(n):
                infos[b * n + i].update(
                    terminal_observation=obs[b, i].copy(),
                    terminal_state=term_state[k],
                    **{"TimeLimit.truncated": trunc},
                    success=bool(self._state.success[b]),
                    episode_return=float(self._state.episode_return[b]),
                    episode_length=int(self._state.steps[b]),
                )
        self.last_output = out
        self.last_success = self._state.success.copy()
        if self.render_mode is not None:
            self._last = {"out": out, "actions": self._last_actions}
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
        for r in self._renderers.values():
            r.close()
        self._renderers = {}
        self._state = None

    def __getstate__(self) -> dict[str, Any]:
        # renderers hold pygame surfaces: not picklable; get_images() rebuilds them on demand
        state = self.__dict__.copy()
        state["_renderers"] = {}
        return state

    def _targets(self, indices) -> list[int]:
        targets = [int(k) for k in self._get_indices(indices)]
        bad = [k for k in targets if not 0 <= k < self.num_envs]
        if bad:
            raise SubEnvError(
                f"indices: sub-env(s) {bad} out of range [0, {self.num_envs}) "
                f"({self.batch} rows × {self.num_robots} robots)"
            )
        return targets

    def _rows(self, targets: list[int]) -> list[int]:
        return sorted({k // self.num_robots for k in targets})

    def _whole_rows(self, targets: list[int], what: str) -> list[int]:
        """The rows of ``targets``, which must name every robot of each (else :class:`SubEnvError`)."""
        n = self.num_robots
        named = set(targets)
        rows = self._rows(targets)
        for b in rows:
            missing = [k for k in range(b * n, (b + 1) * n) if k not in named]
            if missing:
                raise SubEnvError(
                    f"{what}: sub-envs {b * n}..{(b + 1) * n - 1} are the {n} robots of row {b}, which "
                    f"share one episode; {what} acts on whole rows, but sub-env(s) {missing} of that "
                    "row are not among the indices"
                )
        return rows

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """One value per named sub-env: its ``row`` or ``agent``, else the batch's attribute."""
        targets = self._targets(indices)
        if attr_name == "row":
            return [k // self.num_robots for k in targets]
        if attr_name == "agent":
            return [f"robot_{k % self.num_robots}" for k in targets]
        if not hasattr(self, attr_name):
            raise AttributeError(f"FormationVecEnv has no attribute {attr_name!r}")
        value = getattr(self, attr_name)
        return [value for _ in targets]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        """Set a batch attribute; it is shared by every sub-env, so ``indices`` must name them all."""
        targets = self._targets(indices)
        if len(set(targets)) != self.num_envs:
            raise SubEnvError(
                f"set_attr({attr_name!r}): the {self.num_envs} sub-envs ({self.batch} rows × "
                f"{self.num_robots} robots) share one batched env and its attributes; set it for "
                f"all of them (indices=None), not for {len(set(targets))}"
            )
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices=None, **method_kwargs
    ) -> list[Any]:
        """Call a sub-env method (:data:`SUBENV_METHODS`) on each named sub-env; one result each."""
        targets = self._targets(indices)
        n = self.num_robots
        if method_name == "seed":
            seed = check_seed(method_args[0] if method_args else method_kwargs.get("seed"))
            if seed is None:
                seed = int(np.random.default_rng().integers(0, np.iinfo(np.uint32).max))
            for b in self._rows(targets):
                self._row_seeds[b] = int(seed)
            return [int(seed) for _ in targets]
        if method_name == "reset":
            return self._reset_rows(targets, *method_args, **method_kwargs)
        if method_name in ("render", "state"):
            if self._state is None:
                raise EpisodeFinishedError(f"env_method({method_name!r}): call reset() first")
            if method_name == "render":
                frames = {b: self._frame(b) for b in self._rows(targets)}
                return [frames[k // n] for k in targets]
            gs = self.core.global_state(self._state)
            return [gs[k // n].copy() for k in targets]
        raise AttributeError(
            f"env_method({method_name!r}): a sub-env (one robot of one batch row) has the methods "
            f"{list(SUBENV_METHODS)}; batch-wide methods are called on the VecEnv itself"
        )

    def _reset_rows(
        self, targets: list[int], seed: int | None = None, options: dict | None = None
    ) -> list[tuple[np.ndarray, dict]]:
        if self._state is None:
            raise EpisodeFinishedError("env_method('reset'): call reset() on the VecEnv first")
        rows = self._whole_rows(targets, "env_method('reset')")
        goal = check_reset_options(options, self.config)
        mask = np.zeros(self.batch, bool)
        mask[rows] = True
        for b in rows:
            s = seed if seed is not None else self._row_seeds[b]
            if s is not None:
                self._rngs[b] = np.random.default_rng(int(s))
            self._row_seeds[b] = None
        goals = None if goal is None else dict.fromkeys(rows, goal)
        self._state = self.core.reset(self._state, mask, self._rngs, goals)
        obs = self.core.observe(self._state)
        n = self.num_robots
        return [(obs[k // n, k % n].copy(), {}) for k in targets]

    def _frame(self, row: int) -> np.ndarray:
        r = self._renderers.get(row)
        if r is None:
            from formation_env.render import Renderer

            r = self._renderers[row] = Renderer(self.core, "rgb_array", row=row)
        return r.render(self._state, self._last)

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One frame (H, W, 3) uint8 per sub-env: its row's, the same array for the row's robots."""
        if self.render_mode != "rgb_array":
            import warnings

            warnings.warn(
                f"get_images: the VecEnv was made with render_mode={self.render_mode!r}; "
                "pass render_mode='rgb_array' to make_vec_env for frames",
                stacklevel=2,
            )
            return [None] * self.num_envs
        if self._state is None:
            raise EpisodeFinishedError("get_images: call reset() first")
        frames = [self._frame(b) for b in range(self.batch)]
        return [frames[k // self.num_robots] for k in range(self.num_envs)]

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
    render_mode: str | None = None,
) -> FormationVecEnv:
    """An SB3 VecEnv of ``num_envs`` batched copies of ``scenario`` (``num_envs · N`` robot sub-envs)."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
        raise ConfigError(f"num_envs: expected a positive integer, got {num_envs!r}")
    seed = check_seed(seed)
    return FormationVecEnv(
        load_config(scenario, overrides), int(num_envs), seed=seed, render_mode=render_mode
    )
