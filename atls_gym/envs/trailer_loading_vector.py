"""A natively batched ``TrailerLoading-v0``: N boats stepped by one compiled kernel call.

``gym.make_vec("TrailerLoading-v0", num_envs=N, vectorization_mode="vector_entry_point")`` builds it.
Boat ``i`` with seed ``s + i`` follows exactly the trajectory of a single ``TrailerLoading-v0`` reset with
seed ``s + i`` and given the same actions: both envs run :class:`~atls_gym.simulator.BoatSimulator`, and
each boat draws only from its own generator. Episodes autoreset on the next step (Gymnasium's
``AutoresetMode.NEXT_STEP``): the step after a boat's episode ends returns its new first observation,
reward 0 and no termination.
"""

from __future__ import annotations

import os
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..params import BoatParams
from ..render import Renderer
from ..scenarios import Scenario, get_scenario, sample_start
from ..sensors import SensorParams
from ..layout import OBS_HIGH, OBS_LOW, REPORT
from ..simulator import BoatSimulator, RewardWeights
from ..trailer import FAILURE_REASONS, LOADED, RUNNING, TrailerParams
from .info import report_info
from .trailer_loading import check_arguments, load_params

_R = REPORT.at

__all__ = ["TrailerLoadingVectorEnv"]


class TrailerLoadingVectorEnv(VectorEnv):
    """N boats of ``TrailerLoading-v0`` at once; same arguments as the single env (``localization``
    among them: ``"kf"``, ``"raw"`` or ``"truth"``) plus ``num_envs`` and ``max_episode_steps``
    (truncation, default 2000 steps = 200 s).

    ``info`` holds the single env's keys as arrays over the boats (``failure_reason``: an object array of
    strings, ``None`` where no boat failed, with the mask ``_failure_reason``: what Gymnasium's
    ``SyncVectorEnv`` makes of the single env, whose info has no ``failure_reason`` without a failure).
    ``reset(seed=s)`` seeds boat i with ``s + i``; a list of seeds is taken as is. ``options`` apply to every
    boat being reset; ``options["reset_mask"]`` (bool array) resets only some boats.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, scenario: str | Scenario = "paper",
                 params: BoatParams | str | os.PathLike[str] | None = None, trailer: TrailerParams | None = None,
                 sensors: str | SensorParams | None = None, render_mode: str | None = None, substeps: int = 2,
                 integrator: str = "rk4", reward_weights: RewardWeights | str | None = None,
                 max_episode_steps: int = 2000, localization: str = "kf") -> None:
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if not (isinstance(max_episode_steps, int) and max_episode_steps >= 1):
            raise ValueError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self.substeps, self.integrator = substeps, integrator
        self.scenario = get_scenario(scenario)
        self.params = load_params(params)
        self.trailer, self.sensors, self.reward_weights = check_arguments(trailer, sensors, reward_weights,
                                                                          substeps)
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.single_observation_space = spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._sim = BoatSimulator(num_envs, self.params, self.trailer, self.sensors, substeps=substeps,
                                  integrator=integrator, reward=self.reward_weights, localization=localization)
        self.localization = localization
        self.dt = self._sim.dt
        self._rngs: list[np.random.Generator] = [seeding.np_random()[0] for _ in range(num_envs)]
        self._wind_mean = np.full((num_envs, 2), np.nan)
        self._anemometer = np.zeros(num_envs, dtype=bool)
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._needs_reset = np.zeros(num_envs, dtype=bool)
        self._no_reasons = np.full(num_envs, None, dtype=object)   # info["failure_reason"]'s start, copied
        self._all_boats = np.ones(num_envs, dtype=bool)   # the step's info mask, copied (cheaper than np.ones)
        self._mask_keys: tuple[str, ...] | None = None
        self._started = False
        self._tracks: list[list[tuple[float, float]]] = [[] for _ in range(num_envs)]
        self._renderer: Renderer | None = None

    @property
    def parallel_kernel(self) -> bool:
        """Whether a step spreads the boats over numba's threads (:attr:`BoatSimulator.parallel
        <atls_gym.simulator.BoatSimulator.parallel>`: by default from
        :data:`~atls_gym.simulator.PARALLEL_MIN_BOATS` boats); it can be set until the first step."""
        return self._sim.parallel

    @parallel_kernel.setter
    def parallel_kernel(self, value: bool) -> None:
        self._sim.parallel = value

    def _seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"reset(seed=...) needs {self.num_envs} seeds, got {len(seeds)}")
        return seeds

    def _reset_boat(self, i: int, options: dict[str, Any] | None) -> None:
        start = sample_start(self._rngs[i], self.scenario, options)
        self._wind_mean[i] = start.wind_speed, start.wind_from
        self._anemometer[i] = start.anemometer
        self._sim.reset_boat(i, self._rngs[i], start)
        self._elapsed[i] = 0
        self._tracks[i] = [start.pose[:2]]

    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        if options is not None and not isinstance(options, Mapping):
            raise ValueError(f"reset options must be a dict or None, got {type(options).__name__} {options!r}")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        mask = np.asarray(mask)
        if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
            raise ValueError(f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), got {mask!r}")
        if not self._started and not mask.all():
            raise ValueError("the first reset() must reset every boat (no reset_mask)")
        for i, s in enumerate(self._seeds(seed)):
            if not mask[i]:
                continue
            if s is not None or not self._started:
                self._rngs[i], _ = seeding.np_random(s)
            self._reset_boat(i, options)
        self._needs_reset[mask] = False
        self._started = True
        return self._sim.obs.copy(), self._infos(self._sim.report.copy(), mask)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before step()")
        # (Few numpy calls: with few boats each costs about as much as the kernel's work per boat.)
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"actions must be numeric of shape ({self.num_envs}, 2), got {actions!r}") from None
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {a.shape}")
        if not np.isfinite(a).all():
            rows = np.flatnonzero(~np.isfinite(a).all(axis=1))
            raise ValueError(f"actions must be finite; boat(s) {rows.tolist()} got {a[rows].tolist()}")
        resetting = self._needs_reset   # (rebound below, never changed in place during a step)
        stepped = ~resetting
        sim = self._sim
        sim.boats["active"] = stepped
        sim.actions[:] = a
        sim.step(self._rngs)
        for i in resetting.nonzero()[0]:
            self._reset_boat(i, None)
        rep = sim.report.copy()
        status = rep[:, _R.status].astype(np.int64)
        self._elapsed += stepped   # +1 where stepped (a reset boat's count was set to 0)
        terminated = status != RUNNING
        terminated &= stepped
        truncated = self._elapsed >= self.max_episode_steps
        truncated &= stepped   # (terminated on the last step: both, as Gymnasium's TimeLimit reports it)
        rewards = np.where(stepped, rep[:, _R.reward], 0.0)
        self._needs_reset = terminated | truncated
        if self.render_mode is not None:
            for i in np.flatnonzero(stepped):
                self._tracks[i].append((rep[i, _R.true_state], rep[i, _R.true_state + 1]))
        infos = self._infos(rep, self._all_boats.copy(), status)
        return sim.obs.copy(), rewards, terminated, truncated, infos

    def _infos(self, rep: np.ndarray, mask: np.ndarray, status: np.ndarray | None = None) -> dict[str, Any]:
        if status is None:
            status = rep[:, _R.status].astype(np.int64)
        failed = status != RUNNING
        failed &= status != LOADED
        failed &= mask
        reasons = self._no_reasons.copy()
        for i in failed.nonzero()[0]:
            reasons[i] = FAILURE_REASONS[int(status[i])]
        infos = report_info(rep.T, rep, True, status, mask & (status == LOADED), self._wind_mean.copy(),
                            rep[:, REPORT["measured_wind"]], self._anemometer.copy())
        infos["failure_reason"] = reasons
        infos["_failure_reason"] = failed
        mask_keys = self._mask_keys
        if mask_keys is None:   # every key but failure_reason (its own mask) gets the mask: named once
            mask_keys = self._mask_keys = tuple("_" + k for k in infos
                                                if not k.startswith("_") and k != "failure_reason")
        for key in mask_keys:
            infos[key] = mask
        return infos

    def render(self) -> np.ndarray | None:
        """All boats and their tracks in one top-down frame (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn('render() called without a render_mode; use render_mode="rgb_array"')
            return None
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before render()")
        if self._renderer is None:
            self._renderer = Renderer(self.params, self.trailer)
        rep = self._sim.report
        c = _R.true_state
        poses = [(rep[i, c], rep[i, c + 1], rep[i, c + 2]) for i in range(self.num_envs)]
        return self._renderer.frame(poses, [np.array(track) for track in self._tracks],
                                    (rep[0, _R.wind_speed], rep[0, _R.wind_from]),
                                    title=f"{self.num_envs} boats")

    def close_extras(self, **kwargs: Any) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
