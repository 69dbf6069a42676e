"""Stable-Baselines3 agents for ``TrailerLoading-v0``: training (``atls train``), sweeps (``atls tune``), loading.

:func:`load_agent` turns ``"ALGO:PATH"`` into an agent with SB3's ``predict``; :func:`rl_agents.train.train`
trains one from the rl-zoo3 hyper-parameter files in ``rl_agents/hyperparams/``. Importing this package
imports neither torch nor the rl extra's other packages (the ``atls`` command line imports it to build its
parser).
"""

from __future__ import annotations

from typing import Any

__all__ = ["ALGOS", "load_agent", "RLAgent"]


ALGOS: dict[str, tuple[str, str]] = {
    "sac": ("stable_baselines3", "SAC"),
    "td3": ("stable_baselines3", "TD3"),
    "ppo": ("stable_baselines3", "PPO"),
    "tqc": ("sb3_contrib", "TQC"),
}
"""Algorithm name -> (module, class); imported on first use. Defined here, not in :mod:`rl_agents.config`,
so that the ``atls`` command line lists ``train`` and ``tune`` without the rl extra (pyyaml among it)."""


def __getattr__(name: str) -> Any:
    if name in ("load_agent", "RLAgent"):
        from . import agent

        return getattr(agent, name)
    raise AttributeError(f"module 'rl_agents' has no attribute {name!r}")
