"""Ray RLlib: PPO with one shared policy on the PettingZoo env, and its checkpoints as a Policy.

    formation-env train --backend rllib --scenario corridor --mode lambda --num-env-runners 2
    formation-env eval --policy runs/corridor_lambda_rllib/checkpoint --episodes 100

RLlib's new API stack: each env runner steps ``ParallelPettingZooEnv(parallel_env(config))``
(one robot = one agent), every robot maps to the module ``"shared"``. With
``central_critic=True`` each agent's observation is ``{"obs": own observation, "state":
state()}`` and :class:`CentralCriticModule` feeds the global state to the value function only;
the policy still acts on the robot's own observation, so the evaluator runs it like any shared
policy. Kernels are compiled (or loaded from numba's disk cache) once in the driver by
:func:`formation_env.warmup` before any env runner starts, instead of every runner compiling
them at the same time.

A run directory gets ``checkpoint/`` (RLlib's, loadable by :class:`RLlibPolicy` and
``Algorithm.from_checkpoint``), ``progress.csv`` (one row per iteration), ``eval.csv`` (the
final model on held-out seeds, through :func:`formation_env.agents.evaluate.evaluate`),
``config.yaml`` (the resolved scenario config), ``recipe.yaml`` and ``meta.json``.
Needs the ``rllib`` extra: ``pip install 'formation_env[rllib]'``.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from formation_env.agents.policies import Policy, saved_config

from formation_env import __version__
from formation_env.config import ScenarioConfig, load_config
from formation_env.envs.core import FormationCore
from formation_env.errors import ConfigError

__all__ = [
    "ENV_NAME",
    "POLICY_ID",
    "RLlibPolicy",
    "build_config",
    "env_creator",
    "is_rllib_checkpoint",
    "train_rllib",
]

ENV_NAME = "formation_env"  #: the name the env is registered under with ``ray.tune``
POLICY_ID = "shared"  #: the one module every robot maps to
INSTALL = "pip install 'formation_env[rllib]'"


def _require_rllib() -> None:
    try:
        import ray  # noqa: F401
        from ray.rllib.algorithms.ppo import PPOConfig  # noqa: F401
    except ImportError as exc:
        raise ConfigError(
            f"the rllib backend needs ray[rllib], which is not installed ({exc}): {INSTALL}"
        ) from None


# ----------------------------------------------------------------------------- the env


def _central_obs_env(env: Any) -> Any:
    """``env`` with each agent's observation ``{"obs": own, "state": env.state()}``."""
    from gymnasium import spaces
    from pettingzoo.utils import BaseParallelWrapper

    class CentralStateObservations(BaseParallelWrapper):
        def __init__(self, par: Any) -> None:
            super().__init__(par)
            self._spaces = {
                a: spaces.Dict({"obs": par.observation_space(a), "state": par.state_space})
                for a in par.possible_agents
            }

        def observation_space(self, agent: str) -> spaces.Dict:
            return self._spaces[agent]

        def _wrap(self, obs: Mapping[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
            state = self.env.state()
            return {a: {"obs": o, "state": state} for a, o in obs.items()}

        def reset(self, seed: int | None = None, options: dict | None = None):
            obs, infos = self.env.reset(seed=seed, options=options)
            return self._wrap(obs), infos

        def step(self, actions):
            obs, rew, term, trunc, infos = self.env.step(actions)
            return self._wrap(obs), rew, term, trunc, infos

    return CentralStateObservations(env)


def env_creator(env_config: Mapping[str, Any]) -> Any:
    """RLlib's env factory: ``{"config": <resolved scenario config dict>, "central_critic": bool}``."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from formation_env.envs.parallel import FormationParallelEnv

    cfg = ScenarioConfig.model_validate(dict(env_config["config"]))
    env: Any = FormationParallelEnv(cfg)
    if env_config.get("central_critic", False):
        env = _central_obs_env(env)
    return ParallelPettingZooEnv(env)


# ----------------------------------------------------------------------------- the module


def _central_critic_module_class() -> type:
    """Build :class:`CentralCriticModule` (torch and RLlib load only when it is asked for)."""
    import torch
    from ray.rllib.core.columns import Columns
    from ray.rllib.core.rl_module.apis.value_function_api import ValueFunctionAPI
    from ray.rllib.core.rl_module.torch import TorchRLModule

    def mlp(n_in: int, hidden: list[int], n_out: int) -> torch.nn.Sequential:
        layers: list[torch.nn.Module] = []
        for h in hidden:
            layers += [torch.nn.Linear(n_in, h), torch.nn.Tanh()]
            n_in = h
        layers.append(torch.nn.Linear(n_in, n_out))
        return torch.nn.Sequential(*layers)

    class _CentralCriticModule(TorchRLModule, ValueFunctionAPI):
        """PPO module: a Gaussian policy on the robot's own observation, a value function on
        the team's global state (``state()``, a centralised critic: CTDE)."""

        def setup(self) -> None:
            hidden = list(self.model_config.get("fcnet_hiddens", [64, 64]))
            space = self.observation_space
            obs_dim = space["obs"].shape[0] if hasattr(space, "spaces") else space.shape[0]
            state_dim = int(self.model_config["state_dim"])
            act_dim = self.action_space.shape[0]
            self.pi = mlp(obs_dim, hidden, 2 * act_dim)  # mean and log-std (DiagGaussian)
            self.vf = mlp(state_dim, hidden, 1)

        @staticmethod
        def _own(obs: Any) -> torch.Tensor:
            return obs["obs"] if isinstance(obs, Mapping) else obs

        def _forward(self, batch: dict, **kwargs: Any) -> dict:
            return {Columns.ACTION_DIST_INPUTS: self.pi(self._own(batch[Columns.OBS]))}

        def compute_values(self, batch: dict, embeddings: Any = None) -> torch.Tensor:
            return self.vf(batch[Columns.OBS]["state"]).squeeze(-1)

    _CentralCriticModule.__name__ = _CentralCriticModule.__qualname__ = "CentralCriticModule"
    _CentralCriticModule.__module__ = __name__
    return _CentralCriticModule


def __getattr__(name: str) -> Any:
    # ``CentralCriticModule`` is made on first access, so importing this module needs no torch/ray
    if name == "CentralCriticModule":
        cls = _central_critic_module_class()
        globals()["CentralCriticModule"] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ----------------------------------------------------------------------------- training


def build_config(
    recipe: Any,
    cfg: ScenarioConfig,
    *,
    num_env_runners: int = 0,
    central_critic: bool = False,
    train_batch_size: int | None = None,
) -> Any:
    """The ``PPOConfig`` for ``recipe`` (a :class:`~formation_env.agents.train.TrainRecipe`).

    Mapped from the recipe: a rollout of ``n_steps × num_envs`` env steps per iteration (as the
    SB3 path collects; ``train_batch_size`` overrides it), ``batch_size`` → minibatch size,
    ``n_epochs``, learning rate, γ, GAE λ, clip range, entropy and value coefficients, gradient
    clip and ``net_arch`` → ``fcnet_hiddens`` (tanh, as SB3's MlpPolicy).
    """
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    register_env(ENV_NAME, env_creator)
    p = recipe.ppo
    core_dims = FormationCore(cfg, 1)
    hidden = list(p.net_arch)
    if central_critic:
        spec = RLModuleSpec(
            module_class=__getattr__("CentralCriticModule"),
            model_config={"fcnet_hiddens": hidden, "state_dim": core_dims.state_dim},
        )
    else:
        spec = RLModuleSpec(
            model_config=DefaultModelConfig(
                fcnet_hiddens=hidden, fcnet_activation="tanh", vf_share_layers=False
            )
        )
    batch = train_batch_size or p.n_steps * recipe.num_envs
    return (
        PPOConfig()
        .environment(
            ENV_NAME,
            env_config={"config": cfg.model_dump(mode="json"), "central_critic": central_critic},
            disable_env_checking=True,  # our own checkers run in the suite
        )
        .framework("torch")
        .env_runners(num_env_runners=num_env_runners, num_envs_per_env_runner=1)
        .multi_agent(
            policies={POLICY_ID},
            policy_mapping_fn=lambda agent_id, episode, **kw: POLICY_ID,
        )
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={POLICY_ID: spec}))
        .training(
            train_batch_size_per_learner=batch,
            minibatch_size=min(p.batch_size, batch * core_dims.num_robots),
            num_epochs=p.n_epochs,
            lr=p.learning_rate,
            gamma=p.gamma,
            lambda_=p.gae_lambda,
            clip_param=p.clip_range,
            entropy_coeff=p.ent_coef,
            vf_loss_coeff=p.vf_coef,
            grad_clip=p.max_grad_norm,
        )
        .debugging(seed=recipe.seed)
    )


def init_ray(address: str | None = None) -> None:
    """Start (or join) Ray: ``address`` or ``RAY_ADDRESS`` joins a running cluster, else local."""
    import ray

    if ray.is_initialized():
        return
    address = address or os.environ.get("RAY_ADDRESS")
    if address:
        ray.init(address=address)
    else:
        ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False)


def train_rllib(
    recipe: Any,
    out_dir: str | Path,
    *,
    num_env_runners: int = 0,
    central_critic: bool = False,
    address: str | None = None,
    max_iterations: int | None = None,
    train_batch_size: int | None = None,
    eval_episodes: int | None = None,
    verbose: bool = False,
) -> Path:
    """Train PPO per ``recipe`` with RLlib into ``out_dir``; returns the checkpoint directory.

    Runs until ``recipe.timesteps`` robot transitions (agent steps, as the SB3 path counts
    them) or ``max_iterations`` iterations. ``address`` (or ``RAY_ADDRESS``) joins an existing
    Ray cluster; otherwise Ray starts locally and stops again at the end.
    """
    _require_rllib()
    import ray
    import torch
    from formation_env.agents.evaluate import evaluate, summarize

    import formation_env

    if (
        isinstance(num_env_runners, bool)
        or not isinstance(num_env_runners, int)
        or num_env_runners < 0
    ):
        raise ConfigError(
            f"--num-env-runners: expected a non-negative integer, got {num_env_runners!r}"
        )
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"out: cannot write to {out} ({exc.strerror})") from None
    cfg = load_config(recipe.scenario, recipe.scenario_overrides())
    (out / "config.yaml").write_text(yaml.safe_dump(cfg.model_dump(), sort_keys=False))
    (out / "recipe.yaml").write_text(yaml.safe_dump(recipe.model_dump(), sort_keys=False))
    # compile once here: the env runners (other processes) then load the kernels from disk
    warmup_s = formation_env.warmup(scenarios=[cfg])
    started_here = not ray.is_initialized()
    init_ray(address)
    t0 = time.time()
    algo = build_config(
        recipe,
        cfg,
        num_env_runners=num_env_runners,
        central_critic=central_critic,
        train_batch_size=train_batch_size,
    ).build_algo()
    progress = out / "progress.csv"
    progress.write_text("iteration,agent_steps,env_steps,episode_return_mean,time_s\n")
    agent_steps = 0
    it = 0
    try:
        while agent_steps < recipe.timesteps and (max_iterations is None or it < max_iterations):
            result = algo.train()
            it += 1
            runners = result.get("env_runners", {})
            # the shared module's steps: every robot's transitions (SB3's timesteps count these)
            agent_steps = int(
                runners.get("num_module_steps_sampled_lifetime", {}).get(POLICY_ID, 0)
            )
            env_steps = int(runners.get("num_env_steps_sampled_lifetime", 0))
            ret = runners.get("episode_return_mean", float("nan"))
            with progress.open("a") as fh:
                fh.write(f"{it},{agent_steps},{env_steps},{ret},{time.time() - t0:.2f}\n")
            if verbose:
                print(f"iteration {it}: {agent_steps:,} robot transitions, return {ret}")
        ckpt = Path(algo.save_to_path(str((out / "checkpoint").resolve())))
    finally:
        algo.stop()
        if started_here and not address and not os.environ.get("RAY_ADDRESS"):
            ray.shutdown()
    episodes = eval_episodes or recipe.eval.episodes
    res = evaluate(cfg, RLlibPolicy(ckpt), episodes=episodes, seed=recipe.eval.seed)
    s = summarize(res, recipe.scenario, recipe.name)
    (out / "eval.csv").write_text(
        "timesteps,success_rate,collision_rate,return\n"
        f"{agent_steps},{s.success_rate[0]:.4f},{s.collision_rate[0]:.4f},{s.episode_return[0]:.4f}\n"
    )
    meta = {
        "backend": "rllib",
        "formation_env": __version__,
        "ray": ray.__version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "seed": recipe.seed,
        "num_env_runners": num_env_runners,
        "central_critic": central_critic,
        "iterations": it,
        "timesteps": agent_steps,
        "kernel_warmup_s": round(warmup_s, 1),
        "wall_time_s": round(time.time() - t0, 1),
        "eval_success": s.success_rate[0],
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    return ckpt


# ----------------------------------------------------------------------------- checkpoints


def is_rllib_checkpoint(path: str | Path) -> bool:
    """Whether ``path`` is an RLlib algorithm checkpoint directory (or a module directory in one)."""
    p = Path(path)
    return p.is_dir() and (
        (p / "rllib_checkpoint.json").is_file() or (p / "module_state.pkl").is_file()
    )


def _module_dir(path: Path) -> Path:
    for cand in (path / "learner_group" / "learner" / "rl_module" / POLICY_ID, path):
        if (cand / "module_state.pkl").is_file():
            return cand
    raise ConfigError(
        f"policy: {path} is an RLlib checkpoint without a module {POLICY_ID!r} "
        "(expected learner_group/learner/rl_module/shared inside it)"
    )


class RLlibPolicy(Policy):
    """An RLlib checkpoint's shared module as a deterministic batched policy (the Gaussian's mean).

    Only the module is loaded (no Ray cluster, no env runners). The config the policy was trained
    on is the run's ``config.yaml`` next to the checkpoint (:attr:`config_path`).
    """

    def __init__(self, path: str | Path) -> None:
        _require_rllib()
        from ray.rllib.core.rl_module.rl_module import RLModule

        p = Path(path)
        if not is_rllib_checkpoint(p):
            raise ConfigError(f"policy: {p} is not an RLlib checkpoint directory")
        self.module = RLModule.from_checkpoint(str(_module_dir(p).resolve()))
        self.module.eval()
        self.config_path = saved_config(p)
        self.name = p.parent.name if p.name == "checkpoint" else p.name
        space = self.module.observation_space
        self._obs_shape = (space["obs"] if hasattr(space, "spaces") else space).shape

    def bind(self, core: FormationCore) -> Policy:
        super().bind(core)
        act_shape = self.module.action_space.shape
        if self._obs_shape != (core.obs_dim,) or act_shape != (core.action_dim,):
            raise ConfigError(
                f"policy: RLlib module {self.name} expects observations {self._obs_shape} and actions "
                f"{act_shape}, scenario {core.config.name!r} has ({core.obs_dim},) and "
                f"({core.action_dim},); evaluate it on the config it was trained on"
                + (f": {self.config_path}" if self.config_path else "")
            )
        return self

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        import torch
        from ray.rllib.core.columns import Columns

        with torch.no_grad():
            out = self.module.forward_inference(
                {Columns.OBS: torch.as_tensor(obs, dtype=torch.float32)}
            )
            dist = self.module.get_inference_action_dist_cls().from_logits(
                out[Columns.ACTION_DIST_INPUTS]
            )
            act = dist.to_deterministic().sample().numpy()
        return np.clip(act, -1.0, 1.0).astype(np.float32)
