# Variant of procedural_traps_lambda.yaml (same reward, PPO settings and seed) with a
# centralised critic: the value function also sees every robot's observation, the global state
# and the robot's index; the actor still acts on its own observation (formation_env.agents.critic).
#   formation-env train --recipe procedural_traps_lambda_central
# Kept checkpoint 0.80 success / 0.03 collisions on its 64 validation layouts, 0.77 / 0.07 on 100
# further held-out layouts (episode seeds 200000 + k) against the shipped model's 0.75 / 0.01:
# no gain (docs/procedural.md, "Learning on unseen layouts").
name: procedural_traps_lambda_central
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
  central_critic: true
eval:
  every: 100000
  episodes: 64
  seed: 100000
  collision_budget: 0.05
