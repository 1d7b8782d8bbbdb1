"""Batched policies over robot sub-envs: ``policy(obs)`` maps (M, obs_dim) to actions (M, action_dim).

Every policy is *shared*: the same function for every robot, fed that robot's observation.
``bind(core)`` tells a policy the scenario's observation layout and action size.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from formation_env.envs.core import FormationCore
from formation_env.errors import ConfigError

__all__ = [
    "HeuristicPolicy",
    "Policy",
    "PurePolicy",
    "RandomPolicy",
    "SB3Policy",
    "make_policy",
    "saved_config",
]


class Policy:
    """Base class: ``bind`` once per scenario, then call on batches of observations."""

    name = "policy"

    def bind(self, core: FormationCore) -> Policy:
        self.action_dim = core.action_dim
        self.layout = dict(_offsets(core.layout))
        self.config = core.config
        return self

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError


def _offsets(layout: list[tuple[str, int]]):
    start = 0
    for name, size in layout:
        yield name, slice(start, start + size)
        start += size


class PurePolicy(Policy):
    """The zero action: λ = I, no shaping (or zero velocity in the ablation mode). The pure law."""

    name = "pure"

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros((obs.shape[0], self.action_dim), np.float32)


class RandomPolicy(Policy):
    """Uniform actions in the Box, from its own seeded generator."""

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, (obs.shape[0], self.action_dim)).astype(np.float32)


class HeuristicPolicy(Policy):
    """λ gain scheduling plus a wall-following steer when the span direction stalls (``lambda`` mode).

    The law's h shrinks as goal attraction and obstacle repulsion come into balance; a robot far
    from its target whose |h| has dropped well below what the goal alone would give is about to
    stall in a local minimum. Then it raises its gain (σ → σ_max) and steers h sideways (α → α_max,
    always to the same side, so the team follows the wall together) in proportion to the stall.
    Close to the target it keeps the pure law. In other modes it falls back to the pure law.
    """

    name = "heuristic"

    def __init__(self, stall_ratio: float = 0.35, side: float = 1.0) -> None:
        self.stall_ratio = stall_ratio
        self.side = side

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        act = np.zeros((obs.shape[0], self.action_dim), np.float32)
        if self.config.control.mode != "lambda" or "span_direction" not in self.layout:
            return act
        h = obs[:, self.layout["span_direction"]]
        err = obs[:, self.layout["slot_error"]]
        dist = np.linalg.norm(err, axis=-1)
        # the speed the goal alone would ask for: distance / τ, capped at the speed limit
        expect = np.minimum(dist / self.config.law.tau, self.config.law.v_max)
        speed = np.linalg.norm(h, axis=-1)
        stall = np.clip(1.0 - speed / np.maximum(self.stall_ratio * expect, 1e-9), 0.0, 1.0)
        stall = np.where(dist > 2 * self.config.goal.tolerance, stall, 0.0)
        act[:, 0] = stall  # σ from 1 up to σ_max
        act[:, 1] = self.side * stall  # α from 0 up to ±α_max
        return act


class SB3Policy(Policy):
    """A saved stable-baselines3 model (zip) used deterministically as a shared policy."""

    def __init__(self, path: str | Path, *, deterministic: bool = True) -> None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"policy: no model file at {p}")
        try:
            from stable_baselines3 import PPO
        except ImportError as exc:  # pragma: no cover
            raise ConfigError(
                "policy: loading a model needs stable-baselines3: pip install 'formation_env[train]'"
            ) from exc
        self.model = PPO.load(str(p), device="cpu")
        #: the resolved scenario config saved beside the model (``<stem>.config.yaml`` or a run's
        #: ``config.yaml``), if there is one
        self.config_path = saved_config(p)
        self.deterministic = deterministic
        self.name = p.stem

    def bind(self, core: FormationCore) -> Policy:
        super().bind(core)
        want = self.model.observation_space.shape
        if want != (core.obs_dim,) or self.model.action_space.shape != (core.action_dim,):
            raise ConfigError(
                f"policy: model {self.name} expects observations {want} and actions {self.model.action_space.shape}, "
                f"scenario {core.config.name!r} has ({core.obs_dim},) and ({core.action_dim},) "
                f"(control mode {core.config.control.mode!r}); evaluate it on the config it was trained on"
                + (f": {self.config_path}" if self.config_path else "")
            )
        return self

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        act, _ = self.model.predict(obs, deterministic=self.deterministic)
        return np.asarray(act, np.float32)


def saved_config(model: str | Path) -> Path | None:
    """The config a model was trained on: ``<stem>.config.yaml`` beside it, or its run's ``config.yaml``."""
    p = Path(model)
    for cand in (p.with_name(f"{p.stem}.config.yaml"), p.parent / "config.yaml"):
        if cand.is_file():
            return cand
    return None


def make_policy(spec: str | Policy, *, seed: int = 0) -> Policy:
    """``"pure"``, ``"random"``, ``"heuristic"``, a path to an SB3 zip or an RLlib checkpoint
    directory (:class:`~formation_env.agents.rllib.RLlibPolicy`), or a Policy instance."""
    if isinstance(spec, Policy):
        return spec
    if spec == "pure":
        return PurePolicy()
    if spec == "random":
        return RandomPolicy(seed)
    if spec == "heuristic":
        return HeuristicPolicy()
    if isinstance(spec, str | Path) and (str(spec).endswith(".zip") or Path(spec).is_file()):
        return SB3Policy(spec)
    if isinstance(spec, str | Path) and Path(spec).is_dir():
        from formation_env.agents.rllib import RLlibPolicy, is_rllib_checkpoint

        if is_rllib_checkpoint(spec):
            return RLlibPolicy(spec)
    raise ConfigError(
        "policy: expected 'pure', 'random', 'heuristic' or a path to a model .zip (SB3) or an "
        f"RLlib checkpoint directory, got {spec!r}"
    )
