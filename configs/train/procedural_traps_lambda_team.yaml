# Variant of procedural_traps_lambda.yaml with a centralised critic, an actor that also reads
# its teammates' observations (ppo.actor_team) and a learning rate decayed linearly to zero.
#   formation-env train --recipe procedural_traps_lambda_team
# Kept checkpoint 0.83 success / 0.00 collisions on its 64 validation layouts, 0.75 / 0.03 on 100
# further held-out layouts (episode seeds 200000 + k): no gain over the shipped model
# (docs/procedural.md, "Learning on unseen layouts").
name: procedural_traps_lambda_team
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
  lr_schedule: linear
  gamma: 0.995
  gae_lambda: 0.95
  use_sde: true
  sde_sample_freq: -1
  net_arch: [64, 64]
  log_std_init: -1.5
  squash_output: true
  central_critic: true
  actor_team: true
eval:
  every: 100000
  episodes: 64
  seed: 100000
  collision_budget: 0.05
