"""Gymnasium environments of ATLS-Gym (one env per file)."""

from .trailer_loading import TrailerLoadingEnv
from .trailer_loading_vector import TrailerLoadingVectorEnv

__all__ = ["TrailerLoadingEnv", "TrailerLoadingVectorEnv"]
