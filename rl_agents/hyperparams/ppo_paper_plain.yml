# PPO on TrailerLoading-v0, paper scenario, Kalman filter, from scratch: the plain recipe that issue 24
# reported learning on paper (0 to 26 % training success in 16.7M steps on 0.1.0's defaults), with no
# curriculum and 0.1.0's reward (the "progress" preset). 128 boats of the native batched env x 128 steps
# = 16384 decisions per update at 10 Hz; observations and rewards normalised; gamma 0.995, lr 3e-4
# decaying linearly to 0, 20M steps. Seeds 0/1/2, paper, KF, seeds 0-199, deterministic: 28.0 / 24.0 /
# 27.0 %, IQM 26.3 %, 17-22 min of training wall time each, two at once on the 2 cores (planner: 54.0 %).
# Before (gamma 0.99, lr 3e-4 constant): 21.0 / 14.0 % (seeds 0/1).
#   atls train --algo ppo --config rl_agents/hyperparams/ppo_paper_plain.yml --seed 0 --out runs/ppo_plain_s0
TrailerLoading-v0:
  n_timesteps: !!float 2e7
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
    scenario: paper
    reward_weights: progress
