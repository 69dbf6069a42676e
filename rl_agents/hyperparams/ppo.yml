# PPO on TrailerLoading-v0 (paper, Kalman filter), in rl-zoo3's format: the recipe of issue 24 on the
# native batched env (atls train --vec native, PPO's default). 128 boats x 128 steps = 16384 decisions
# per update at the env's 10 Hz (no action repeat: the native env takes none); observations and rewards
# normalised. The reverse curriculum (rl_agents.curriculum, easy end "trailer") starts the boats lined up
# a few metres behind the mouth and widens the starts toward paper by 0.05 each time 50 % of the last 256
# episodes started at the frontier loaded; 20 % of the episodes replay easier starts. gamma 0.995: the
# discount of the reward's shaping (atls_gym.reward), so that it keeps the best policy.
TrailerLoading-v0:
  n_timesteps: !!float 2e7
  policy: MlpPolicy
  n_envs: 128
  normalize: true
  n_steps: 128
  batch_size: 2048
  n_epochs: 5
  learning_rate: !!float 3e-4
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-0.5, net_arch=[128, 128])"
  env_wrapper:
    - rl_agents.curriculum.CurriculumWrapper:
        easy: trailer
        replay: 0.2
  callback:
    - rl_agents.curriculum.CurriculumCallback:
        start: 0.0
        success_threshold: 0.5
        increment: 0.05
        window: 256
