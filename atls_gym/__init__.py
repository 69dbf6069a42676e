"""ATLS-Gym: the paper "ATLS: Automated Trailer Loading for Surface Vessels" as a Gymnasium environment.

Importing the package registers ``TrailerLoading-v0`` (also reachable as
``gym.make("atls_gym:TrailerLoading-v0")``), with a native vector entry point for ``gym.make_vec``.
"""

from __future__ import annotations

import gymnasium as gym

from .params import PREMIER_INTRIGUE, BoatParams

__version__ = "0.1.0"
__all__ = ["BoatParams", "PREMIER_INTRIGUE", "ENV_ID", "MAX_EPISODE_STEPS", "__version__"]

ENV_ID = "TrailerLoading-v0"
MAX_EPISODE_STEPS = 2000
"""200 s at the paper's 10 Hz system rate."""

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="atls_gym.envs.trailer_loading:TrailerLoadingEnv",
        vector_entry_point="atls_gym.envs.trailer_loading_vector:TrailerLoadingVectorEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
    )
