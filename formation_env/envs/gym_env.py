"""A centralised single-agent Gymnasium env: one controller for the whole team.

Observations are the agents' observations concatenated in robot order (N · obs_dim), actions
the agents' actions concatenated (N · action_dim); the reward is the team reward (the mean of
the agents' rewards). Registered with ``gymnasium.make("formation_env/<scenario>-v0")``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from formation_env.config import ScenarioConfig, list_scenarios, load_config
from formation_env.envs._seeding import check_seed
from formation_env.envs.parallel import FormationParallelEnv, check_action_array, reward_terms

__all__ = ["CentralizedFormationEnv", "register_envs"]


class CentralizedFormationEnv(gym.Env):
    """One Gymnasium agent controlling every robot of a scenario."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 20}

    def __init__(
        self,
        scenario: str | Path | Mapping[str, Any] | ScenarioConfig = "paper_circle",
        *,
        render_mode: str | None = None,
        max_cycles: int | None = None,
        overrides: Mapping[str, Any] | None = None,
    ) -> None:
        self._par = FormationParallelEnv(
            load_config(scenario, overrides), render_mode=render_mode, max_cycles=max_cycles
        )
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self._par.metadata["render_fps"]}
        core = self._par.core
        self._n, self._a = core.num_robots, core.action_dim
        c = np.float32(self._par.config.observation.clip)
        self.observation_space = spaces.Box(-c, c, (self._n * core.obs_dim,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (self._n * self._a,), np.float32)

    @property
    def parallel_env(self) -> FormationParallelEnv:
        return self._par

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        seed = check_seed(seed)
        super().reset(seed=seed)
        obs, infos = self._par.reset(seed=seed, options=options)
        return self._flat(obs), self._team_info(infos)

    def _team_info(self, infos: Mapping[str, dict[str, Any]]) -> dict[str, Any]:
        """The team's info from the agents' (step and reset alike): theirs, success, mean terms."""
        agents = self._par.possible_agents
        terms = [reward_terms(infos[a]) for a in agents]
        return {
            "agents": infos,
            "success": bool(infos[agents[0]]["success"]),
            "reward_terms": {k: float(np.mean([t[k] for t in terms])) for k in terms[0]},
        }

    def _flat(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([obs[a] for a in self._par.possible_agents]).astype(np.float32)

    def step(self, action: Any):
        arr = check_action_array("team", action, (self._n * self._a,)).reshape(self._n, self._a)
        acts = {a: arr[i] for i, a in enumerate(self._par.possible_agents)}
        obs, rew, term, trunc, infos = self._par.step(acts)
        agents = self._par.possible_agents
        return (
            self._flat(obs),
            float(np.mean([rew[a] for a in agents])),
            bool(term[agents[0]]),
            bool(trunc[agents[0]]),
            self._team_info(infos),
        )

    def render(self):
        return self._par.render()

    def close(self) -> None:
        self._par.close()


#: the registered entry point, a string so that ``gymnasium.spec(id).to_json()`` round-trips
ENTRY_POINT = "formation_env.envs.gym_env:CentralizedFormationEnv"


def register_envs() -> None:
    """Register ``formation_env/<scenario>-v0`` for every shipped scenario (idempotent).

    The spec states ``max_episode_steps`` (the scenario's ``episode.max_cycles``): the env
    truncates there itself, and Gymnasium's ``TimeLimit`` agrees with it.
    """
    for name in list_scenarios():
        env_id = f"formation_env/{name}-v0"
        if env_id not in gym.registry:
            gym.register(
                env_id,
                entry_point=ENTRY_POINT,
                kwargs={"scenario": name},
                max_episode_steps=_max_cycles(name),
                disable_env_checker=False,
            )


def _max_cycles(name: str) -> int:
    """``episode.max_cycles`` of a shipped scenario, read from its YAML (cheaper than loading it)."""
    import yaml

    from formation_env.config import EpisodeConfig, scenario_path

    raw = yaml.safe_load(scenario_path(name).read_text(encoding="utf-8")) or {}
    episode = raw.get("episode") or {}
    return int(episode.get("max_cycles", EpisodeConfig.model_fields["max_cycles"].default))
