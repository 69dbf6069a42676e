"""The planner as an agent of ``atls evaluate`` and ``atls drive`` (entry point ``atls.agents: mpc``)."""

from __future__ import annotations

from typing import Any

from atls_gym.evaluation.agents import AgentKind

__all__ = ["MPC"]


def _check(spec: str, options: dict[str, Any]) -> None:
    from .config import MPCConfig

    MPCConfig().replace(**options)


def _make(spec: str, env: Any, options: dict[str, Any]) -> Any:
    from .agent import MPCAgent

    return MPCAgent(env, **options)


MPC = AgentKind("mpc", "mpc", make=_make, check=_check, takes_options=True)
"""``--agent mpc``: :class:`~mpc_agent.MPCAgent`, ``--agent-option`` setting :class:`~mpc_agent.MPCConfig` fields."""
