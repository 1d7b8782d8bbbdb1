"""Batched VecEnv throughput and PPO training speed, beside MPE2 through SuperSuit in the same run.

    python benchmarks/bench_vec.py [--quick]

1. ``make_vec_env`` env-steps/s (one env-step = every robot of one env acting once) for 4
   robots (corridor) at B ∈ {1, 64, 1024} and 10 robots (swarm with robots.count=10) at
   B = 1024, with random actions. VMAS and JaxMARL, measured in the same run, are in
   ``benchmarks/bench_peers.py``.
2. SB3 PPO training transitions/s on corridor (B = 16 envs × 4 robots) beside SB3 PPO on
   MPE2 ``simple_spread`` (N = 4, 16 envs via SuperSuit) with the same network and rollout
   size (n_steps = 128 × 64 sub-envs = 8192 transitions, batch 1024, 5 epochs), if mpe2 and
   supersuit are installed (``simple_spread_v4`` in mpe2 ≥ 1.2, ``simple_spread_v3`` before:
   whichever it has; the table says which).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _peers import INSTALL, _mpe2_spread
from _util import print_table

import formation_env


def vec_rate(scenario: str, b: int, steps: int, overrides=None, repeats: int = 3) -> float:
    ov = {"episode.terminate_on_success": False, "episode.max_cycles": 10**6, **(overrides or {})}
    venv = formation_env.make_vec_env(scenario, b, seed=0, overrides=ov)
    venv.reset()
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, (venv.num_envs, venv.action_space.shape[0])).astype(np.float32) for _ in range(8)]
    for k in range(3):
        venv.step(acts[k])
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for k in range(steps):
            venv.step(acts[k % 8])
        rates.append(b * steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def ppo_rate(make_venv, total: int) -> float:
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    venv = make_venv()
    n_sub = venv.num_envs
    model = PPO("MlpPolicy", venv, n_steps=8192 // n_sub, batch_size=1024, n_epochs=5,
                policy_kwargs={"net_arch": [64, 64]}, device="cpu", verbose=0)
    model.learn(8192)  # warm-up: one rollout and update
    t0 = time.perf_counter()
    model.learn(total, reset_num_timesteps=False)
    return total / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--robot-contact", nargs="+", default=[None], choices=["off", "stop", "slide"],
                    help="one env-steps/s table row per world.robot_contact mode (off: as before solid robots)")
    ap.add_argument("--no-ppo", action="store_true", help="skip the PPO table")
    args = ap.parse_args()
    steps = {1: 200, 64: 60, 1024: 10} if args.quick else {1: 1000, 64: 200, 1024: 30}
    rows = []
    for mode in args.robot_contact:
        ov = {} if mode is None else {"world.robot_contact": mode}
        tag = "" if mode is None else f" [robot_contact {mode}]"
        for b in (1, 64, 1024):
            rows.append(["corridor" + tag, 4, b, f"{vec_rate('corridor', b, steps[b], ov):,.0f}"])
        swarm = vec_rate("swarm", 1024, steps[1024], {"robots.count": 10, **ov})
        rows.append(["swarm, 10 robots" + tag, 10, 1024, f"{swarm:,.0f}"])
    print("make_vec_env env-steps/s (random actions):\n")
    print_table(["scenario", "robots", "B", "env-steps/s"], rows)

    if args.no_ppo:
        return
    total = 16_384 if args.quick else 65_536
    prow = []
    ours = ppo_rate(lambda: formation_env.make_vec_env("corridor", 16, seed=0), total)
    prow.append(["formation_env corridor (4 robots, 16 envs)", f"{ours:,.0f}", "1.00"])
    try:
        import supersuit as ss

        spread = _mpe2_spread()
    except ImportError:
        prow.append([f"MPE2 / SuperSuit not installed ({INSTALL['mpe2']} supersuit)", "–", "–"])
    else:
        version = spread.__name__.split(".")[-1]

        def mpe():
            env = spread.parallel_env(N=4, max_cycles=25, continuous_actions=True)
            return ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 16, num_cpus=0,
                                         base_class="stable_baselines3")

        theirs = ppo_rate(mpe, total)
        prow.append([f"MPE2 {version} via SuperSuit (4 agents, 16 envs)", f"{theirs:,.0f}", f"{theirs / ours:.2f}"])
        prow[0][2] = f"{ours / theirs:.2f} × MPE2"
    print(f"\nSB3 PPO training, {total:,} transitions, same network and rollout size:\n")
    print_table(["env", "transitions/s", "ratio"], prow)


if __name__ == "__main__":
    main()
