TrailerLoading-v0:
  n_timesteps: 1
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
  n_timesteps: 1
  scenario: paper
  eval_seed: 10000
  eval_episodes: 10
  bc:
    teacher: mpc
    episodes: 20
    demos: runs/sac_s0/demonstrations.npz
    scenario: null
    only_successful: true
    epochs: 30
    batch_size: 256
    learning_rate: 0.001
    dagger_rounds: 0
    dagger_episodes: 20
    workers: 1
    losses:
    - 0.13043962186717753
    - 0.07680510255968404
    - 0.05846252388749861
    - 0.04828314198419173
    - 0.04276472137513819
    - 0.0384384603063069
    - 0.03515007070603091
    - 0.03299523777944329
    - 0.03075370078856878
    - 0.029704410698087755
    - 0.02820212659728534
    - 0.02724369786005965
    - 0.026176690315684478
    - 0.025539227930722063
    - 0.024705630282212142
    - 0.02466315693202583
    - 0.02394764135955112
    - 0.02316723090784607
    - 0.023030234725817153
    - 0.02242567698960321
    - 0.022330852475178162
    - 0.021721934385714715
    - 0.02156083586090808
    - 0.02149224332901391
    - 0.020688748701766086
    - 0.021126259106146544
    - 0.02036745425957519
    - 0.02000317283685932
    - 0.020017406565172185
    - 0.019720915500233645
    wall_time_s: 65.1
  versions:
    python: 3.11.7
    atls_gym: 0.1.0
    gymnasium: 1.4.0
    stable_baselines3: 2.9.2
    torch: 2.13.0+cpu
    sb3_contrib: 2.9.2
  wall_time_s: 19.6
  timesteps_done: 1
  final_eval_success_rate: null
  final_eval_mean_reward: null
