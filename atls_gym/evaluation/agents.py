"""Agents by name for campaigns: ``mpc``, ``random`` or ``ALGO:PATH`` (a saved stable-baselines3 model)."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

__all__ = ["Agent", "RandomAgent", "make_agent", "check_agent", "AGENT_CHOICES", "MODEL_ALGOS"]

AGENT_CHOICES = "mpc, random, or ALGO:PATH for a saved SB3 model (e.g. sac:rl_agents/models/sac_clone_paper)"
MODEL_ALGOS = ("sac", "td3", "ppo", "tqc")
"""The ``ALGO`` of an ``ALGO:PATH`` agent: the keys of :data:`rl_agents.config.ALGOS`, written out because
``rl_agents`` needs the rl extra (pyyaml, SB3, torch), which a campaign of the planner or the boat does not."""


def _rl_agents(spec: str) -> Any:
    """``rl_agents.agent``, for the trained-model agent ``spec``: a ValueError without the rl extra."""
    try:
        from rl_agents import agent
    except ImportError as exc:
        raise ValueError(f"agent {spec!r} is a trained model, which needs the rl extra "
                         f"(pip install 'atls-gym[rl]'): {exc}") from None
    return agent


class Agent(Protocol):
    """What a campaign needs of an agent: SB3's ``predict`` and a ``reset`` between episodes."""

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]: ...

    def reset(self) -> None: ...


class RandomAgent:
    """Uniform random actions from the env's action space, seeded per episode."""

    def __init__(self, env: Any) -> None:
        self.space = env.action_space

    def seed(self, seed: int) -> None:
        self.space.seed(seed)

    def reset(self) -> None:
        pass

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        return self.space.sample(), state


def check_agent(spec: str, options: dict[str, Any] | None = None) -> None:
    """The errors :func:`make_agent` would raise for ``spec`` and ``options``, without building the agent
    (a campaign checks before it starts its workers, whose start-up errors would reach it garbled).

    :raises ValueError: an unknown agent or algorithm (listing the choices), options for an agent other than
        ``mpc`` or unknown/invalid ``MPCConfig`` fields, a model path that names no model file
    """
    options = dict(options or {})
    if spec == "mpc":
        from mpc_agent import MPCConfig

        MPCConfig().replace(**options)
        return
    if options:
        raise ValueError(f"agent options {sorted(options)} apply to the mpc agent only, not {spec!r}")
    if spec == "random":
        return
    if ":" in spec:
        algo, _, path = spec.partition(":")
        if algo.strip().lower() not in MODEL_ALGOS:
            raise ValueError(f"unknown algorithm {algo!r} in {spec!r}; choose one of {', '.join(MODEL_ALGOS)}")
        rl_agents = _rl_agents(spec)
        try:
            rl_agents.find_model_files(path)   # a model zip (".zip" may be left off) or a run directory
        except ValueError as exc:
            raise ValueError(f"cannot read the model file {path!r} (agent {spec!r}): {exc}") from None
        return
    raise ValueError(f"unknown agent {spec!r}; choose {AGENT_CHOICES}")


def make_agent(spec: str, env: Any, options: dict[str, Any] | None = None) -> Agent:
    """The agent named by ``spec`` (see :data:`AGENT_CHOICES`) for ``env``; ``options`` configure it
    (``MPCConfig`` fields for ``mpc``). An unknown agent raises ``ValueError`` listing the choices."""
    check_agent(spec, options)
    if spec == "mpc":
        from mpc_agent import MPCAgent

        return MPCAgent(env, **dict(options or {}))
    if spec == "random":
        return RandomAgent(env)
    return _rl_agents(spec).load_agent(spec, env)
