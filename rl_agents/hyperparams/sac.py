"""SAC hyper-parameters for rl-zoo3's ``--conf-file rl_agents.hyperparams.sac`` (the data is sac.yml)."""

from . import load

hyperparams = load("sac")
