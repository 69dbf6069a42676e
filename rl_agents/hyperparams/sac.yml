# SAC on TrailerLoading-v0, in rl-zoo3's format (atls train, or rl_zoo3.train --conf-file).
# Timesteps are agent decisions: with ActionRepeat(repeat=4) each is 0.4 s (4 control steps), so
# gamma 0.99 per decision looks ~40 s ahead. The curriculum starts on "calm" and moves towards the
# env's scenario ("paper" by default) when 60 % of the last 20 training episodes load, and at the
# latest linearly by 800k timesteps.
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
