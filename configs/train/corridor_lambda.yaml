# PPO with a shared policy on corridor, control mode lambda.
#   formation-env train --recipe corridor_lambda
# The reward is the scenario's with progress measured along the shortest free path
# (geodesic) and weighted up, no action-energy cost, a light collision cost, and 16 lidar
# rays in the observation: with the scenario's own straight-line progress reward no random
# or gSDE rollout ever reached u_trap's goal, so PPO never saw success.
# The policy starts as the pure law (zero action head; the pure law already solves this
# scenario) with a small exploration spread, and training keeps a checkpoint only if it does
# at least as well on held-out seeds (eval.csv's first row is the initial policy).
name: corridor_lambda
scenario: corridor
mode: lambda
overrides:
  reward.progress_metric: geodesic
  reward.progress: 5.0
  reward.formation: 0.02
  reward.collision: 0.1
  reward.energy: 0.0
  reward.success: 30.0
  observation.lidar.rays: 16
num_envs: 16
timesteps: 1000000
seed: 0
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
  log_std_init: -2.5
  squash_output: true
eval:
  every: 100000
  episodes: 32
  seed: 100000
  collision_budget: 0.05
