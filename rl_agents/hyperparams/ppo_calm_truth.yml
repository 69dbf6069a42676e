# PPO on TrailerLoading-v0, calm scenario, true state (localization "truth"): the recipe of issue 24.
# 128 boats of the native batched env (atls train --vec native, PPO's default) x 128 steps = 16384
# decisions per update, at the env's 10 Hz (no action repeat); observations and rewards normalised.
# 0.1.0's reward (the "progress" preset), gamma 0.995, lr 3e-4 decaying linearly to 0, 13M steps.
# Seeds 0/1/2, calm, true state, seeds 0-199, deterministic: 96.5 / 97.0 / 97.0 %, IQM 96.8 %, in 634 /
# 881 / 643 s of training wall time, two trainings at once on the 2 cores (README "Trained models").
# Before (gamma 0.99, lr 3e-4 constant, 6M steps): 97.0 / 94.0 / 95.5 %, IQM 95.5 %, 25-27 min.
#   atls train --algo ppo --config rl_agents/hyperparams/ppo_calm_truth.yml --seed 0 --out runs/ppo_calm_s0
TrailerLoading-v0:
  n_timesteps: !!float 1.3e7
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
  policy_kwargs: "dict(log_std_init=-0.5, net_arch=[128, 128])"
  env_kwargs:
    scenario: calm
    localization: truth
    reward_weights: progress
