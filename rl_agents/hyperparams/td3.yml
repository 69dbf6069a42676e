# TD3 on TrailerLoading-v0, in rl-zoo3's format; Gaussian exploration noise on the normalised action.
# Action repeat, gamma and curriculum as in sac.yml.
TrailerLoading-v0:
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  n_envs: 1
  normalize: "dict(norm_obs=True, norm_reward=False)"
  learning_rate: !!float 1e-3
  buffer_size: 300000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  learning_starts: 10000
  train_freq: 1
  gradient_steps: 1
  noise_type: normal
  noise_std: 0.2
  policy_kwargs: "dict(net_arch=[256, 256])"
  env_wrapper:
    - rl_agents.curriculum.CurriculumWrapper
    - rl_agents.wrappers.ActionRepeat:
        repeat: 4
  callback:
    - rl_agents.curriculum.CurriculumCallback:
        start: 0.0
        ramp_timesteps: 800000
        success_threshold: 0.6
        increment: 0.1
        window: 20
