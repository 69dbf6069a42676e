"""Curricula of episode starts: from ``calm`` or from the trailer outward, to the env's own scenario.

A random policy almost never loads the boat in ``paper`` conditions (50-120 m out, any heading, ~6 m/s
gusty wind), so the success bonus is never seen. Both curricula here draw each episode from a scenario
interpolated (:func:`interpolate_scenario`) between an easy end (difficulty 0) and the env's scenario
(difficulty 1: exactly the env's own):

* the easy end ``"calm"`` (the default): 40-80 m out, lined up within 30 deg, no wind;
* the easy end ``"trailer"`` (:data:`TRAILER_START`), the **reverse curriculum** of Florensa et al. 2017
  ("Reverse Curriculum Generation for Reinforcement Learning"): lined up a few metres behind the mouth, in
  calm water, where even an untrained policy sometimes loads. Raising the difficulty widens the distance,
  the bearing and heading offsets and the wind together toward ``paper``; as in Florensa et al., the
  frontier only moves when the starts there are loaded often enough, and a share ``replay`` of the
  episodes is drawn from the easier starts already mastered (uniform in [0, difficulty]), so they are not
  forgotten.

:class:`StartCurriculum` holds the difficulty and draws the starts; :class:`CurriculumWrapper` applies it
to a single env, :class:`~rl_agents.vec.BatchedVecEnv` to the native vector env; :class:`CurriculumCallback`
raises the difficulty during training, on a timestep schedule, on the training success rate at the
frontier, or both. Wrapper and callback are named in rl-zoo3 files (``env_wrapper``, ``callback``), so a zoo
run gets the same curriculum. An env wrapped without the callback stays at difficulty 1.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import fields, replace
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from atls_gym.scenarios import SCENARIOS, Scenario, get_scenario
from atls_gym.wind import GustModel

__all__ = ["interpolate_scenario", "TRAILER_START", "easy_end", "StartCurriculum", "CurriculumWrapper",
           "CurriculumCallback"]

TRAILER_START = Scenario("trailer", distance=(12.0, 18.0), bearing=math.radians(3.0), heading_offset=math.radians(5.0),
                         speed=(0.0, 0.5), wind_speed_mean=0.0, wind_speed_std=0.0, wind_speed_range=(0.0, 0.0),
                         gusts=None)
"""The reverse curriculum's first starts: the CG 12-18 m from the docking point (the bow 1-7 m behind the
trailer's mouth, 7 m out), within 3 deg of the trailer axis, heading within 5 deg of the docking point,
up to 0.5 m/s, no wind."""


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


def easy_end(easy: str | Scenario) -> Scenario:
    """A curriculum's easy end: ``"trailer"`` (:data:`TRAILER_START`), a scenario preset name, or a Scenario."""
    if isinstance(easy, str) and easy == TRAILER_START.name:
        return TRAILER_START
    if isinstance(easy, str) and easy not in SCENARIOS:
        raise ValueError(f"unknown curriculum start {easy!r}; choose 'trailer' or one of {', '.join(SCENARIOS)}")
    return get_scenario(easy)


class StartCurriculum:
    """Episode starts between ``easy`` (difficulty 0) and the env's scenario (difficulty 1).

    :param easy: the easy end: ``"calm"``, ``"trailer"`` (the reverse curriculum, :data:`TRAILER_START`),
        another preset name or a :class:`~atls_gym.scenarios.Scenario`
    :param difficulty: the frontier, 0..1
    :param replay: share of episodes drawn from the easier starts (difficulty uniform in [0, frontier])
    :param hard: the hard end (normally set by the env, :meth:`bind`)
    """

    def __init__(self, easy: str | Scenario = "calm", difficulty: float = 1.0, replay: float = 0.0,
                 hard: Scenario | None = None) -> None:
        if isinstance(replay, bool) or not isinstance(replay, (int, float)) or not 0.0 <= replay < 1.0:
            raise ValueError(f"curriculum replay must be in [0, 1), got {replay!r}")
        self.easy = easy_end(easy)
        self.replay = float(replay)
        self.hard = hard
        self.difficulty = 1.0
        self._scenario: Scenario | None = None
        self.set_difficulty(difficulty)

    def bind(self, hard: Scenario) -> None:
        """Use ``hard`` (the env's scenario) as the hard end."""
        if not isinstance(hard, Scenario):
            raise ValueError(f"a curriculum's hard end must be a Scenario, got {hard!r}")
        self.hard = hard
        self.set_difficulty(self.difficulty)

    def set_difficulty(self, difficulty: float) -> None:
        """Move the frontier to ``difficulty`` (0..1), from the next episode on."""
        d = float(difficulty)
        if not 0.0 <= d <= 1.0:
            raise ValueError(f"difficulty must be in [0, 1], got {difficulty!r}")
        self.difficulty = d
        self._scenario = None if self.hard is None else interpolate_scenario(self.easy, self.hard, d)

    def scenario_at(self, difficulty: float) -> Scenario:
        """The scenario at ``difficulty`` (0..1)."""
        if self.hard is None:
            raise ValueError("the curriculum has no hard end yet (bind it to an env)")
        return interpolate_scenario(self.easy, self.hard, float(difficulty))

    def draw(self, rng: np.random.Generator) -> tuple[Scenario, float]:
        """(scenario, difficulty) of a new episode: the frontier, or with probability ``replay`` an easier one."""
        if self._scenario is None:
            raise ValueError("the curriculum has no hard end yet (bind it to an env)")
        if self.replay > 0.0 and rng.uniform() < self.replay:
            d = float(rng.uniform(0.0, self.difficulty))
            return self.scenario_at(d), d
        return self._scenario, self.difficulty


class CurriculumWrapper(gym.Wrapper):
    """Draw each episode from a scenario between ``easy`` and the env's own (:class:`StartCurriculum`).

    :param env: a ``TrailerLoading-v0`` env (possibly wrapped); its scenario is the hard end
    :param easy: the easy end, ``"calm"``, ``"trailer"`` (the reverse curriculum), a preset name or a
        :class:`~atls_gym.scenarios.Scenario`
    :param difficulty: 0 (``easy``) .. 1 (the env's scenario, the default: no change)
    :param replay: share of episodes drawn from easier starts (:class:`StartCurriculum`); their draws come
        from the wrapper's own generator, seeded from ``reset(seed=...)``, never from the env's

    The difficulty of the episode is ``info["curriculum_difficulty"]`` at reset and at every step.
    """

    def __init__(self, env: gym.Env, easy: str | Scenario = "calm", difficulty: float = 1.0,
                 replay: float = 0.0) -> None:
        super().__init__(env)
        hard = getattr(env.unwrapped, "scenario", None)
        if not isinstance(hard, Scenario):
            raise ValueError(f"CurriculumWrapper needs a TrailerLoading-v0 env (with .scenario), got {env.unwrapped!r}")
        self.curriculum = StartCurriculum(easy, difficulty, replay, hard=hard)
        self._rng = np.random.default_rng()
        self._episode_difficulty = self.curriculum.difficulty

    @property
    def easy(self) -> Scenario:
        return self.curriculum.easy

    @property
    def hard(self) -> Scenario:
        assert self.curriculum.hard is not None
        return self.curriculum.hard

    @property
    def difficulty(self) -> float:
        """The frontier."""
        return self.curriculum.difficulty

    def set_difficulty(self, difficulty: float) -> None:
        """Use ``difficulty`` (0..1) from the next ``reset()`` on."""
        self.curriculum.set_difficulty(difficulty)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        if kwargs.get("seed") is not None:
            self._rng = np.random.default_rng(int(kwargs["seed"]) + 1_000_003)
        # The env draws its start from .scenario at reset (atls_gym.scenarios.sample_start).
        scenario, self._episode_difficulty = self.curriculum.draw(self._rng)
        self.env.unwrapped.scenario = scenario
        obs, info = self.env.reset(**kwargs)
        info["curriculum_difficulty"] = self._episode_difficulty
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["curriculum_difficulty"] = self._episode_difficulty
        return obs, reward, terminated, truncated, info


class CurriculumCallback(BaseCallback):
    """Raise the difficulty of every :class:`CurriculumWrapper` in the training envs.

    ``difficulty = max(schedule, earned)``: the schedule goes linearly from ``start`` to 1 over
    ``ramp_timesteps``; ``earned`` grows by ``increment`` each time the last ``window`` training episodes
    since the previous raise that started at the frontier (``info["curriculum_difficulty"]``; replayed
    easier starts do not count) loaded the boat at a rate >= ``success_threshold``. Give either or both.
    Logs ``curriculum/difficulty``; :meth:`state` and :meth:`restore` carry it over a resumed run.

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
        frontier = (self.difficulty if self._pushed is None else self._pushed) - 1e-6
        for done, info in zip(self.locals.get("dones", ()), self.locals.get("infos", ())):
            if done and info.get("curriculum_difficulty", 1.0) >= frontier:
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

    def state(self) -> dict[str, float]:
        """What a resumed run needs to go on where this one stopped."""
        return {"earned": float(self.earned), "difficulty": float(self.difficulty)}

    def restore(self, state: dict[str, float]) -> None:
        """Go on from :meth:`state` of an earlier run (the env gets the difficulty when training starts)."""
        self.earned = float(state["earned"])
        self.difficulty = float(state["difficulty"])
        self._outcomes.clear()
