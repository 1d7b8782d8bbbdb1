# PPO with a shared policy on u_trap, control mode lambda.
#   formation-env train --recipe u_trap_lambda
# The reward is the scenario's with progress measured along the shortest free path
# (geodesic) and weighted up, no action-energy cost, a light collision cost, and 16 lidar
# rays in the observation: with the scenario's own straight-line progress reward no random
# or gSDE rollout ever reached u_trap's goal, so PPO never saw success.
# The policy starts as the pure law (zero action head) with a wide exploration spread (the
# law stalls here, so exploration has to find the way round); training keeps the checkpoint
# with the best held-out success among those colliding at most 0.05 more than the law.
name: u_trap_lambda
scenario: u_trap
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
timesteps: 1500000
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
  log_std_init: -1.0
  squash_output: true
eval:
  every: 100000
  episodes: 32
  seed: 100000
  collision_budget: 0.05
