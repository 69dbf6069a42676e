"""Trained models as agents of ``atls evaluate`` and ``atls drive`` (entry point ``atls.agents: model``).

Imports nothing of the rl extra: the ``ALGO`` of ``ALGO:PATH`` is known without it (:data:`rl_agents.ALGOS`),
so a spec names a trained model even where the extra is missing, and the error then says to install it.
"""

from __future__ import annotations

import importlib
from typing import Any

from atls_gym.evaluation.agents import AgentKind

from . import ALGOS

__all__ = ["MODELS"]


def _agent_module(spec: str) -> Any:
    """``rl_agents.agent``, for the trained-model agent ``spec``: a ValueError without the rl extra."""
    try:
        agent = importlib.import_module(f"{__package__}.agent")
    except ImportError as exc:
        raise ValueError(f"agent {spec!r} is a trained model, which needs the rl extra "
                         f"(pip install 'atls-gym[rl]'): {exc}") from None
    return agent


def _check(spec: str, options: dict[str, Any]) -> None:
    path = spec.partition(":")[2]
    agent = _agent_module(spec)
    try:
        agent.find_model_files(path)   # a model zip (".zip" may be left off) or a run directory
    except ValueError as exc:
        raise ValueError(f"cannot read the model file {path!r} (agent {spec!r}): {exc}") from None


def _make(spec: str, env: Any, options: dict[str, Any]) -> Any:
    return _agent_module(spec).load_agent(spec, env)


MODELS = AgentKind("ALGO:PATH", "ALGO:PATH for a saved SB3 model (e.g. sac:rl_agents/models/sac_clone_paper)",
                   make=_make, check=_check, prefixes=tuple(ALGOS))
"""``--agent ALGO:PATH``: :func:`rl_agents.load_agent` of a model saved by ``atls train`` or rl-zoo3."""
