"""A centralised critic for the shared PPO policy (``ppo.central_critic: true`` in a recipe).

Each robot's actor keeps acting on its own observation; the value function also sees the whole
team: :class:`CentralCriticObs` appends to every robot's observation the observations of all
robots of its env (in robot order), the env's global state (:meth:`FormationCore.global_state`,
PettingZoo's ``state()``: positions, velocities, headings, slot errors, goal, time) and the
robot's one-hot index. :class:`CentralCriticPolicy` reads only the first ``local_obs_dim``
entries in its actor (its actor features are the observation with the rest zeroed) and the
whole vector in its critic, so a trained model acts on plain observations:
:class:`~formation_env.agents.policies.SB3Policy` pads them with zeros, which the actor never
reads (tested). With ``ppo.actor_team`` the actor also reads its teammates' observations and
its index (a team that shares what its robots see; the formation law itself is centralised:
J is the team's Hessian); SB3Policy then builds that input from the batch of a team's
observations.

Centralised training with decentralised execution, as in MAPPO (Yu et al., 2022) with its
"agent-specific global state".
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import VecEnvWrapper

from formation_env.errors import ConfigError

__all__ = [
    "CentralCriticObs",
    "CentralCriticPolicy",
    "LocalFeatures",
    "actor_input",
    "actor_mask",
    "augment",
    "central_dim",
]


def central_dim(obs_dim: int, state_dim: int, num_robots: int) -> int:
    """Length of a robot's observation with the critic's part: own, team's, global state, index."""
    return obs_dim + num_robots * obs_dim + state_dim + num_robots


class CentralCriticObs(VecEnvWrapper):
    """Wraps a :class:`~formation_env.envs.vec.FormationVecEnv`: every robot sub-env's
    observation gets the critic's part (see the module docstring); so does each finished
    episode's ``terminal_observation``, from the env's ``terminal_state`` info."""

    def __init__(self, venv: Any) -> None:
        core = getattr(venv, "core", None)
        if core is None:
            raise ConfigError("central_critic: needs a FormationVecEnv (one sub-env per robot)")
        self.n = venv.num_robots
        self.batch = venv.batch
        self.local_dim = core.obs_dim
        self.state_dim = int(core.state_dim)
        dim = central_dim(self.local_dim, self.state_dim, self.n)
        c = np.float32(venv.config.observation.clip)
        super().__init__(venv, observation_space=spaces.Box(-c, c, (dim,), np.float32))

    def _state(self) -> np.ndarray:
        return self.venv.core.global_state(self.venv.core_state)

    def reset(self) -> np.ndarray:
        obs = self.venv.reset()
        return augment(obs, self._state(), self.n)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        out = augment(obs, self._state(), self.n)
        n = self.n
        for b in np.flatnonzero(dones[::n]):
            rows = infos[b * n : (b + 1) * n]
            term = np.stack([inf["terminal_observation"] for inf in rows])
            aug = augment(term, rows[0]["terminal_state"][None], n)
            for i, inf in enumerate(rows):
                inf["terminal_observation"] = aug[i]
        return out, rewards, dones, infos


def augment(obs: np.ndarray, state: np.ndarray, num_robots: int) -> np.ndarray:
    """(B·N, d) observations of whole teams in robot order and (B, S) global states ->
    (B·N, D) rows of own observation, the team's, the global state and the robot's index."""
    n = num_robots
    m, d = obs.shape
    b = m // n
    own = obs.reshape(b, n, d)
    team = np.broadcast_to(own.reshape(b, 1, n * d), (b, n, n * d))
    st = np.broadcast_to(state[:, None, :], (b, n, state.shape[1]))
    idx = np.broadcast_to(np.eye(n, dtype=np.float32)[None], (b, n, n))
    return np.concatenate([own, team, st, idx], axis=-1).reshape(m, -1).astype(np.float32)


def actor_mask(dim: int, local_obs_dim: int, num_robots: int, team: bool) -> np.ndarray:
    """(dim,) 1 where the actor reads the augmented observation: the robot's own part, and with
    ``team`` also the team's observations and the robot's index (never the global state)."""
    mask = np.zeros(dim, np.float32)
    mask[:local_obs_dim] = 1.0
    if team:
        mask[local_obs_dim : local_obs_dim * (1 + num_robots)] = 1.0
        mask[dim - num_robots :] = 1.0
    return mask


class LocalFeatures(BaseFeaturesExtractor):
    """The actor's features: the observation with what the actor does not read zeroed
    (:func:`actor_mask`; its weights on the zeros get no gradient)."""

    def __init__(self, observation_space: spaces.Box, local_obs_dim: int, num_robots: int = 0, team: bool = False) -> None:
        dim = int(observation_space.shape[0])
        super().__init__(observation_space, dim)
        self.register_buffer("mask", torch.as_tensor(actor_mask(dim, local_obs_dim, num_robots, team)))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return observations.flatten(1) * self.mask


class CentralCriticPolicy(ActorCriticPolicy):
    """SB3 ``ActorCriticPolicy`` whose actor reads the first ``local_obs_dim`` observation
    entries (:class:`LocalFeatures`) and whose critic reads all of them."""

    def __init__(
        self, *args: Any, local_obs_dim: int, num_robots: int = 0, actor_team: bool = False, **kwargs: Any
    ) -> None:
        self.local_obs_dim = int(local_obs_dim)
        self.num_robots = int(num_robots)
        #: the actor also reads its teammates' observations (a team that shares them)
        self.actor_team = bool(actor_team)
        if self.actor_team and self.num_robots < 1:
            raise ConfigError("ppo.actor_team: needs num_robots")
        kwargs["share_features_extractor"] = False
        super().__init__(*args, **kwargs)
        # LocalFeatures and the default FlattenExtractor have no parameters: swapping the actor's
        # after the optimizer was built changes nothing it holds
        self.pi_features_extractor = LocalFeatures(
            self.observation_space, self.local_obs_dim, self.num_robots, self.actor_team
        )
        self.features_extractor = self.pi_features_extractor

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(local_obs_dim=self.local_obs_dim, num_robots=self.num_robots, actor_team=self.actor_team)
        return data


def actor_input(obs: np.ndarray, local_obs_dim: int, num_robots: int, dim: int) -> np.ndarray:
    """What a :class:`CentralCriticPolicy` actor with ``actor_team`` reads, built from plain
    observations (M, d) of whole teams in robot order (M = B·N, as the VecEnv and the evaluation
    lay them out): own, team, zeros for the global state, index."""
    m, d = obs.shape
    n = num_robots
    if d != local_obs_dim or m % n:
        raise ConfigError(
            f"policy: a team-observing model needs whole teams of {n} robots of ({local_obs_dim},) "
            f"observations, got {obs.shape}"
        )
    return augment(obs, np.zeros((m // n, dim - d * (1 + n) - n), np.float32), n)
