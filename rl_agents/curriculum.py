"""A curriculum from the ``calm`` scenario to the env's own (``paper`` by default).

A random policy almost never loads the boat in ``paper`` conditions (50-120 m out, any heading, ~6 m/s
gusty wind), so the +100 of a success is never seen. :class:`CurriculumWrapper` draws each episode from
a scenario interpolated between ``calm`` (difficulty 0) and the env's scenario (difficulty 1: exactly the
env's own); :class:`CurriculumCallback` raises the difficulty during training, on a timestep schedule, on
the training success rate, or both. Both are named in rl-zoo3 files (``env_wrapper``, ``callback``), so a
zoo run gets the same curriculum. An env wrapped without the callback stays at difficulty 1.
"""

from __future__ import annotations

from collections import deque
from dataclasses import fields, replace
from typing import Any

import gymnasium as gym
from stable_baselines3.common.callbacks import BaseCallback

from atls_gym.scenarios import Scenario, get_scenario
from atls_gym.wind import GustModel

__all__ = ["interpolate_scenario", "CurriculumWrapper", "CurriculumCallback"]


def _lerp(a: Any, b: Any, t: float) -> Any:
    if isinstance(a, tuple):
        return tuple(_lerp(x, y, t) for x, y in zip(a, b))
    return float(a) + (float(b) - float(a)) * t


def _gusts(a: GustModel | None, b: GustModel | None, t: float) -> GustModel | None:
    if a is None and b is None:
        return None
    # A missing gust model is one with no gusts (zero intensity) and the other's time constants.
    a = a or replace(b, speed_sigma=0.0, direction_sigma=0.0)
    b = b or replace(a, speed_sigma=0.0, direction_sigma=0.0)
    return GustModel(**{f.name: _lerp(getattr(a, f.name), getattr(b, f.name), t) for f in fields(GustModel)})


def interpolate_scenario(easy: Scenario, hard: Scenario, t: float) -> Scenario:
    """The scenario a fraction ``t`` (0..1) of the way from ``easy`` to ``hard``; ``t = 1`` returns ``hard``.

    Distances, angles, speeds and wind statistics are interpolated linearly, gust intensities too (a
    missing gust model counts as zero intensity). The current model is ``easy``'s below ``t = 1``, the
    wind's limit ``hard``'s.
    """
    if not 0.0 <= t <= 1.0:
        raise ValueError(f"difficulty must be in [0, 1], got {t!r}")
    if t == 1.0:
        return hard
    if t == 0.0:
        return easy
    numeric = ("distance", "bearing", "heading_offset", "speed", "wind_speed_mean", "wind_speed_std",
               "wind_speed_range", "current_speed")
    values = {name: _lerp(getattr(easy, name), getattr(hard, name), t) for name in numeric}
    return Scenario(name=f"{easy.name}->{hard.name}@{t:.2f}", gusts=_gusts(easy.gusts, hard.gusts, t),
                    current=easy.current, wind_max_speed=hard.wind_max_speed, **values)


class CurriculumWrapper(gym.Wrapper):
    """Draw each episode from a scenario between ``easy`` and the env's own, at :attr:`difficulty`.

    :param env: a ``TrailerLoading-v0`` env (possibly wrapped); its scenario is the hard end
    :param easy: the easy end, a preset name or a :class:`~atls_gym.scenarios.Scenario`
    :param difficulty: 0 (``easy``) .. 1 (the env's scenario, the default: no change)
    """

    def __init__(self, env: gym.Env, easy: str | Scenario = "calm", difficulty: float = 1.0) -> None:
        super().__init__(env)
        hard = getattr(env.unwrapped, "scenario", None)
        if not isinstance(hard, Scenario):
            raise ValueError(f"CurriculumWrapper needs a TrailerLoading-v0 env (with .scenario), got {env.unwrapped!r}")
        self.easy = get_scenario(easy)
        self.hard = hard
        self.difficulty = 1.0
        self.set_difficulty(difficulty)

    def set_difficulty(self, difficulty: float) -> None:
        """Use ``difficulty`` (0..1) from the next ``reset()`` on."""
        d = float(difficulty)
        if not 0.0 <= d <= 1.0:
            raise ValueError(f"difficulty must be in [0, 1], got {difficulty!r}")
        self.difficulty = d
        self._scenario = interpolate_scenario(self.easy, self.hard, d)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        # The env draws its start from .scenario at reset (atls_gym.scenarios.sample_start).
        self.env.unwrapped.scenario = self._scenario
        obs, info = self.env.reset(**kwargs)
        info["curriculum_difficulty"] = self.difficulty
        return obs, info


class CurriculumCallback(BaseCallback):
    """Raise the difficulty of every :class:`CurriculumWrapper` in the training envs.

    ``difficulty = max(schedule, earned)``: the schedule goes linearly from ``start`` to 1 over
    ``ramp_timesteps``; ``earned`` grows by ``increment`` each time the last ``window`` training episodes
    since the previous raise loaded the boat at a rate >= ``success_threshold``. Give either or both.
    Logs ``curriculum/difficulty``.

    :param start: difficulty at the start of training
    :param ramp_timesteps: timesteps of the linear schedule to difficulty 1 (``None``: no schedule)
    :param success_threshold: training success rate that earns a raise (``None``: never)
    :param increment: difficulty added per raise
    :param window: training episodes that a raise is judged on
    """

    def __init__(self, start: float = 0.0, ramp_timesteps: int | None = None, success_threshold: float | None = None,
                 increment: float = 0.1, window: int = 20, verbose: int = 0) -> None:
        super().__init__(verbose)
        if ramp_timesteps is None and success_threshold is None:
            raise ValueError("CurriculumCallback needs ramp_timesteps, success_threshold or both")
        if not 0.0 <= start <= 1.0:
            raise ValueError(f"CurriculumCallback: start must be in [0, 1], got {start!r}")
        if ramp_timesteps is not None and int(ramp_timesteps) < 1:
            raise ValueError(f"CurriculumCallback: ramp_timesteps must be >= 1, got {ramp_timesteps!r}")
        if success_threshold is not None and not 0.0 < success_threshold <= 1.0:
            raise ValueError(f"CurriculumCallback: success_threshold must be in (0, 1], got {success_threshold!r}")
        if not 0.0 < increment <= 1.0 or int(window) < 1:
            raise ValueError("CurriculumCallback: need 0 < increment <= 1 and window >= 1, "
                             f"got {increment!r} and {window!r}")
        self.start = float(start)
        self.ramp_timesteps = None if ramp_timesteps is None else int(ramp_timesteps)
        self.success_threshold = success_threshold
        self.increment = float(increment)
        self.window = int(window)
        self.earned = self.start
        self.difficulty = self.start
        self._pushed: float | None = None
        self._outcomes: deque[bool] = deque(maxlen=self.window)

    def _push(self, difficulty: float) -> None:
        # Only on a visible change: with SubprocVecEnv each push is a round trip to every worker.
        if self._pushed is None or abs(difficulty - self._pushed) >= 0.01 or (difficulty == 1.0 != self._pushed):
            self.training_env.env_method("set_difficulty", difficulty)
            self._pushed = difficulty
            if self.verbose:
                print(f"curriculum: difficulty {difficulty:.2f} at {self.num_timesteps} timesteps")

    def _on_training_start(self) -> None:
        self._push(self.difficulty)

    def _on_step(self) -> bool:
        for done, info in zip(self.locals.get("dones", ()), self.locals.get("infos", ())):
            if done:
                self._outcomes.append(bool(info.get("is_success", False)))
        if (self.success_threshold is not None and len(self._outcomes) >= self.window
                and sum(self._outcomes) / len(self._outcomes) >= self.success_threshold):
            earned = self.earned + self.increment   # (10 x 0.1 is 0.9999999999999999: snap to exactly 1)
            self.earned = 1.0 if earned >= 1.0 - 1e-9 else earned
            self._outcomes.clear()
        scheduled = 0.0
        if self.ramp_timesteps is not None:
            scheduled = min(1.0, self.start + (1.0 - self.start) * self.num_timesteps / self.ramp_timesteps)
        self.difficulty = max(scheduled, self.earned)
        self._push(self.difficulty)
        self.logger.record("curriculum/difficulty", self.difficulty)
        return True
