"""PPO training throughput: RLlib on Ray with 1 and 2 env runners, beside the SB3 path, same run.

    python benchmarks/bench_rllib.py [--quick] [--scenario corridor] [--runners 1 2]

Needs the ``rllib`` extra (``pip install 'formation_env[rllib]'``). Every row trains PPO with
one shared policy on the same scenario with the same network ([64, 64], tanh), rollout size
(8192 robot transitions per update: 2048 env steps × 4 robots on corridor), minibatch 1024
and 5 epochs, and counts robot transitions (agent steps) per second of wall time, sampling
and learning together, after one warm-up iteration:

* SB3: ``formation_env.make_vec_env(scenario, 16)`` (one batched core, 16 envs × N robots in
  the driver) + stable-baselines3 PPO, torch on one thread (as ``formation-env train``);
* RLlib: new-API-stack PPO over ``ParallelPettingZooEnv(parallel_env(scenario))`` with K env
  runner processes (one env each, B = 1: RLlib steps PettingZoo envs one at a time) and the
  learner in the driver; kernels compiled once in the driver first
  (``formation_env.warmup``).

Ray starts locally (or joins ``RAY_ADDRESS``). Numbers depend on the machine and its load:
compare rows of one run.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import print_table

import formation_env

ROLLOUT = 8192  # robot transitions per PPO update
MINIBATCH = 1024
EPOCHS = 5
NET = [64, 64]


def sb3_rate(scenario: str, iterations: int) -> float:
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    venv = formation_env.make_vec_env(scenario, 16, seed=0)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=ROLLOUT // venv.num_envs,
        batch_size=MINIBATCH,
        n_epochs=EPOCHS,
        policy_kwargs={"net_arch": NET},
        device="cpu",
        verbose=0,
    )
    model.learn(ROLLOUT)  # warm-up: one rollout and update
    total = iterations * ROLLOUT
    t0 = time.perf_counter()
    model.learn(total, reset_num_timesteps=False)
    return total / (time.perf_counter() - t0)


def rllib_rate(scenario: str, runners: int, iterations: int) -> tuple[float, float]:
    """(transitions/s, seconds to build the algorithm incl. starting the runners)."""
    from formation_env.agents.rllib import POLICY_ID, build_config
    from formation_env.agents.train import load_recipe

    cfg = formation_env.load_config(scenario)
    recipe = load_recipe(
        {
            "name": "bench",
            "scenario": scenario,
            "ppo": {"batch_size": MINIBATCH, "n_epochs": EPOCHS, "net_arch": NET},
        }
    )
    robots = formation_env.parallel_env(scenario).max_num_agents
    t0 = time.perf_counter()
    algo = build_config(
        recipe, cfg, num_env_runners=runners, train_batch_size=ROLLOUT // robots
    ).build_algo()
    built = time.perf_counter() - t0

    def steps(result) -> int:
        return int(result["env_runners"]["num_module_steps_sampled_lifetime"][POLICY_ID])

    try:
        start = steps(algo.train())  # warm-up iteration
        t0 = time.perf_counter()
        for _ in range(iterations):
            result = algo.train()
        rate = (steps(result) - start) / (time.perf_counter() - t0)
    finally:
        algo.stop()
    return rate, built


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="2 timed iterations instead of 5")
    ap.add_argument("--scenario", default="corridor")
    ap.add_argument("--runners", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    iterations = 2 if args.quick else 5
    compile_s = formation_env.warmup(scenarios=[args.scenario])
    from formation_env.agents.rllib import init_ray

    init_ray()
    import ray

    rows = []
    ours = sb3_rate(args.scenario, iterations)
    rows.append(
        ["SB3 PPO, make_vec_env (16 envs, in the driver)", "–", f"{ours:,.0f}", "1.00", "–"]
    )
    for k in args.runners:
        rate, built = rllib_rate(args.scenario, k, iterations)
        rows.append(
            [f"RLlib PPO, {k} env runner{'s' if k > 1 else ''}", k, f"{rate:,.0f}",
             f"{rate / ours:.2f}", f"{built:.1f}"]
        )  # fmt: skip
    robots = formation_env.parallel_env(args.scenario).max_num_agents
    print(
        f"\nPPO training on {args.scenario} ({robots} robots), {iterations} timed iterations of "
        f"{ROLLOUT:,} robot transitions, net {NET}, minibatch {MINIBATCH}, {EPOCHS} epochs "
        f"(kernel warm-up in the driver: {compile_s:.1f} s; ray {ray.__version__}):\n"
    )
    print_table(
        ["path", "env runners", "transitions/s", "ratio to SB3", "build s (incl. runners)"], rows
    )


if __name__ == "__main__":
    main()
