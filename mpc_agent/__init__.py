"""The paper's planner (ATLS, sections IV-V) as the reference agent of ATLS-Gym.

``MPCAgent(env, **config)`` has Stable-Baselines3's ``predict`` API; :func:`run_episode` runs one
episode and returns its results, :func:`plot_episode` draws them. Configuration: :class:`MPCConfig`.
The planner's cost and constraints are in :mod:`mpc_agent.nlp`.
"""

from .agent import MPCAgent, run_episode, turning_radius
from .config import MPCConfig
from .plots import plot_episode, save_results

__all__ = ["MPCAgent", "MPCConfig", "run_episode", "plot_episode", "save_results", "turning_radius"]
