# The procedural_traps_lambda recipe with a short memory: the policy reads its last 4
# observations, 10 steps (0.5 s) apart (ppo.frame_stack / frame_stride,
# formation_env.agents.history), so a robot can tell a trap it is entering from one it has
# backed out of.
#   formation-env train --recipe procedural_traps_lambda_memory [--seed 2]
# Alone it does not beat the memoryless recipe on fresh layouts (seed 1: 0.72 success, 0.13
# collisions on episode seeds 200000 + k); it fails on other layouts, which is what
# models/procedural_traps_lambda.ensemble.yaml uses (docs/procedural.md).
name: procedural_traps_lambda_memory
scenario: procedural_traps
mode: lambda
overrides:
  reward.progress_metric: geodesic
  reward.geodesic_resolution: 0.1
  reward.progress: 5.0
  reward.formation: 0.02
  reward.collision: 0.45
  reward.energy: 0.0
  reward.success: 30.0
num_envs: 16
timesteps: 3000000
seed: 1
ppo:
  n_steps: 128
  batch_size: 1024
  n_epochs: 5
  learning_rate: 3.0e-4
  gamma: 0.995
  gae_lambda: 0.95
  use_sde: true
  sde_sample_freq: -1
  net_arch: [64, 64]
  log_std_init: -1.5
  squash_output: true
  frame_stack: 4
  frame_stride: 10
eval:
  every: 100000
  episodes: 64
  seed: 100000
  collision_budget: 0.05
