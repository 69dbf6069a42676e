"""The batched boat simulator that both environments step: N boats, one compiled kernel, one physics.

:class:`BoatSimulator` holds N boats in a numpy record array (:data:`~atls_gym.layout.BOAT_DTYPE`) and
advances them with the compiled kernel of :mod:`atls_gym.kernel` (sensors, Kalman filter, actuators,
gusts, the integrator, guide-ons, episode checks and the reward of :mod:`atls_gym.reward`), loaded
through the on-disk cache of :mod:`atls_gym.kernel_cache`. The single env is a simulator of one boat,
the vector env of N, so the two share every line of physics and give the same trajectories for the
same seeds. The arrays it exposes are laid out by :mod:`atls_gym.layout`.

Randomness: every boat draws from its own ``numpy.random.Generator`` (the env's ``np_random``): the
episode start at reset, then standard normals (:data:`~atls_gym.layout.NOISE`) in blocks of
:data:`NOISE_BLOCK` steps. A boat's draws therefore do not depend on the other boats, and the kernel never
calls a random generator itself. Every step uses all :data:`N_NOISE` draws whatever happens (a camera
frame or not), so the draws stay aligned between boats and envs.
"""

from __future__ import annotations

import functools
import math
from typing import Callable, Sequence

import numpy as np

from .dynamics import INTEGRATORS, integrator_step
from .kernel_cache import aot_kernels, compile_entry_point, load_kernel
from .layout import (BOAT_DTYPE, N_INFO, N_NOISE, NOISE_BLOCK, OBS, OBS_HIGH, OBS_LOW, OBS_NAMES, REPORT,
                     flat_record)
from .localization import LOCALIZATION_MODES, FilterParams
from .params import BoatParams
from .reward import RewardWeights, reward_settings
from .scenarios import EpisodeStart
from .sensors import SensorParams, draw_survey_error
from .trailer import TrailerParams

__all__ = ["BoatSimulator", "RewardWeights", "OBS_NAMES", "OBS_LOW", "OBS_HIGH", "NOISE_BLOCK", "N_NOISE", "REPORT",
           "N_INFO", "PARALLEL_MIN_BOATS"]


PARALLEL_MIN_BOATS = 256
"""From this many boats on, the kernel spreads the boats over the CPU cores (numba threads); below,
the start-up cost of the threads outweighs the gain."""


def _arrays_dtype(cfg: np.dtype, n: int) -> np.dtype:
    """The record of all of an N-boat simulator's arrays (:attr:`BoatSimulator.arrays`), ``cfg`` the
    settings record's dtype."""
    return np.dtype([("cfg", cfg, (1,)), ("boats", BOAT_DTYPE, (n,)), ("actions", np.float64, (n, 2)),
                     ("noise", np.float32, (n, NOISE_BLOCK, N_NOISE)), ("obs", np.float32, (n, OBS.size)),
                     ("report", np.float64, (n, REPORT.size))], align=True)


class BoatSimulator:
    """N boats on one trailer site, stepped together at the control rate.

    :param num_boats: number of boats N.
    :param params: the boat (all N boats are the same boat).
    :param trailer: trailer, ramp and loading-zone geometry.
    :param sensors: the sensor suite (:mod:`atls_gym.sensors`).
    :param dt: control step [s] (the paper's system rate is 10 Hz).
    :param substeps: physics sub-steps per control step (the actuators and RK4 run at dt / substeps).
    :param integrator: a name of :data:`~atls_gym.dynamics.INTEGRATORS`, ``"rk4"`` (default) or ``"euler"``.
    :param reward: reward weights (:class:`~atls_gym.reward.RewardWeights`; the env resolves preset names).
    :param localization: what the observation is built from (:data:`~atls_gym.localization.LOCALIZATION_MODES`):
        ``"kf"`` the Kalman filter (default), ``"raw"`` the latest raw measurement, ``"truth"`` the true state.
    :param filter_params: the filter's tuning (default :class:`~atls_gym.localization.FilterParams`).

    The arrays :attr:`boats`, :attr:`cfg`, :attr:`actions`, :attr:`noise`, :attr:`obs` and
    :attr:`report` are allocated once and bound to the compiled kernel on the first step: write into
    them (``sim.actions[:] = a``), never rebind them. They are views of the fields of one record,
    :attr:`arrays`: the single env's step passes it as one kernel argument.

    :attr:`parallel` picks the step kernel: the one that spreads the boats over numba's threads (the
    default from :data:`PARALLEL_MIN_BOATS` boats) or the serial one, which never starts numba's thread
    pool (whose OpenMP runtime torch shares). It can be set until the first step.
    """

    def __init__(self, num_boats: int, params: BoatParams, trailer: TrailerParams, sensors: SensorParams,
                 *, dt: float = 0.1, substeps: int = 2, integrator: str = "rk4",
                 reward: RewardWeights = RewardWeights(), localization: str = "kf",
                 filter_params: FilterParams | None = None) -> None:
        if localization not in LOCALIZATION_MODES:
            raise ValueError(f"localization must be one of {', '.join(map(repr, LOCALIZATION_MODES))}, "
                             f"got {localization!r}")
        if not isinstance(sensors, SensorParams):
            raise ValueError(f"sensors must be a SensorParams, got {sensors!r}")
        filter_params = FilterParams() if filter_params is None else filter_params
        if not isinstance(filter_params, FilterParams):
            raise ValueError(f"filter_params must be a FilterParams, got {filter_params!r}")
        if not (isinstance(num_boats, int) and num_boats >= 1):
            raise ValueError(f"num_boats must be a positive integer, got {num_boats!r}")
        integrator_step(integrator)
        if not (isinstance(substeps, int) and 1 <= substeps <= 100):
            raise ValueError(f"substeps must be an integer in [1, 100], got {substeps!r}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and 0 < dt <= 1.0):
            raise ValueError(f"dt must be in (0, 1] s, got {dt!r}")
        self.num_boats = num_boats
        self._parallel = num_boats >= PARALLEL_MIN_BOATS
        self.params, self.trailer, self.sensors, self.reward = params, trailer, sensors, reward
        self.localization, self.filter_params = localization, filter_params
        self.dt, self.substeps, self.integrator = float(dt), substeps, integrator
        settings = dict(dt=dt, substeps=substeps, integrator=list(INTEGRATORS).index(integrator),
                        **reward_settings(reward), localization=LOCALIZATION_MODES.index(localization))
        gnss = sensors.gnss_ins
        for name, tau, sigma in (("gnss_position", gnss.position_bias_time_constant, gnss.position_bias_sigma),
                                 ("gnss_heading", gnss.heading_bias_time_constant, gnss.heading_bias_sigma),
                                 ("camera", sensors.camera.error_time_constant, 1.0)):
            # x' = a x + b xi: gauss_markov_step's coefficients for the step dt (tau 0: white)
            a = math.exp(-dt / tau) if tau > 0 else 0.0
            settings[f"gm_{name}_a"], settings[f"gm_{name}_b"] = a, sigma * math.sqrt(1.0 - a * a)
        cfg = flat_record(params.as_record(), trailer.as_record(), sensors.as_record(), filter_params.as_record(),
                          settings)
        self.arrays = np.zeros(1, dtype=_arrays_dtype(cfg.dtype, num_boats))
        self._bind_views()
        self.cfg[0] = cfg[0]
        self.boats["active"] = True
        self.boats["cursor"] = NOISE_BLOCK
        self._refill_due = 0  # steps before some boat's noise block may run out
        self._step_call = None      # the compiled kernels bound to the arrays, made on their first use
        self._step_one_call = None
        self._observe_call = None

    @property
    def parallel(self) -> bool:
        """Whether :meth:`step` runs the kernel that spreads the boats over numba's threads."""
        return self._parallel

    @parallel.setter
    def parallel(self, value: bool) -> None:
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"parallel must be a bool, got {value!r}")
        if self._step_call is not None and bool(value) != self._parallel:
            raise RuntimeError("parallel can be set only before the first step (the kernel is bound then)")
        self._parallel = bool(value)

    def _bind_views(self) -> None:
        """The named arrays as views of :attr:`arrays` (what the kernels and the envs read and write)."""
        a = self.arrays
        self.cfg, self.boats, self.actions = a["cfg"][0], a["boats"][0], a["actions"][0]
        self.noise, self.obs, self.report = a["noise"][0], a["obs"][0], a["report"][0]
        self._kernel_args = (self.boats, self.cfg, self.actions, self.noise, self.obs, self.report)

    def __getstate__(self) -> dict:
        # The bound kernels hold compiled code and this simulator's arrays, and the arrays are views of
        # one record: a copy keeps the record and binds its own views and kernels.
        skip = {"cfg", "boats", "actions", "noise", "obs", "report", "_kernel_args", "_step_call", "_step_one_call",
                "_observe_call"}
        return {k: v for k, v in self.__dict__.items() if k not in skip}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._step_call = self._step_one_call = self._observe_call = None
        self._bind_views()

    def reset_boat(self, i: int, rng: np.random.Generator, start: EpisodeStart) -> None:
        """Start boat ``i`` from ``start``; its gusts, sensor errors and first measurement are drawn from ``rng``."""
        b = self.boats[i]
        b["x"], b["y"], b["psi"] = start.pose
        b["u"], b["v"], b["r"] = start.speed, 0.0, 0.0
        b["rpm"], b["alpha"] = 0.0, 0.0   # engines idle in neutral, straight ahead
        self.report[i, REPORT.at.guide_on_impact] = 0.0
        gusts = start.gusts
        b["wind_mean_speed"], b["wind_mean_from"] = start.wind_speed, start.wind_from
        b["wind_max_speed"] = start.wind_max_speed
        b["gust_speed_sigma"] = gusts.speed_sigma if gusts else 0.0
        b["gust_speed_tc"] = gusts.speed_time_constant if gusts else 1.0
        b["gust_dir_sigma"] = gusts.direction_sigma if gusts else 0.0
        b["gust_dir_tc"] = gusts.direction_time_constant if gusts else 1.0
        cur, model = start.current, start.current_model
        b["cur_mean_speed"], b["cur_mean_set"] = cur if cur else (0.0, 0.0)
        b["cur_speed_sigma"] = model.speed_sigma if (cur and model) else 0.0
        b["cur_dir_sigma"] = model.direction_sigma if (cur and model) else 0.0
        b["cur_tc"] = model.time_constant if (cur and model) else 1.0
        b["anemometer"] = 1.0 if start.anemometer else 0.0
        # Stationary draws, so an episode starts with developed gusts and sensor errors: the survey error
        # and the tag's mounting error (held all episode), the GNSS/INS biases, the camera's error
        # processes, the camera's frame phase.
        z = rng.standard_normal(14)
        b["gust_speed"] = z[0] * b["gust_speed_sigma"] * start.wind_speed
        b["gust_dir"] = z[1] * b["gust_dir_sigma"]
        b["cur_speed_dev"] = z[2] * b["cur_speed_sigma"]
        b["cur_dir_dev"] = z[3] * b["cur_dir_sigma"]
        sensors = self.sensors
        b["survey_x"], b["survey_y"], b["survey_psi"] = draw_survey_error(z[4:7], sensors.survey)
        gnss = sensors.gnss_ins
        b["gnss_bx"] = z[7] * gnss.position_bias_sigma
        b["gnss_by"] = z[8] * gnss.position_bias_sigma
        b["gnss_bpsi"] = z[9] * gnss.heading_bias_sigma
        b["cam_e_lon"], b["cam_e_lat"], b["cam_e_head"] = z[10], z[11], z[12]
        b["tag_yaw"] = z[13] * sensors.camera.tag_yaw_sigma
        b["cam_phase"] = rng.uniform()
        b["cursor"] = NOISE_BLOCK
        self._refill_due = 0
        # The first GNSS/INS report (and anemometer reading) starts the filter.
        xi = rng.standard_normal(N_NOISE, dtype=np.float32)
        call = self._observe_call
        if call is None:
            call = self._observe_call = self._entry_point("observe_kernel")
        call(self.boats, i, self.cfg, xi, self.obs, self.report)

    def _kernel_examples(self) -> dict[str, tuple]:
        """Arguments of the types each entry point of the kernel is called with here (for the
        ahead-of-time kernels of :func:`~atls_gym.kernel_cache.aot_kernels`, which are built for them)."""
        one = self.arrays if self.num_boats == 1 else np.zeros(1, dtype=_arrays_dtype(self.cfg.dtype, 1))
        return {"step_one_kernel": (one, 0.0, 0.0), "step_kernel": self._kernel_args,
                "observe_kernel": (self.boats, 0, self.cfg, np.zeros(N_NOISE, np.float32), self.obs, self.report)}

    def _entry_point(self, name: str) -> Callable[..., None]:
        """The compiled entry point ``name`` of the kernel (:mod:`atls_gym.kernel`): the ahead-of-time one
        where there is one (no numba in the process), else numba's (from its cache)."""
        examples = self._kernel_examples()
        compiled = aot_kernels(examples) if name != "step_kernel_parallel" else None
        if compiled is not None:
            return getattr(compiled, name)
        return compile_entry_point(getattr(load_kernel(), name), examples.get(name, self._kernel_args))

    def step(self, rngs: Sequence[np.random.Generator]) -> None:
        """Advance the active boats (``boats["active"]``) one control step under the normalised actions
        the caller wrote into :attr:`actions` (N, 2; finite: the envs check).

        ``rngs[i]`` refills boat i's noise block when it runs out.
        """
        if self._refill_due <= 0:
            self._refill(rngs)
        self._refill_due -= 1
        call = self._step_call
        if call is None:
            name = "step_kernel_parallel" if self.parallel else "step_kernel"
            call = self._step_call = functools.partial(self._entry_point(name), *self._kernel_args)
        call()

    def step_one(self, a0: float, a1: float, rng: np.random.Generator) -> None:
        """Advance the boat of a one-boat simulator one control step under the normalised action
        ``(a0, a1)`` (floats, finite: the env checks); ``rng`` refills its noise block when it runs out.

        The same as ``actions[0] = a0, a1`` then ``step([rng])``, with less overhead (the single env's step).
        """
        if self._refill_due <= 0:
            self._refill((rng,))
        self._refill_due -= 1
        call = self._step_one_call
        if call is None:
            if self.num_boats != 1:
                raise ValueError(f"step_one() needs a one-boat simulator, this one has {self.num_boats} boats")
            call = self._step_one_call = functools.partial(self._entry_point("step_one_kernel"), self.arrays)
        call(a0, a1)

    def _refill(self, rngs: Sequence[np.random.Generator]) -> None:
        """New noise blocks for the active boats whose block has run out."""
        boats = self.boats
        cursor = boats["cursor"]   # (a view)
        if self.num_boats == 1:   # the single env: no array calls (~3 us)
            if cursor[0] >= NOISE_BLOCK and boats["active"][0]:
                rngs[0].standard_normal(dtype=np.float32, out=self.noise[0])
                cursor[0] = 0
            self._refill_due = NOISE_BLOCK - int(cursor[0])
            return
        for i in np.flatnonzero((cursor >= NOISE_BLOCK) & boats["active"]):
            # float32 draws are twice as fast as float64, and ample for noise.
            rngs[i].standard_normal(dtype=np.float32, out=self.noise[i])
            cursor[i] = 0
        self._refill_due = NOISE_BLOCK - int(cursor.max())
