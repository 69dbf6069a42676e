# PPO fine-tuning a behaviour-cloned policy (atls train --config rl_agents/hyperparams/ppo_bc.yml
# --bc-demos ...; benchmarks/rl_vs_mpc.md). 10 Hz decisions (the clone's rate), gamma 0.995 (~20 s), no
# curriculum; a narrow initial action noise (std 0.14) and a low learning rate keep PPO near the clone
# while the value function, which starts untrained, catches up.
TrailerLoading-v0:
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  n_envs: 8
  normalize: true
  n_steps: 512
  batch_size: 256
  n_epochs: 5
  learning_rate: !!float 3e-5
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.1
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-2.0, net_arch=dict(pi=[256, 256], vf=[256, 256]))"
