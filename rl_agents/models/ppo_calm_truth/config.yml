# PPO, calm, true state: seed 0 of rl_agents/hyperparams/ppo_calm_truth.yml with -params gamma:0.998
# (13M steps, 729.5 s = 12.2 min of training wall time, beside a second training on the 2 cores).
# 0.1.0's reward: the "progress" preset, written here.
# atls evaluate --agent ppo:rl_agents/models/ppo_calm_truth --scenario calm --localization truth --episodes 200
#   -> 198/200 = 99.0 % (Wilson 95 % CI 96.4-99.7 %; 2 collisions)
TrailerLoading-v0:
  n_timesteps: 13000000.0
  policy: MlpPolicy
  n_envs: 128
  normalize: true
  n_steps: 128
  batch_size: 2048
  n_epochs: 5
  learning_rate: lin_3e-4
  gamma: 0.998
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: dict(log_std_init=-0.5, net_arch=[128, 128])
  env_kwargs:
    scenario: calm
    localization: truth
    reward_weights: progress
atls_train:
  algo: ppo
  seed: 0
  n_envs: 128
  n_timesteps: 13000000
  scenario: calm
  vec_env: native
  eval_seed: 10000
  eval_episodes: 100
  bc: null
  versions:
    python: 3.11.7
    atls_gym: 0.1.0
    gymnasium: 1.4.0
    stable_baselines3: 2.9.2
    torch: 2.13.0+cpu
    sb3_contrib: 2.9.2
  wall_time_s: 729.5
  timesteps_done: 13008896
  final_eval_success_rate: 0.99
  final_eval_mean_reward: 142.6649932861328
