"""Wrappers used only for learning (the env itself stays the paper's 10 Hz task).

:class:`ActionRepeat` holds each action for ``repeat`` control steps: a 200 s episode is 2000 steps at
10 Hz, long for credit assignment; at ``repeat=4`` the agent decides at 2.5 Hz (500 decisions), which the
boat's 0.6 s engine lag and 30 deg/s steering rate make little worse. Use ``gamma`` accordingly: a
discount of ``g`` per decision is ``g ** (1 / repeat)`` per control step.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["ActionRepeat"]


class ActionRepeat(gym.Wrapper):
    """Apply each action for ``repeat`` env steps (fewer when the episode ends), summing the rewards.

    The returned observation and ``info`` are the last step's, so ``info["is_success"]`` at the end of an
    episode is the env's. Rewards are summed, not averaged, so returns keep their meaning.

    :param env: the env to wrap
    :param repeat: env steps per action, >= 1
    """

    def __init__(self, env: gym.Env, repeat: int = 4) -> None:
        if isinstance(repeat, bool) or not isinstance(repeat, (int, np.integer)) or repeat < 1:
            raise ValueError(f"ActionRepeat: repeat must be an integer >= 1, got {repeat!r}")
        super().__init__(env)
        self.repeat = int(repeat)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        total = 0.0
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            if terminated or truncated:
                break
        return obs, total, terminated, truncated, info
