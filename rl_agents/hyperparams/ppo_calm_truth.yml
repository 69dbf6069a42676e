# PPO on TrailerLoading-v0, calm scenario, true state (localization "truth"): the recipe of issue 24.
# 128 boats of the native batched env (atls train --vec native, PPO's default) x 128 steps = 16384
# decisions per update, at the env's 10 Hz (no action repeat); observations and rewards normalised.
# The reward of version 0.1.0 (the "progress" preset, with gamma 0.99), the one this recipe was measured
# with (README "Trained models").
#   atls train --algo ppo --config rl_agents/hyperparams/ppo_calm_truth.yml --seed 0 --out runs/ppo_calm_s0
TrailerLoading-v0:
  n_timesteps: !!float 6e6
  policy: MlpPolicy
  n_envs: 128
  normalize: true
  n_steps: 128
  batch_size: 2048
  n_epochs: 5
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-0.5, net_arch=[128, 128])"
  env_kwargs:
    scenario: calm
    localization: truth
    reward_weights: progress
