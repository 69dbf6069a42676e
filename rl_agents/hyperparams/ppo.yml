# PPO on TrailerLoading-v0, in rl-zoo3's format. 8 envs x 512 steps = 4096 decisions per update;
# observations and rewards normalised (the +100 / -25 terminal rewards would dominate the value loss).
# Action repeat, gamma and curriculum as in sac.yml, the ramp stretched to PPO's larger budget.
TrailerLoading-v0:
  n_timesteps: !!float 3e6
  policy: MlpPolicy
  n_envs: 8
  normalize: true
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-1.0, net_arch=dict(pi=[256, 256], vf=[256, 256]))"
  env_wrapper:
    - rl_agents.curriculum.CurriculumWrapper
    - rl_agents.wrappers.ActionRepeat:
        repeat: 4
  callback:
    - rl_agents.curriculum.CurriculumCallback:
        start: 0.0
        ramp_timesteps: 2400000
        success_threshold: 0.6
        increment: 0.1
        window: 40
