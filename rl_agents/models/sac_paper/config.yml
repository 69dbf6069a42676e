TrailerLoading-v0:
  n_timesteps: 60000.0
  policy: MlpPolicy
  n_envs: 1
  normalize: dict(norm_obs=True, norm_reward=False)
  learning_rate: 0.0001
  buffer_size: 100000
  batch_size: 256
  gamma: 0.995
  tau: 0.005
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 1
  ent_coef: 0.01
  policy_kwargs: dict(net_arch=[256, 256])
atls_train:
  algo: sac
  seed: 0
  n_envs: 1
  n_timesteps: 60000
  scenario: paper
  eval_seed: 10000
  eval_episodes: 10
  bc:
    teacher: mpc
    episodes: 80
    demos: null
    scenario: null
    only_successful: true
    epochs: 30
    batch_size: 256
    learning_rate: 0.001
    dagger_rounds: 2
    dagger_episodes: 40
    workers: 2
    dagger_clone_successes:
    - 7
    - 4
    losses:
    - 0.05082034546405111
    - 0.03412007778302912
    - 0.029723810062832756
    - 0.02718506730645052
    - 0.024909000076730227
    - 0.023838648968416302
    - 0.022485857767675324
    - 0.021667966330866657
    - 0.021095711533826354
    - 0.020162530796699808
    - 0.019798044221384693
    - 0.0191164115841772
    - 0.018575407740119895
    - 0.018384631019806412
    - 0.018254036982583193
    - 0.017539062620297443
    - 0.017138798748718015
    - 0.016786025792433077
    - 0.016461132674725067
    - 0.016307034814250016
    - 0.01612990677612725
    - 0.01578513915676952
    - 0.015438764241980459
    - 0.015671071589997723
    - 0.015214591201381578
    - 0.015011231230855683
    - 0.014638554581227942
    - 0.014614323403683536
    - 0.014647032917791862
    - 0.014477397277477448
    wall_time_s: 1825.2
  versions:
    python: 3.11.7
    atls_gym: 0.1.0
    gymnasium: 1.4.0
    stable_baselines3: 2.9.2
    torch: 2.13.0+cpu
    sb3_contrib: 2.9.2
  wall_time_s: 1452.7
  timesteps_done: 60000
  final_eval_success_rate: 0.0
  final_eval_mean_reward: -46.4563272
