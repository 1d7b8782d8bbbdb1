# The demo: a short PPO run on u_trap (lambda mode), small enough for a few minutes on 2 cores.
# It starts as the pure law and keeps the best checkpoint of six held-out evaluations among
# those colliding at most 0.05 more often than the law (the earlier demo reached the goal in
# 32/32 episodes but collided in 59%); the collision cost is 0.3 rather than 0.1 for that.
#   formation-env demo   (or: formation-env train --recipe demo)
# The reward is the scenario's with progress measured along the shortest free path
# (geodesic) and weighted up, no action-energy cost, a collision cost, and 16 lidar
# rays in the observation: with the scenario's own straight-line progress reward no random
# or gSDE rollout ever reached u_trap's goal, so PPO never saw success.
name: demo
scenario: u_trap
mode: lambda
overrides:
  reward.progress_metric: geodesic
  reward.progress: 5.0
  reward.formation: 0.02
  reward.collision: 0.3
  reward.energy: 0.0
  reward.success: 30.0
  observation.lidar.rays: 16
num_envs: 16
timesteps: 600000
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
