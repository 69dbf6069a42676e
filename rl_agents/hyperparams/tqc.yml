# TQC (sb3-contrib) on TrailerLoading-v0, in rl-zoo3's format; as sac.yml plus TQC's quantile critics.
TrailerLoading-v0:
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  n_envs: 1
  normalize: "dict(norm_obs=True, norm_reward=False)"
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  gamma: 0.99
  tau: 0.01
  learning_starts: 5000
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  top_quantiles_to_drop_per_net: 2
  policy_kwargs: "dict(net_arch=[256, 256], n_critics=2)"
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
