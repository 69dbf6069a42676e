# PPO on TrailerLoading-v0, calm scenario, true state, with the "guided" reward: the shaped reward plus
# 0.2 per metre of progress (atls_gym.reward.REWARD_PRESETS). As ppo_calm_truth.yml otherwise: 128 native
# boats x 128 steps, batch 2048, 5 epochs, gamma 0.995 (the shaping's), lr 3e-4 decaying linearly, 10M steps.
# Seeds 0/1/2, calm, true state, seeds 0-199, deterministic: 98.0 / 92.0 / 59.5 %, IQM 83.2 % (CI 59.5-98.0 %),
# in 720 / 909 / 914 s of training wall time (two or three trainings at once); seed 2 was still rising.
# The slope the shaped reward lacks (benchmarks/reward_landscape.py), but less even than "progress" (96.8 %).
#   atls train --algo ppo --config rl_agents/hyperparams/ppo_calm_guided.yml --seed 0 --out runs/ppo_calm_guided_s0
TrailerLoading-v0:
  n_timesteps: !!float 1e7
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
    reward_weights: guided
