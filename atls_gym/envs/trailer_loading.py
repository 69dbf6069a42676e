"""``TrailerLoading-v0``: load a twin-outboard pontoon boat onto its trailer in the wind."""

from __future__ import annotations

import math
import os
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..params import PREMIER_INTRIGUE, BoatParams
from ..render import HUMAN_NEEDS_PYGAME, RENDER_MODES, Renderer, human_render_available, human_window_available
from ..reward import resolve_reward
from ..scenarios import EpisodeStart, Scenario, get_scenario, sample_start
from ..sensors import SensorParams, resolve_sensors
from ..layout import N_INFO, OBS_HIGH, OBS_LOW, REPORT
from ..simulator import BoatSimulator, RewardWeights
from ..trailer import FAILURE_REASONS, LOADED, RUNNING, TrailerParams
from .info import report_info

__all__ = ["TrailerLoadingEnv", "load_params", "info_from_report", "check_arguments"]


def load_params(params: BoatParams | str | os.PathLike[str] | None) -> BoatParams:
    """A :class:`BoatParams` from an instance, a TOML path, or ``None`` (the Premier Intrigue)."""
    if params is None:
        return PREMIER_INTRIGUE
    if isinstance(params, BoatParams):
        return params
    if isinstance(params, (str, os.PathLike)):
        return BoatParams.from_toml(params)
    raise ValueError(f"params must be a BoatParams, a TOML path or None, got {params!r}")


def check_arguments(trailer: Any, sensors: Any, reward_weights: Any, substeps: Any
                    ) -> tuple[TrailerParams, SensorParams, RewardWeights]:
    """The env's ``trailer``, ``sensors`` and ``reward_weights`` (both: a preset name too; defaults for ``None``),
    type-checked with ``substeps``; ``ValueError`` naming the argument (``0`` or ``{}`` are not the defaults)."""
    if trailer is not None and not isinstance(trailer, TrailerParams):
        raise ValueError(f"trailer must be a TrailerParams or None, got {type(trailer).__name__} {trailer!r}")
    if isinstance(substeps, (bool, np.bool_)):  # (an int to isinstance, but not a count)
        raise ValueError(f"substeps must be an integer in [1, 100], got {substeps!r}")
    return trailer or TrailerParams(), resolve_sensors(sensors), resolve_reward(reward_weights)


_R = REPORT.at
_STATUS, _MEASURED_WIND = _R.status, _R.measured_wind   # (plain ints: read every step)
_NOT_FAILED = frozenset((RUNNING, LOADED))


def info_from_report(rep: np.ndarray, start: EpisodeStart) -> dict[str, Any]:
    """The ``info`` dict of one boat from its report row (a copy the caller owns)."""
    v = rep.tolist()  # Python floats: one conversion instead of a numpy scalar per key
    status = int(v[_STATUS])
    info = report_info(v, rep, False, status, status == LOADED, (start.wind_speed, start.wind_from),
                       (v[_MEASURED_WIND], v[_MEASURED_WIND + 1]), start.anemometer)
    if status not in _NOT_FAILED:
        info["failure_reason"] = FAILURE_REASONS[status]
    return info


class TrailerLoadingEnv(gym.Env[np.ndarray, np.ndarray]):
    """
    ## Description

    The boat of the paper "ATLS: Automated Trailer Loading for Surface Vessels" (a Premier Intrigue
    pontoon, 8.36 m x 3.1 m, twin Honda BF250 outboards steered together) starts 40-120 m from its
    trailer and must be driven onto it: bow at the winch stop, inside the guide-ons' 30 cm clearance,
    heading aligned, at a speed it can load with, in gusty wind. Physics: Fossen's 3-DOF model with the
    paper's identified Table I coefficients, RK4 at ``substeps`` per 0.1 s control step, Blendermann wind
    loads from the apparent wind, an engine RPM lag and azimuth rate limit, neutral gear below 630 RPM, and
    the site rule of the paper: |RPM| <= 650 in the loading zone. Everything is in the **trailer frame**:
    origin at the docking point (where the bow stops), x up the ramp along the docking heading, y left,
    psi counter-clockwise; a boat lined up behind the trailer has x < 0, y = 0, psi = 0.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``:

    | index | action | maps to |
    |---|---|---|
    | 0 | engine speed command | ``a * rpm_max`` RPM (2000; negative = reverse; \\|n\\| < 630 is neutral) |
    | 1 | azimuth command | ``a * azimuth_max`` rad (35 deg; positive turns the thrust to port) |

    Finite actions outside [-1, 1] are clipped; a non-finite action raises ``ValueError``. In the loading
    zone the RPM command is capped at 650. The engines follow the commands through a first-order lag
    (``params.rpm_time_constant``) and a rate limit (``params.azimuth_rate``).

    ## Observation Space

    ``Box(low, high, (13,), float32)``. Indices 0-6 are the state estimate, ``info["estimated_state"]``,
    from the source ``localization`` picks: ``"kf"`` (default) the Kalman filter of
    :mod:`atls_gym.localization`, fusing at 10 Hz the trailer survey (RTK/AHRS, once), the GNSS/INS
    (10 Hz, biased and noisy) and the bow camera's AprilTag detections (6.9 FPS, 58.4 deg FOV, up to
    ~60 m, errors from the tag's geometry that vanish toward it, missed frames); ``"raw"`` the latest raw
    measurement (the camera's pose in a step with a detection, else the GNSS/INS pose; velocities from
    the INS); ``"truth"`` the true state. Estimated velocities are over ground (through the water without
    a current). How sure the filter is goes in ``info["estimate_std"]``, not in the observation.

    | index | observation | unit | bounds |
    |---|---|---|---|
    | 0, 1 | x, y of the CG, estimated | m | +-300 |
    | 2, 3 | cos psi, sin psi, estimated | - | +-1 |
    | 4, 5 | surge u, sway v, estimated | m/s | +-10 |
    | 6 | yaw rate r, estimated | rad/s | +-3 |
    | 7 | engine speed / rpm_max (actual) | - | +-1 |
    | 8 | azimuth / azimuth_max (actual) | - | +-1 |
    | 9 | apparent wind speed (anemometer; 0 when off) | m/s | 0..60 |
    | 10, 11 | cos, sin of the apparent wind angle (from the bow, port +; 0 when off) | - | +-1 |
    | 12 | RPM limit now in force / rpm_max | - | 0..1 |

    ## Rewards

    Per step (:mod:`atls_gym.reward`, weights :class:`~atls_gym.reward.RewardWeights`, default preset
    ``"shaped"``): the potential-based shaping ``0.995 Phi(s') - Phi(s)`` (Ng, Harada & Russell 1999;
    ``Phi(s') = 0`` when the episode terminates), ``-0.025`` per step, ``-0.005 |a|^2`` for effort,
    ``+600`` when loaded and ``-5`` on a collision, a misaligned or too fast arrival, grounding, leaving
    the arena or a diverged state (whose step is not kept: ``-Phi(s)`` of the last kept state, the time,
    effort and failure terms). ``Phi`` (0..40) rises from 0 at 250 m to 40 at the docking point lined up:
    half for progress (linear in the bow's distance), half for being lined up near the mouth
    (``exp(-d/20 m - |lateral|/1 m - |heading|/0.2 rad)``). Shaping leaves the best policy that of the
    time, effort and terminal terms (with the algorithm's discount 0.995), and with these weights only
    loading gives a positive return. ``reward_weights="progress"`` is the reward of version 0.1.0;
    ``"guided"`` adds +0.2 per metre of progress to the shaped reward (a slope toward the trailer for
    policies that have not loaded yet, which shaping alone does not give; ``atls_gym.reward``).

    ## Starting State

    Drawn from the scenario (:mod:`atls_gym.scenarios`): ``"paper"`` (default) 50-120 m out, any heading,
    mean wind ~6 m/s (2-11) from any direction with gusts that never exceed 11 m/s; ``"calm"``;
    ``"strong"`` (8-15 m/s, no limit). The engines start in
    neutral. ``reset(options=...)`` overrides: ``initial_pose`` (x, y, psi), ``initial_speed``,
    ``wind_speed``, ``wind_from``, ``gusts``, ``anemometer``, ``current``; unknown keys raise ``ValueError``.

    ## Episode End

    Terminated when loaded (``info["is_success"]``) or on failure (``info["failure_reason"]``:
    ``collision``, an impact on a guide-on faster than 0.5 m/s, e.g. the bow into a rail's end, while
    leaning on or sliding along the padded guide-ons is allowed (they push back, as on a real trailer;
    ``TrailerParams(guide_on_max_impact=0)`` makes any contact a collision), ``misaligned`` or ``too_fast`` at the winch stop, ``grounded``
    beside the trailer or on the shore, ``out_of_bounds`` beyond 250 m, ``diverged`` when the boat's state
    turns NaN or inf, a model pushed beyond what it is valid for: the step is not kept, the observation is
    finite and inside the space, the reward ``-Phi(s)`` and the time, effort and failure terms); truncated at 2000 steps (200 s) by the
    registered time limit (a time-out is ``truncated``, with no ``failure_reason``). Thresholds: :class:`~atls_gym.trailer.TrailerParams`.
    No failure is ``None`` in both envs: here the key is absent (``info.get("failure_reason")`` is
    ``None``), in the vector env its entry is ``None`` (masked by ``_failure_reason``), as Gymnasium's
    ``SyncVectorEnv`` builds it from this env.

    ## Arguments

    ``gym.make("TrailerLoading-v0", scenario="paper", params=None, trailer=None, sensors=None,
    render_mode=None, substeps=2, integrator="rk4", reward_weights=None, localization="kf")``: ``params`` a
    :class:`~atls_gym.params.BoatParams` or a TOML path; ``trailer`` a
    :class:`~atls_gym.trailer.TrailerParams`; ``sensors`` a preset name, ``"paper"`` (default: calibrated
    to the paper's measured localization) or ``"degraded"`` (the previous default, a hard case for
    robustness studies), or a :class:`~atls_gym.sensors.SensorParams`; ``localization`` ``"kf"``,
    ``"raw"`` or ``"truth"`` (see Observation Space).
    ``info`` carries ``is_success``, ``status`` (the :mod:`~atls_gym.trailer` code), ``reward``, ``true_state``,
    ``estimated_state`` (what the observation was built from), ``longitudinal_error``,
    ``lateral_error``, ``heading_error`` (true, bow to the docking point), ``distance``, ``wind`` (true, with
    gusts), ``wind_mean``, ``measured_wind`` (the anemometer's apparent wind converted to the true wind
    (speed m/s, from rad, trailer frame) with the estimated velocity and heading; (0.0, 0.0) with the
    anemometer off), ``anemometer``, ``rpm``, ``azimuth``, ``rpm_limit``, ``in_loading_zone``,
    ``guide_on_impact`` (the fastest normal speed [m/s] of the hull into a guide-on during the step, 0
    without contact; above ``trailer.guide_on_max_impact`` it is a collision), ``estimate_std`` (the
    Kalman filter's std of ``estimated_state``'s x, y [m], psi [rad], u, v [m/s], r [rad/s]; zeros with
    ``localization="truth"``) and ``bow_lateral_std`` (its std of the bow's position across the trailer
    axis [m], what decides whether the bow clears the guide-ons). ``env.unwrapped`` keeps
    the arguments as ``scenario``, ``params``, ``trailer``, ``sensors``, ``substeps``, ``integrator``,
    ``reward_weights`` and ``localization``.

    Render modes: ``"rgb_array"`` (640x480 RGB frames, a few ms each) and, where pygame is installed
    (``pip install "atls-gym[human]"``), ``"human"``: a window if there is a display, else one warning
    and nothing drawn.

    ## Version History

    The id stays ``-v0`` until ATLS-Gym 1.0: until then each release lists here what changed the env's
    results, with the figures before and after (details in CHANGELOG.md); from 1.0 on, such a change
    gets a new version.

    * v0, unreleased (issue 24): the default reward is the potential-based ``"shaped"`` preset; 0.1.0's reward
      (+1 per metre of progress, an alignment penalty, +100 / -25 at the end) is ``reward_weights="progress"``.
      On seeded ``paper`` episodes (``tests/test_rl_reward.py``) rushing straight in and grounding beside
      the trailer returned +7.6..+58.5 under 0.1.0's reward and -42.8..-55.7 now; loitering to the time-out
      -68.6..-145.6 then, -163.4..-199.4 now; the planner (no deadline, seeds 0-2) grounded +43.1 then,
      -96.5 now, loaded +165.9 then, +496.5 now, timed out -60.9 then, -209.4 now (measured before issue
      25's sensors and wind). The dynamics, observations and episode ends are unchanged.
    * v0, unreleased (issue 25): the sensors and the wind as the paper measured them. The localization
      sharpens toward the trailer (a 14-state EKF in the surveyed frame, the camera's errors from the
      tag's geometry; ``sensors="paper"``, the previous sensors kept as ``"degraded"``), the ``paper``
      scenario's gusts never exceed 11 m/s, and ``info`` carries ``estimate_std`` and
      ``bow_lateral_std``. The filter's mean heading error at 0-23 / 23-36 / 36-60 m: 2.08 / 2.44 / 2.50
      deg (0.1.0: 2.3 / 2.5 / 2.6); the bow within the clearance at the mouth by the estimate on 64 % of
      lined-up approaches (60 %); the paper's planner on seeds 0-199, first attempt: 108/200 (110/200),
      with the bail 105/200 (113/200), with the anemometer off 66/200; with the true state 178/200
      (178/200, bail on), with guide-ons flared 0.3 m 153/200 (152/200, bail on); ``calm``, first
      attempt: 104/200; episodes with gusts over 11 m/s: none (about 1 in 3).
    * v0, 0.1.0: the first version.
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": 10}

    def __init__(self, scenario: str | Scenario = "paper", params: BoatParams | str | os.PathLike[str] | None = None,
                 trailer: TrailerParams | None = None, sensors: str | SensorParams | None = None,
                 render_mode: str | None = None, substeps: int = 2, integrator: str = "rk4",
                 reward_weights: RewardWeights | str | None = None, localization: str = "kf") -> None:
        if render_mode == "human" and not human_render_available():
            raise gym.error.DependencyNotInstalled(HUMAN_NEEDS_PYGAME)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.scenario = get_scenario(scenario)
        self.params = load_params(params)
        self.trailer, self.sensors, self.reward_weights = check_arguments(trailer, sensors, reward_weights,
                                                                          substeps)
        self.render_mode = render_mode
        self.substeps, self.integrator = substeps, integrator
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)
        self._sim = BoatSimulator(1, self.params, self.trailer, self.sensors, substeps=substeps,
                                  integrator=integrator, reward=self.reward_weights, localization=localization)
        self.localization = localization
        self.dt = self._sim.dt
        self._bind_rows()
        self._action_buf = np.zeros(2)   # non-float actions are cast here (numpy's rules), then checked
        self._rngs: list[np.random.Generator] = []
        self._start: EpisodeStart | None = None
        self._elapsed = 0
        self._track: list[tuple[float, float]] = []
        self._renderer: Renderer | None = None

    def _bind_rows(self) -> None:
        # Views of the simulator's rows (its arrays are never reallocated): the step copies them.
        self._obs_row = self._sim.obs[0]
        self._info_row = self._sim.report[0, :N_INFO]   # not the raw-measurement columns: a shorter copy

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._bind_rows()   # (a copied view would be a detached array)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        rng = self.np_random
        self._start = sample_start(rng, self.scenario, options)
        self._sim.reset_boat(0, rng, self._start)
        self._rngs = [rng]
        self._elapsed = 0
        self._track = [self._start.pose[:2]]
        if self.render_mode == "human":
            self.render()
        return self._sim.obs[0].copy(), info_from_report(self._sim.report[0, :N_INFO].copy(), self._start)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._start is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        # The common case first: a float ndarray of shape (2,), whose tolist() gives the float64 values
        # numpy's cast would. Anything else goes through numpy's cast (ints, lists, ...).
        if type(action) is np.ndarray and action.shape == (2,):
            a0, a1 = action.tolist()
            if type(a0) is not float or type(a1) is not float:
                a0, a1 = self._cast_action(action)
        else:
            a0, a1 = self._cast_action(action)
        if (a0 - a0) + (a1 - a1) != 0.0:   # x - x is 0.0 for a finite x, NaN for inf and NaN
            raise ValueError(f"action must be finite, got {action!r}")
        self._sim.step_one(a0, a1, self._rngs[0])
        self._elapsed += 1
        rep = self._info_row.copy()
        info = info_from_report(rep, self._start)
        if self.render_mode is not None:
            self._track.append((rep[_R.true_state], rep[_R.true_state + 1]))
            if self.render_mode == "human":
                self.render()
        return self._obs_row.copy(), info["reward"], info["status"] != RUNNING, False, info

    def _cast_action(self, action: Any) -> tuple[float, float]:
        """``action`` as two Python floats after numpy's cast to float64; ValueError if not of shape (2,)."""
        try:
            shape = action.shape if isinstance(action, np.ndarray) else np.shape(action)
        except ValueError:   # a ragged sequence
            raise ValueError(f"action must be numeric of shape (2,), got {action!r}") from None
        if shape != (2,):
            raise ValueError(f"action must have shape (2,), got shape {shape}: {action!r}")
        buf = self._action_buf
        try:
            buf[:] = action
        except (TypeError, ValueError):
            raise ValueError(f"action must be numeric of shape (2,), got {action!r}") from None
        a0, a1 = buf.tolist()
        return a0, a1

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn('render() called without a render_mode; use gym.make(..., render_mode="rgb_array")')
            return None
        if self._start is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        if self.render_mode == "human" and not human_window_available():
            return None
        if self._renderer is None:
            self._renderer = Renderer(self.params, self.trailer)
        rep = self._sim.report[0]
        t = _R.true_state
        frame = self._renderer.frame([(rep[t], rep[t + 1], rep[t + 2])], [np.array(self._track)],
                                     (rep[_R.wind_speed], rep[_R.wind_from]),
                                     title=f"t = {self._elapsed * self.dt:.1f} s   RPM {rep[_R.rpm]:.0f}   "
                                           f"azimuth {math.degrees(rep[_R.azimuth]):.0f} deg")
        if self.render_mode == "human":
            self._renderer.show(frame, self.metadata["render_fps"])
            return None
        return frame

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
