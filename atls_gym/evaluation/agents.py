"""Agents by name for campaigns and the live drive: ``mpc``, ``random``, ``ALGO:PATH`` (a saved SB3 model)...

The kinds of agent are not named here: each package that provides one registers an :class:`AgentKind`
under the entry-point group ``atls.agents`` (``pyproject.toml``): :mod:`mpc_agent` the planner,
:mod:`rl_agents` the trained models, this module the random agent. :func:`agent_kinds` reads them, so
``atls_gym`` never imports its consumers, and a new agent package needs no change here.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Callable, Protocol

import numpy as np

__all__ = ["Agent", "AgentKind", "RandomAgent", "RANDOM", "AGENT_GROUP", "agent_kinds", "find_agent_kind",
           "agent_choices", "make_agent", "check_agent"]

AGENT_GROUP = "atls.agents"
"""The entry-point group in which packages register their :class:`AgentKind`."""


class Agent(Protocol):
    """What a campaign needs of an agent: SB3's ``predict`` and a ``reset`` between episodes."""

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]: ...

    def reset(self) -> None: ...


@dataclass(frozen=True)
class AgentKind:
    """One kind of agent that ``--agent`` can name.

    :param name: the spec that names it (``"mpc"``), or, for a kind with ``prefixes``, how its specs
        look (``"ALGO:PATH"``).
    :param describe: its entry in the list of choices (``--help`` and the unknown-agent error).
    :param make: ``make(spec, env, options)``: the agent for ``env``.
    :param check: ``check(spec, options)``: the errors ``make`` would raise (``ValueError``), without
        building anything (a campaign checks before it starts its workers).
    :param prefixes: the ``PREFIX`` of the ``PREFIX:PATH`` specs it takes (the model algorithms); empty
        for a kind named by ``name`` alone.
    :param takes_options: whether it takes ``--agent-option`` settings.
    :param live: whether ``atls drive`` may put it in charge of the real boat.
    """

    name: str
    describe: str
    make: Callable[[str, Any, dict[str, Any]], Agent]
    check: Callable[[str, dict[str, Any]], None]
    prefixes: tuple[str, ...] = ()
    takes_options: bool = False
    live: bool = True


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


RANDOM = AgentKind("random", "random", make=lambda spec, env, options: RandomAgent(env),
                   check=lambda spec, options: None, live=False)
"""The random agent (a baseline; never on the real boat)."""


@functools.cache
def agent_kinds() -> tuple[AgentKind, ...]:
    """Every registered kind of agent (entry-point group :data:`AGENT_GROUP`), named ones first.

    A registration whose package cannot be imported is left out (its agents are then unknown)."""
    kinds = []
    for point in entry_points(group=AGENT_GROUP):
        try:
            kind = point.load()
        except ImportError:
            continue
        if not isinstance(kind, AgentKind):
            raise TypeError(f"entry point {point.name} = {point.value} of {AGENT_GROUP} is not an AgentKind")
        kinds.append(kind)
    return tuple(sorted(kinds, key=lambda k: (bool(k.prefixes), k.name)))


def agent_choices() -> str:
    """The registered agents as a phrase for ``--help`` and errors: ``"mpc, random, or ALGO:PATH ..."``."""
    names = [kind.describe for kind in agent_kinds()]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + ", or " + names[-1]


def find_agent_kind(spec: str) -> AgentKind | None:
    """The kind of agent ``spec`` names (a kind's ``name``, or a ``PREFIX:PATH`` with a prefix it takes),
    or None."""
    for kind in agent_kinds():
        if not kind.prefixes and spec == kind.name:
            return kind
    if ":" in spec:
        prefix = spec.partition(":")[0].strip().lower()
        for kind in agent_kinds():
            if prefix in kind.prefixes:
                return kind
    return None


def _kind(spec: str) -> AgentKind:
    kind = find_agent_kind(spec)
    if kind is not None:
        return kind
    prefixes = [p for k in agent_kinds() for p in k.prefixes]
    if ":" in spec and prefixes:
        algo = spec.partition(":")[0]
        raise ValueError(f"unknown algorithm {algo!r} in {spec!r}; choose one of {', '.join(prefixes)}")
    raise ValueError(f"unknown agent {spec!r}; choose {agent_choices()}")


def check_agent(spec: str, options: dict[str, Any] | None = None) -> None:
    """The errors :func:`make_agent` would raise for ``spec`` and ``options``, without building the agent
    (a campaign checks before it starts its workers, whose start-up errors would reach it garbled).

    :raises ValueError: an unknown agent or algorithm (listing the choices), options for an agent that
        takes none, or whatever the agent's own check refuses (unknown or invalid ``MPCConfig`` fields, a
        model path that names no model file, a missing extra)
    """
    options = dict(options or {})
    kind = _kind(spec)
    if options and not kind.takes_options:
        takers = " and ".join(k.name for k in agent_kinds() if k.takes_options) or "no"
        raise ValueError(f"agent options {sorted(options)} apply to the {takers} agent only, not {spec!r}")
    kind.check(spec, options)


def make_agent(spec: str, env: Any, options: dict[str, Any] | None = None) -> Agent:
    """The agent named by ``spec`` (see :func:`agent_choices`) for ``env``; ``options`` configure it
    (``MPCConfig`` fields for ``mpc``). An unknown agent raises ``ValueError`` listing the choices."""
    check_agent(spec, options)
    return _kind(spec).make(spec, env, dict(options or {}))
