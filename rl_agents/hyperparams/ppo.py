"""PPO hyper-parameters for rl-zoo3's ``--conf-file rl_agents.hyperparams.ppo`` (the data is ppo.yml)."""

from . import load

hyperparams = load("ppo")
