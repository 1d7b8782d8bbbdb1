"""Front ends over the batched core: PettingZoo parallel and AEC, centralised Gymnasium."""

from formation_env.envs.core import CoreState, FormationCore, StepOutput, observation_layout
from formation_env.envs.gym_env import CentralizedFormationEnv, register_envs
from formation_env.envs.parallel import FormationParallelEnv, parallel_env

__all__ = [
    "CentralizedFormationEnv",
    "CoreState",
    "FormationCore",
    "FormationParallelEnv",
    "StepOutput",
    "observation_layout",
    "parallel_env",
    "register_envs",
]
