"""Baselines, training and evaluation for formation_env (stable-baselines3 first).

* :mod:`formation_env.agents.policies` — the pure law, random, a hand-written heuristic, and SB3 models,
  all as batched policies ``obs (M, obs_dim) -> actions (M, action_dim)`` over robot sub-envs.
* :mod:`formation_env.agents.evaluate` — seeded evaluation with confidence intervals.
* :mod:`formation_env.agents.train` — PPO with a shared policy on the batched VecEnv, from YAML recipes.
"""

from formation_env.agents.policies import (
    EnsemblePolicy,
    HeuristicPolicy,
    Policy,
    PurePolicy,
    RandomPolicy,
    SB3Policy,
    make_policy,
)

__all__ = ["EnsemblePolicy", "HeuristicPolicy", "Policy", "PurePolicy", "RandomPolicy", "SB3Policy", "make_policy"]
