"""PPO with a shared policy on the batched VecEnv, from a YAML recipe (``configs/train/*.yaml``).

A run directory gets: ``model.zip`` (final), ``best_model.zip`` (the checkpoint
:func:`select_checkpoint` keeps), ``progress.csv`` (SB3's training log), ``eval.csv`` (success
rate, collision rate and return on held-out seeds at every evaluation, the first row being
the initial policy), ``config.yaml`` (the resolved scenario config, as evaluations use it),
``recipe.yaml`` and ``meta.json`` (package versions, seed, time, the kept checkpoint).

Start from the law, keep the law: the policy's action head starts at zero (its deterministic
action is the zero action, the pure law, with an exploration spread of ``ppo.log_std_init``),
the initial policy is evaluated before training, and a later checkpoint replaces it only if
it succeeds more often without colliding more than ``eval.collision_budget`` above it.

Procedural layouts: the training envs draw layouts from ``layout.split: train`` (even layout
seeds); evaluations, and the saved config, from ``split: heldout`` (odd seeds).

PPO collects and learns from whole rollouts of ``ppo.n_steps`` steps of every robot sub-env
(``num_envs`` × robots), so a run trains ``timesteps`` rounded up to whole rollouts:
:func:`plan_training` says how many, before anything is built. A directory that already holds
a run is refused unless ``force`` (:func:`prepare_run_dir`).
"""

from __future__ import annotations

import json
import math
import platform
import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from formation_env import __version__
from formation_env.config import _format_errors, load_config, read_yaml_mapping
from formation_env.errors import ConfigError

__all__ = [
    "RUN_FILES",
    "TrainRecipe",
    "TrainingPlan",
    "evaluation_config",
    "list_recipes",
    "load_recipe",
    "make_model",
    "plan_training",
    "prepare_run_dir",
    "select_checkpoint",
    "train",
    "training_config",
]


class PPOConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)

    n_steps: Annotated[int, Field(ge=2)] = 128
    batch_size: Annotated[int, Field(ge=2)] = 1024
    n_epochs: Annotated[int, Field(ge=1)] = 5
    learning_rate: Annotated[float, Field(gt=0)] = 3.0e-4
    # "linear": the learning rate falls linearly to 0 over the run (SB3's progress_remaining),
    # which settles the policy instead of leaving it oscillating between evaluations
    lr_schedule: Literal["constant", "linear"] = "constant"
    gamma: Annotated[float, Field(gt=0, le=1)] = 0.99
    gae_lambda: Annotated[float, Field(gt=0, le=1)] = 0.95
    clip_range: Annotated[float, Field(gt=0)] = 0.2
    ent_coef: Annotated[float, Field(ge=0)] = 0.0
    vf_coef: Annotated[float, Field(gt=0)] = 0.5
    max_grad_norm: Annotated[float, Field(gt=0)] = 0.5
    use_sde: bool = False
    sde_sample_freq: int = -1
    net_arch: list[Annotated[int, Field(ge=1)]] = [64, 64]
    log_std_init: float = 0.0
    # tanh-squashed actions (gSDE only): without it the Gaussian mean drifts past the Box bounds,
    # where clipping hides the gradient, and the policy freezes at a saturated action
    squash_output: bool = False
    # a centralised critic (formation_env.agents.critic): the value function also sees every
    # robot's observation and the env's global state; the actor still acts on its own
    central_critic: bool = False
    # with central_critic: the actor also reads its teammates' observations and its index
    actor_team: bool = False
    # memory without a recurrent network (formation_env.agents.history): the policy reads its
    # last frame_stack observations, frame_stride steps apart (1: the current one only)
    frame_stack: Annotated[int, Field(ge=1, le=32)] = 1
    frame_stride: Annotated[int, Field(ge=1, le=1000)] = 1


class EvalConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)

    every: Annotated[int, Field(ge=1)] = 50_000
    episodes: Annotated[int, Field(ge=1)] = 32
    seed: int = 100_000  # held out: training rows are seeded from ``TrainRecipe.seed``
    # a checkpoint may be kept only if its collision rate is at most the initial policy's (the
    # pure law's) plus this; ``null``: no limit (see :func:`select_checkpoint`)
    collision_budget: Annotated[float, Field(ge=0, le=1)] | None = 0.05


class TrainRecipe(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)

    name: str
    scenario: str
    mode: Literal["lambda", "shaping", "velocity"] = "lambda"
    overrides: dict[str, Any] = {}
    num_envs: Annotated[int, Field(ge=1)] = 16
    timesteps: Annotated[int, Field(ge=1)] = 500_000
    seed: int = 0
    ppo: PPOConfig = PPOConfig()
    eval: EvalConfig = EvalConfig()

    @field_validator("name")
    @classmethod
    def _plain_name(cls, v: str) -> str:
        # the default run directory is runs/<name>: a name must not lead anywhere else
        if v in ("", ".", "..") or "/" in v or "\\" in v or v != v.strip():
            raise ValueError(
                "must be a plain folder name for runs/<name> (not empty, '.' or '..', no '/' or '\\')"
            )
        return v

    @model_validator(mode="after")
    def _team_needs_central(self) -> TrainRecipe:
        if self.ppo.actor_team and not self.ppo.central_critic:
            raise ValueError("ppo.actor_team: needs ppo.central_critic: true")
        return self

    @model_validator(mode="after")
    def _history_alone(self) -> TrainRecipe:
        if self.ppo.frame_stack > 1 and self.ppo.central_critic:
            raise ValueError("ppo.frame_stack: not with ppo.central_critic (the critic's input is one frame)")
        return self

    @model_validator(mode="after")
    def _squash_needs_sde(self) -> TrainRecipe:
        if self.ppo.squash_output and not self.ppo.use_sde:
            raise ValueError(
                "ppo.squash_output: needs ppo.use_sde: true (SB3 squashes only gSDE policies)"
            )
        return self

    def scenario_overrides(self) -> dict[str, Any]:
        return {**self.overrides, "control.mode": self.mode}


def _recipes_dir() -> Path:
    return Path(str(resources.files("formation_env._configs"))) / "train"


def list_recipes() -> list[str]:
    return sorted(p.stem for p in _recipes_dir().glob("*.yaml"))


def load_recipe(spec: str | Path | Mapping[str, Any], **changes: Any) -> TrainRecipe:
    """A recipe by name (``configs/train/NAME.yaml``), path or dict; ``changes`` override top-level fields."""
    if isinstance(spec, Mapping):
        raw = dict(spec)
    else:
        s, p = str(spec), Path(spec)
        if not (
            s.endswith((".yaml", ".yml")) or p.is_file() or (p.is_dir() and s not in list_recipes())
        ):
            p = _recipes_dir() / f"{s}.yaml"
            if not p.is_file():
                raise ConfigError(
                    f"recipe: unknown recipe {s!r}; expected one of {list_recipes()} or a YAML path"
                )
        raw = read_yaml_mapping(p, "recipe")
    raw.update({k: v for k, v in changes.items() if v is not None})
    try:
        recipe = TrainRecipe.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError("recipe: " + _format_errors(exc)) from None
    load_config(recipe.scenario, recipe.scenario_overrides())  # the scenario must load too
    return recipe


@dataclass(frozen=True)
class TrainingPlan:
    """What a PPO run trains: ``total`` robot steps, ``rollouts`` whole rollouts of ``rollout``
    robot steps each (``n_steps`` × ``num_envs`` envs × ``robots`` robots); ``requested`` is the
    recipe's ``timesteps``."""

    requested: int
    total: int
    rollout: int
    n_steps: int
    num_envs: int
    robots: int

    @property
    def rollouts(self) -> int:
        return self.total // self.rollout

    @property
    def rounded(self) -> bool:
        return self.total != self.requested

    def describe(self) -> str:
        """One clause for the CLI: the steps trained and, if rounded, from what and why."""
        shape = f"{self.n_steps} steps × {self.num_envs} envs × {self.robots} robots"
        if not self.rounded:
            return f"{self.total:,} steps ({self.rollouts} PPO rollouts of {shape})"
        return (
            f"{self.total:,} steps ({self.requested:,} rounded up to {self.rollouts} whole PPO "
            f"rollout{'s' if self.rollouts != 1 else ''} of {self.rollout:,} = {shape}: PPO "
            "collects and learns from whole rollouts only)"
        )


def plan_training(recipe: TrainRecipe, robots: int | None = None) -> TrainingPlan:
    """The steps a PPO run of ``recipe`` trains (``robots``: the scenario's count, else loaded)."""
    if robots is None:
        robots = load_config(recipe.scenario, recipe.scenario_overrides()).robots.count
    rollout = recipe.ppo.n_steps * recipe.num_envs * int(robots)
    total = math.ceil(recipe.timesteps / rollout) * rollout
    return TrainingPlan(
        recipe.timesteps, total, rollout, recipe.ppo.n_steps, recipe.num_envs, int(robots)
    )


#: what a run directory holds (``formation-env demo`` adds its table and video)
RUN_FILES = (
    "model.zip",
    "best_model.zip",
    "_eval_model.zip",
    "progress.csv",
    "eval.csv",
    "config.yaml",
    "recipe.yaml",
    "meta.json",
    "results.md",
    "episode.mp4",
)
#: directories a run holds (RLlib's checkpoint)
RUN_DIRS = ("checkpoint",)


def prepare_run_dir(out_dir: str | Path, *, force: bool = False) -> bool:
    """Make ``out_dir`` ready for a run; returns whether it held an earlier run (now removed).

    A directory holding any of :data:`RUN_FILES` is refused with a :class:`ConfigError` unless
    ``force``; then only those files are deleted (anything else in the directory stays).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {out} exists and is not a directory")
    old = [name for name in (*RUN_FILES, *RUN_DIRS) if (out / name).exists()] if out.is_dir() else []
    if old and not force:
        raise ConfigError(
            f"out: {out} already holds a training run ({', '.join(old)}); pass --force "
            "(force=True) to replace it, or choose another --out"
        )
    try:
        for name in old:
            if (out / name).is_dir():
                shutil.rmtree(out / name)
            else:
                (out / name).unlink()
        out.mkdir(parents=True, exist_ok=True)
        (out / ".write_test").write_text("")
        (out / ".write_test").unlink()
    except OSError as exc:
        raise ConfigError(f"out: cannot write to {out} ({exc.strerror})") from None
    return bool(old)


def training_config(cfg: Any) -> Any:
    """The config the training envs run: ``cfg`` with procedural layouts drawn from the training
    split (even layout seeds); evaluation and the saved config keep ``split: heldout``."""
    if getattr(cfg, "layout", None) is None:
        return cfg
    return load_config(cfg, {"layout.split": "train"})


def evaluation_config(cfg: Any) -> Any:
    """``cfg`` with procedural layouts drawn from the held-out split (odd layout seeds)."""
    if getattr(cfg, "layout", None) is None:
        return cfg
    return load_config(cfg, {"layout.split": "heldout"})


def select_checkpoint(
    history: list[tuple[int, float, float]], collision_budget: float | None = 0.05
) -> int:
    """Index of the checkpoint to keep from ``history``: (timesteps, success rate, collision
    rate) of each periodic evaluation on held-out seeds, the first being the initial policy.

    Eligible are the checkpoints whose collision rate is at most the first one's plus
    ``collision_budget`` (all of them when it is ``None``); among those the highest success
    rate wins, then the lower collision rate, then the later checkpoint. The initial policy is
    the pure law (:func:`~formation_env.agents.policies.start_from_law`) and always eligible, so
    the kept model never does worse than the law on the evaluation seeds.
    """
    if not history:
        raise ValueError("select_checkpoint: no evaluations")
    limit = math.inf if collision_budget is None else history[0][2] + collision_budget + 1e-12
    best = None
    for k, (steps, success, collision) in enumerate(history):
        key = (collision <= limit, success, -collision, steps)
        if best is None or key >= best[0]:
            best = (key, k)
    assert best is not None
    return best[1]


class _Linear:
    """SB3 schedule: ``rate`` × the fraction of the run still to go (1 at the start, 0 at the end)."""

    def __init__(self, rate: float) -> None:
        self.rate = rate

    def __call__(self, progress_remaining: float) -> float:
        return self.rate * progress_remaining


def make_model(recipe: TrainRecipe, venv: Any, *, verbose: int = 0) -> Any:
    """The recipe's PPO model on ``venv``, its action head zeroed so that it starts as the law.

    The deterministic action is then exactly the zero action for every observation (the pure
    law in ``lambda`` and ``shaping`` modes; standing still in the ``velocity`` ablation),
    with the exploration spread set by ``ppo.log_std_init``.
    """
    from formation_env.agents.policies import start_from_law
    from stable_baselines3 import PPO

    p = recipe.ppo
    policy: Any = "MlpPolicy"
    extra: dict[str, Any] = {}
    if p.central_critic:
        from formation_env.agents.critic import CentralCriticObs, CentralCriticPolicy

        inner = venv
        while not isinstance(inner, CentralCriticObs):
            inner = getattr(inner, "venv", None)
            if inner is None:
                raise ConfigError("ppo.central_critic: the env must be wrapped in CentralCriticObs")
        extra = {"local_obs_dim": inner.local_dim, "num_robots": inner.n, "actor_team": p.actor_team}
        policy = CentralCriticPolicy
    model = PPO(
        policy,
        venv,
        n_steps=p.n_steps,
        batch_size=p.batch_size,
        n_epochs=p.n_epochs,
        learning_rate=p.learning_rate if p.lr_schedule == "constant" else _Linear(p.learning_rate),
        gamma=p.gamma,
        gae_lambda=p.gae_lambda,
        clip_range=p.clip_range,
        ent_coef=p.ent_coef,
        vf_coef=p.vf_coef,
        max_grad_norm=p.max_grad_norm,
        use_sde=p.use_sde,
        sde_sample_freq=p.sde_sample_freq,
        policy_kwargs={
            "net_arch": list(p.net_arch),
            "log_std_init": p.log_std_init,
            "squash_output": p.squash_output,
            **extra,
        },
        seed=recipe.seed,
        device="cpu",
        verbose=verbose,
    )
    start_from_law(model.policy)
    if p.frame_stack > 1:  # saved with the model (SB3 keeps its attributes): SB3Policy stacks alike
        model.frame_history = {"frames": p.frame_stack, "stride": p.frame_stride}
    return model


def train(
    recipe: TrainRecipe,
    out_dir: str | Path,
    *,
    progress_bar: bool = False,
    verbose: int = 0,
    force: bool = False,
) -> Path:
    """Train PPO per ``recipe`` into ``out_dir``; returns the path of the best model.

    Trains :func:`plan_training`'s ``total`` steps (``timesteps`` rounded up to whole
    rollouts), so the progress bar counts to what is trained. An ``out_dir`` that already
    holds a run is refused unless ``force`` (:func:`prepare_run_dir`).
    """
    import torch
    from formation_env.agents.evaluate import evaluate, summarize
    from formation_env.agents.policies import SB3Policy
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecMonitor

    from formation_env.envs.vec import make_vec_env

    out = Path(out_dir)
    prepare_run_dir(out, force=force)
    torch.set_num_threads(1)  # small MLPs: threads cost more than they give on 2 cores
    overrides = recipe.scenario_overrides()
    cfg = load_config(recipe.scenario, overrides)
    plan = plan_training(recipe, cfg.robots.count)
    cfg = evaluation_config(cfg)  # evaluations and the saved config: held-out layouts
    (out / "config.yaml").write_text(yaml.safe_dump(cfg.model_dump(), sort_keys=False))
    (out / "recipe.yaml").write_text(yaml.safe_dump(recipe.model_dump(), sort_keys=False))
    venv = make_vec_env(training_config(cfg), recipe.num_envs, seed=recipe.seed)
    if recipe.ppo.central_critic:
        from formation_env.agents.critic import CentralCriticObs

        venv = CentralCriticObs(venv)
    if recipe.ppo.frame_stack > 1:
        from formation_env.agents.history import ObservationHistory

        venv = ObservationHistory(venv, recipe.ppo.frame_stack, recipe.ppo.frame_stride)
    venv = VecMonitor(venv)
    model = make_model(recipe, venv, verbose=verbose)
    model.set_logger(configure(str(out), ["csv"]))
    eval_path = out / "eval.csv"
    eval_path.write_text("timesteps,success_rate,collision_rate,return\n")
    history: list[tuple[int, float, float]] = []
    best = {"index": -1}

    class PeriodicEval(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_at = recipe.eval.every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_at:
                self.next_at += recipe.eval.every
                run_eval()
            return True

    def run_eval() -> None:
        tmp = out / "_eval_model.zip"
        model.save(str(tmp))
        res = evaluate(cfg, SB3Policy(tmp), episodes=recipe.eval.episodes, seed=recipe.eval.seed)
        s = summarize(res, recipe.scenario, recipe.name)
        with eval_path.open("a") as fh:
            fh.write(
                f"{model.num_timesteps},{s.success_rate[0]:.4f},{s.collision_rate[0]:.4f},{s.episode_return[0]:.4f}\n"
            )
        history.append((int(model.num_timesteps), s.success_rate[0], s.collision_rate[0]))
        pick = select_checkpoint(history, recipe.eval.collision_budget)
        if pick == len(history) - 1:  # the new checkpoint is the one to keep
            best["index"] = pick
            tmp.replace(out / "best_model.zip")
        else:
            tmp.unlink()

    t0 = time.time()
    run_eval()  # the initial policy: the pure law, the baseline every later checkpoint must beat
    # whole rollouts: SB3 would round up anyway, and its bar would then end past its total
    model.learn(plan.total, callback=PeriodicEval(), progress_bar=progress_bar)
    run_eval()
    model.save(str(out / "model.zip"))
    import stable_baselines3

    meta = {
        "formation_env": __version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "seed": recipe.seed,
        "timesteps": int(model.num_timesteps),
        "timesteps_requested": recipe.timesteps,
        "wall_time_s": round(time.time() - t0, 1),
        "best_eval_success": history[best["index"]][1],
        "best_eval_collision": history[best["index"]][2],
        "best_eval_timesteps": history[best["index"]][0],
        "initial_eval_success": history[0][1],
        "initial_eval_collision": history[0][2],
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    return out / "best_model.zip"
