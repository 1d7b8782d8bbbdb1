"""Observation history for memoryless policies (``ppo.frame_stack`` / ``ppo.frame_stride``).

A robot that backs out of a trap and walks back into it, or stalls between two choices, acts on
what it sees now only. Stacking a few past observations gives an MLP policy a short memory
without a recurrent network: the policy input is ``[o(t − (k−1)s), …, o(t − s), o(t)]``, k
frames ``s`` steps apart (oldest first), every observation of the stack as the env gives it.
At an episode's start the missing past is the first observation repeated (Gymnasium's
``FrameStackObservation`` with ``padding_type="reset"``), so nothing looks like a zero
observation the env never produces.

:class:`ObservationHistory` wraps the training VecEnv (each finished row starts its history
afresh; its ``terminal_observation`` is stacked too, so PPO bootstraps from the right input);
:class:`History` is the same buffer for a policy that acts on plain observations
(:class:`~formation_env.agents.policies.SB3Policy` keeps one and clears it at
:meth:`~formation_env.agents.policies.Policy.reset`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnvWrapper

from formation_env.errors import ConfigError

__all__ = ["History", "ObservationHistory", "check_history"]


def check_history(frames: object, stride: object) -> tuple[int, int]:
    """``(frames, stride)`` as positive ints, else :class:`ConfigError` naming the field."""
    for name, v in (("frame_stack", frames), ("frame_stride", stride)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise ConfigError(f"ppo.{name}: expected a positive integer, got {v!r}")
    return int(frames), int(stride)


class History:
    """The last ``(frames − 1) · stride + 1`` observations of M rows, stacked on demand."""

    def __init__(self, frames: int, stride: int) -> None:
        self.frames, self.stride = check_history(frames, stride)
        self.span = (self.frames - 1) * self.stride + 1
        self._buf: np.ndarray | None = None  # (span, M, d) ring buffer
        self._head = 0  # slot of the newest observation

    def clear(self) -> None:
        self._buf = None

    def start(self, obs: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Begin the history of ``rows`` (all without) at ``obs``: the past is ``obs`` repeated."""
        obs = np.asarray(obs)
        if rows is None:
            self._buf = np.repeat(obs[None], self.span, axis=0)
            self._head = 0
        else:
            self._buf[:, rows] = obs[rows][None]

    def push(self, obs: np.ndarray) -> None:
        """Append one observation per row (starting the history when there is none yet, or when
        the number of rows changed)."""
        obs = np.asarray(obs)
        if self._buf is None or self._buf.shape[1:] != obs.shape:
            self.start(obs)
            return
        self._head = (self._head + 1) % self.span
        self._buf[self._head] = obs

    def stacked(self) -> np.ndarray:
        """(M, frames · d): the rows' histories, oldest frame first."""
        if self._buf is None:
            raise RuntimeError("History.stacked: no observation yet (call start or push first)")
        idx = [(self._head - (self.frames - 1 - j) * self.stride) % self.span for j in range(self.frames)]
        return np.concatenate([self._buf[i] for i in idx], axis=-1)


class ObservationHistory(VecEnvWrapper):
    """A VecEnv whose observations are the last ``frames`` observations ``stride`` steps apart
    (see the module docstring)."""

    def __init__(self, venv: Any, frames: int, stride: int = 1) -> None:
        space = venv.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise ConfigError(f"frame_stack: needs flat Box observations, got {space}")
        self.history = History(frames, stride)
        k = self.history.frames
        stacked = spaces.Box(np.tile(space.low, k), np.tile(space.high, k), dtype=space.dtype)
        super().__init__(venv, observation_space=stacked)

    def reset(self) -> np.ndarray:
        obs = self.venv.reset()
        self.history.start(obs)
        return self.history.stacked()

    def step_wait(self):
        obs, rew, dones, infos = self.venv.step_wait()
        self.history.push(obs)
        done = np.flatnonzero(dones)
        if len(done):
            # a finished row's obs is already its next episode's first: its stacked terminal
            # observation ends with the terminal one instead, then its history restarts
            full = self.history.stacked()
            d = obs.shape[-1]
            for r in done:
                term = infos[r].get("terminal_observation")
                if term is not None:
                    t = full[r].copy()
                    t[-d:] = term
                    infos[r]["terminal_observation"] = t
            self.history.start(obs, done)
        return self.history.stacked(), rew, dones, infos
