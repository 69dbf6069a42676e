# SAC fine-tuning a behaviour-cloned actor (atls train --config rl_agents/hyperparams/sac_bc.yml
# --bc-demos ...; benchmarks/rl_vs_mpc.md). The clone acts at 10 Hz like its teacher, so no action repeat,
# and gamma 0.995 per 0.1 s step looks ~20 s ahead. No curriculum: the clone starts on `paper`. A fixed small
# entropy weight and a low learning rate keep the early updates (an untrained critic) from undoing the clone.
TrailerLoading-v0:
  n_timesteps: !!float 6e4
  policy: MlpPolicy
  n_envs: 1
  normalize: "dict(norm_obs=True, norm_reward=False)"
  learning_rate: !!float 1e-4
  buffer_size: 100000
  batch_size: 256
  gamma: 0.995
  tau: 0.005
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 1
  ent_coef: 0.01
  policy_kwargs: "dict(net_arch=[256, 256])"
