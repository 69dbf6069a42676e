# PPO, paper, Kalman filter, from scratch: seed 0 of rl_agents/hyperparams/ppo_paper_plain.yml (20M steps, 24 min on
# the 2 cores; no curriculum, 0.1.0's reward). Seeds 0-199 of paper, deterministic: 42/200 = 21.0 % loaded:
# python benchmarks/rl_vs_mpc.py --agent ppo:rl_agents/models/ppo_scratch_paper --episodes 200
TrailerLoading-v0:
  n_timesteps: 20000000.0
  policy: MlpPolicy
  n_envs: 128
  normalize: true
  n_steps: 128
  batch_size: 2048
  n_epochs: 5
  learning_rate: 0.0003
  gamma: 0.99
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
  wall_time_s: 1431.5
  timesteps_done: 20004864
  final_eval_success_rate: 0.18
  final_eval_mean_reward: 48.169830322265625
