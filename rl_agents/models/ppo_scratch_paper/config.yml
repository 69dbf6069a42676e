# PPO from scratch, paper, Kalman filter: seed 0 of rl_agents/hyperparams/ppo_paper_plain.yml (20M steps,
# gamma 0.995, lr 3e-4 decaying linearly to 0, no curriculum; 1269.9 s = 21.2 min of training wall time,
# beside a second training on the 2 cores). 0.1.0's reward: the "progress" preset, written here.
# atls evaluate --agent ppo:rl_agents/models/ppo_scratch_paper --episodes 200
#   -> 56/200 = 28.0 % (Wilson 95 % CI 22.2-34.6 %; collision 98, grounded 42, misaligned 4)
TrailerLoading-v0:
  n_timesteps: 20000000.0
  policy: MlpPolicy
  n_envs: 128
  normalize: true
  n_steps: 128
  batch_size: 2048
  n_epochs: 5
  learning_rate: lin_3e-4
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: dict(log_std_init=-0.5, net_arch=[128, 128])
  env_kwargs:
    scenario: paper
    reward_weights: progress
atls_train:
  algo: ppo
  seed: 0
  n_envs: 128
  n_timesteps: 20000000
  scenario: paper
  vec_env: native
  eval_seed: 10000
  eval_episodes: 50
  bc: null
  versions:
    python: 3.11.7
    atls_gym: 0.1.0
    gymnasium: 1.4.0
    stable_baselines3: 2.9.2
    torch: 2.13.0+cpu
    sb3_contrib: 2.9.2
  wall_time_s: 1269.9
  timesteps_done: 20004864
  final_eval_success_rate: 0.28
  final_eval_mean_reward: 65.0743408203125
