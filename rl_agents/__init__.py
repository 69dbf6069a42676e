"""Stable-Baselines3 agents for ``TrailerLoading-v0``: training (``atls train``), sweeps (``atls tune``), loading.

:func:`load_agent` turns ``"ALGO:PATH"`` into an agent with SB3's ``predict``; :func:`rl_agents.train.train`
trains one from the rl-zoo3 hyper-parameter files in ``rl_agents/hyperparams/``. Importing this package
does not import torch (the ``atls`` command line imports it to build its parser).
"""

from __future__ import annotations

from typing import Any

from .config import ALGOS

__all__ = ["ALGOS", "load_agent", "RLAgent"]


def __getattr__(name: str) -> Any:
    if name in ("load_agent", "RLAgent"):
        from . import agent

        return getattr(agent, name)
    raise AttributeError(f"module 'rl_agents' has no attribute {name!r}")
