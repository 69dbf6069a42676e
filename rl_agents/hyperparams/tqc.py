"""TQC hyper-parameters for rl-zoo3's ``--conf-file rl_agents.hyperparams.tqc`` (the data is tqc.yml)."""

from . import load

hyperparams = load("tqc")
