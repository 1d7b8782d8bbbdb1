"""TorchRL's PettingZooWrapper over the parallel env keeps every info (it builds its info spec
from the reset infos). Needs torchrl; skipped with the reason where it is not installed
(``.ci/run`` runs it in its optional-dependency venv)."""

from __future__ import annotations

import importlib.util
import warnings

import numpy as np
import pytest

import formation_env

pytestmark = [
    pytest.mark.optional_deps,
    pytest.mark.skipif(
        importlib.util.find_spec("torchrl") is None,
        reason="torchrl is not installed (pip install 'formation_env[torchrl]'); "
        ".ci/run's optional-dependency venv runs this test",
    ),
]


def test_pettingzoo_wrapper_rolls_out_50_steps_with_infos():
    import torch
    from torchrl.envs import PettingZooWrapper

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "tested with PettingZoo 1.24.3"
        env = PettingZooWrapper(
            env=formation_env.parallel_env("corridor"), return_state=True, seed=0
        )
    group = next(iter(env.group_map))
    assert env.group_map[group] == [f"robot_{i}" for i in range(4)]
    td = env.rollout(50)
    assert td.batch_size == torch.Size([50])
    info = td["next", group, "info"]
    step_info = formation_env.parallel_env("corridor")
    step_info.reset(seed=0)
    keys = set(step_info.step({a: np.zeros(2, np.float32) for a in step_info.agents})[4]["robot_0"])
    assert set(info.keys()) == keys  # every step info, none dropped
    # the values are the env's: residuals at round-off, clearances positive, rewards = terms
    assert float(info["holonomic_residual"].abs().max()) <= 1e-6
    assert float(info["clearance"].min()) > 0
    terms = sum(info[k] for k in keys if k.startswith("reward_"))
    torch.testing.assert_close(terms, td["next", group, "reward"].squeeze(-1), rtol=1e-5, atol=1e-6)
    assert td["next", "state"].shape == (50, step_info.state_space.shape[0])
