# PPO with a shared policy on unicycle_line, control mode lambda.
# formation-env train --recipe unicycle_line_lambda
name: unicycle_line_lambda
scenario: unicycle_line
mode: lambda
overrides:
  reward.energy: 0.0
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
  log_std_init: 0.0
eval:
  every: 50000
  episodes: 32
  seed: 100000
