"""TD3 hyper-parameters for rl-zoo3's ``--conf-file rl_agents.hyperparams.td3`` (the data is td3.yml)."""

from . import load

hyperparams = load("td3")
