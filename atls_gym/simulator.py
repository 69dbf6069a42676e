"""The batched boat simulator that both environments step: N boats, one compiled kernel, one physics.

:class:`BoatSimulator` holds N boats in a numpy record array and advances them with a numba kernel
built from the model functions (:mod:`atls_gym.backend`): the actuators (:mod:`~atls_gym.propulsion`),
gusts and current (:mod:`~atls_gym.wind`), RK4 of the Fossen equations (:mod:`~atls_gym.dynamics`), the
loading-zone rule and episode checks (:mod:`~atls_gym.trailer`), the sensors (:mod:`~atls_gym.sensors`),
the localization Kalman filter (:mod:`~atls_gym.localization`) and the reward (:mod:`~atls_gym.reward`).
The single env is a simulator of one boat, the vector env of N, so the two share every line of physics
and give the same trajectories for the same seeds.

The kernels are compiled when first used in a process (a few seconds), not cached on disk: numba's
cache is keyed on the kernel's own source file, so an edit to a model function in another module would
run stale code.

Randomness: every boat draws from its own ``numpy.random.Generator`` (the env's ``np_random``): the
episode start at reset, then standard normals in blocks of :data:`NOISE_BLOCK` steps. A boat's draws
therefore do not depend on the other boats, and the kernel never calls a random generator itself.
Every step uses all :data:`N_NOISE` draws whatever happens (a camera frame or not), so the draws stay
aligned between boats and envs.
"""

from __future__ import annotations

import functools
import math
from typing import Sequence

import numba
import numpy as np
from numba.experimental import jitclass

from .backend import numba_version
from .dynamics import euler_step, rk4_step
from .params import BoatParams
from .propulsion import actuator_step
from .reward import RewardWeights, potential, reward_settings, step_reward
from .scenarios import EpisodeStart
from .localization import (FILTER_DTYPE, LOCALIZATION_MODES, FilterParams, cg_from_tag, filter_estimate,
                           filter_estimate_std, filter_init, filter_predict, filter_update_camera, filter_update_gnss,
                           filter_update_ins)
from .sensors import (SensorParams, anemometer_measurement, camera_detects, camera_frame_due, camera_measurement,
                      camera_sees_tag, draw_survey_error, gnss_ins_measurement, true_wind)
from .trailer import (COLLISION, OUT_OF_BOUNDS, RUNNING, TrailerParams, docking_errors, guide_on_contact,
                      in_loading_zone, trailer_status)
from .wind import apparent_wind, gauss_markov_step

__all__ = ["BoatSimulator", "RewardWeights", "OBS_NAMES", "OBS_LOW", "OBS_HIGH", "NOISE_BLOCK", "N_NOISE", "REPORT",
           "N_INFO"]

NOISE_BLOCK = 64
"""Steps of standard normals drawn at a time per boat."""
N_NOISE = 22
"""Standard normals per boat and step: 0-3 gust speed, gust direction, current speed, current direction;
4-6 GNSS/INS bias drive (x, y, heading); 7-9 camera correlated error drive (longitudinal, lateral,
heading); 10-15 GNSS/INS white noise (x, y, heading, vx, vy, yaw rate); 16 camera missed-detection draw;
17-18 anemometer (speed, angle); 19-21 the camera's corner noise (longitudinal, lateral, heading)."""

OBS_NAMES = ("x", "y", "cos_psi", "sin_psi", "u", "v", "r", "rpm", "azimuth", "wind_speed", "cos_wind",
             "sin_wind", "rpm_limit")
OBS_LOW = np.array([-300, -300, -1, -1, -10, -10, -3, -1, -1, 0, -1, -1, 0], dtype=np.float32)
OBS_HIGH = np.array([300, 300, 1, 1, 10, 10, 3, 1, 1, 60, 1, 1, 1], dtype=np.float32)

# Columns of the per-boat report the kernel writes each step: what `info` is built from (the first N_INFO),
# then the raw measurements. estimated_state is what the observation was built from (filter, raw measurement or truth); measured_wind
# the anemometer's true-wind estimate; gnss_ins the raw GNSS/INS report (x, y, psi, vx, vy, r; surveyed
# trailer frame); camera_frame 1 when a frame was taken, camera_detected 1 when it detected the tag,
# camera its detection (longitudinal, lateral, relative heading; camera frame; 0 without one);
# guide_on_impact the fastest normal speed [m/s] of a hull point into a guide-on during the step (0: none);
# estimate_std the filter's std of estimated_state (0 with "truth"), bow_lateral_std that of the bow across
# the trailer axis.
REPORT = dict(true_state=slice(0, 6), estimated_state=slice(6, 12), longitudinal_error=12, lateral_error=13,
              heading_error=14, distance=15, wind_speed=16, wind_from=17, rpm=18, azimuth=19, rpm_limit=20,
              reward=21, status=22, in_loading_zone=23, measured_wind=slice(24, 26), guide_on_impact=26,
              estimate_std=slice(27, 33), bow_lateral_std=33,
              gnss_ins=slice(34, 40), camera_frame=40, camera_detected=41, camera=slice(42, 45))
_N_REPORT = 45
N_INFO = 34
"""Report columns ``info`` is built from (the rest are the raw measurements, for tests and benchmarks)."""

BOAT_DTYPE = np.dtype([
    ("x", "f8"), ("y", "f8"), ("psi", "f8"), ("u", "f8"), ("v", "f8"), ("r", "f8"),
    ("rpm", "f8"), ("alpha", "f8"),
    ("gust_speed", "f8"), ("gust_dir", "f8"), ("cur_speed_dev", "f8"), ("cur_dir_dev", "f8"),
    # sensors: trailer survey error, GNSS/INS biases, camera error processes (unit std), frame phase and
    # the tag's mounting error
    ("survey_x", "f8"), ("survey_y", "f8"), ("survey_psi", "f8"),
    ("gnss_bx", "f8"), ("gnss_by", "f8"), ("gnss_bpsi", "f8"),
    ("cam_e_lon", "f8"), ("cam_e_lat", "f8"), ("cam_e_head", "f8"), ("cam_phase", "f8"), ("tag_yaw", "f8"),
    ("wind_mean_speed", "f8"), ("wind_mean_from", "f8"), ("wind_max_speed", "f8"),
    ("gust_speed_sigma", "f8"), ("gust_speed_tc", "f8"), ("gust_dir_sigma", "f8"), ("gust_dir_tc", "f8"),
    ("cur_mean_speed", "f8"), ("cur_mean_set", "f8"),
    ("cur_speed_sigma", "f8"), ("cur_dir_sigma", "f8"), ("cur_tc", "f8"),
    ("anemometer", "f8"), ("prev_dist", "f8"), ("active", "?"), ("cursor", "i8"),
] + [(name, FILTER_DTYPE.fields[name][0]) for name in FILTER_DTYPE.names])   # the Kalman filter (atls_gym.localization)


_rk4 = numba_version(rk4_step)
_euler = numba_version(euler_step)
_actuators = numba_version(actuator_step)
_gauss_markov = numba_version(gauss_markov_step)
_apparent_wind = numba_version(apparent_wind)
_docking_errors = numba_version(docking_errors)
_in_zone = numba_version(in_loading_zone)
_status = numba_version(trailer_status)
_guide_ons = numba_version(guide_on_contact)
_sees_tag = numba_version(camera_sees_tag)
_frame_due = numba_version(camera_frame_due)
_detects = numba_version(camera_detects)
_camera = numba_version(camera_measurement)
_gnss_ins = numba_version(gnss_ins_measurement)
_anemometer = numba_version(anemometer_measurement)
_true_wind = numba_version(true_wind)
_cg_from_tag = numba_version(cg_from_tag)
_kf_init = numba_version(filter_init)
_kf_predict = numba_version(filter_predict)
_kf_gnss = numba_version(filter_update_gnss)
_kf_ins = numba_version(filter_update_ins)
_kf_camera = numba_version(filter_update_camera)
_kf_estimate = numba_version(filter_estimate)
_kf_std = numba_version(filter_estimate_std)
_potential = numba_version(potential)
_reward = numba_version(step_reward)


@numba.njit
def _wrap(angle):  # pragma: no cover - compiled
    return math.atan2(math.sin(angle), math.cos(angle))


@numba.njit
def _wind_and_current(b):  # pragma: no cover - compiled
    """Boat ``b``'s true wind (speed m/s, from rad) and current velocity (x, y m/s, trailer frame) now.

    Gusts never take the wind above ``wind_max_speed`` (the scenario's site limit; never below the mean)."""
    cs = max(0.0, b.cur_mean_speed + b.cur_speed_dev)
    cset = b.cur_mean_set + b.cur_dir_dev
    return (min(max(0.0, b.wind_mean_speed + b.gust_speed), max(b.wind_max_speed, b.wind_mean_speed)),
            b.wind_mean_from + b.gust_dir, cs * math.cos(cset), cs * math.sin(cset))


@numba.njit
def _observe(b, i, xi, P, T, S, C, obs, report, init):  # pragma: no cover - compiled
    """Sensors, Kalman filter, observation and report of boat ``b`` (row ``i``) in its current true state.

    ``init``: the episode's first measurement, which starts the filter (the error processes and the
    camera phase stay as ``reset_boat`` drew them; no camera frame).
    """
    lon, lat, head, dist = _docking_errors(b.x, b.y, b.psi, P)
    bx, by = lon, lat   # the bow (camera), trailer frame
    c = math.cos(b.psi)
    s = math.sin(b.psi)
    ws, wf, cx, cy = _wind_and_current(b)
    if not init:
        # Gauss-Markov steps of the sensor errors, coefficients precomputed (gauss_markov_step's exp and
        # sqrt are a sizeable part of this function's cost).
        b.gnss_bx = C.gm_gnss_position_a * b.gnss_bx + C.gm_gnss_position_b * xi[4]
        b.gnss_by = C.gm_gnss_position_a * b.gnss_by + C.gm_gnss_position_b * xi[5]
        b.gnss_bpsi = C.gm_gnss_heading_a * b.gnss_bpsi + C.gm_gnss_heading_b * xi[6]
        b.cam_e_lon = C.gm_camera_a * b.cam_e_lon + C.gm_camera_b * xi[7]
        b.cam_e_lat = C.gm_camera_a * b.cam_e_lat + C.gm_camera_b * xi[8]
        b.cam_e_head = C.gm_camera_a * b.cam_e_head + C.gm_camera_b * xi[9]
    # Velocity over ground (what GNSS/INS measures and the anemometer moves with): through water + current.
    gu = b.u + c * cx + s * cy
    gv = b.v - s * cx + c * cy
    mx, my, mpsi, mvx, mvy, mr = _gnss_ins(b.x, b.y, b.psi, c * gu - s * gv, s * gu + c * gv, b.r,
                                           b.survey_x, b.survey_y, b.survey_psi, b.gnss_bx, b.gnss_by,
                                           b.gnss_bpsi, xi[10], xi[11], xi[12], xi[13], xi[14], xi[15], S)
    due = False
    if not init:
        due, b.cam_phase = _frame_due(b.cam_phase, C.dt, S)
    detected = False
    if due:  # (the geometry only when a frame is taken: the kernel's time is precious)
        detected = _detects(_sees_tag(bx, by, b.psi, S), due, xi[16], dist, S)
    clon = 0.0
    clat = 0.0
    chead = 0.0
    if detected:
        clon, clat, chead = _camera(bx, by, b.psi, xi[19], xi[20], xi[21], b.cam_e_lon, b.cam_e_lat, b.cam_e_head,
                                    b.tag_yaw, S)
    # The filter runs in every mode (same cost, same draws); the mode only picks what is observed.
    if init:
        _kf_init(b, mx, my, mpsi, S)
    else:
        _kf_predict(b, C.dt, S)
        _kf_gnss(b, mx, my, mpsi, S)
    _kf_ins(b, mvx, mvy, mr, S)
    if detected:
        _kf_camera(b, clon, clat, chead, S)
    mode = int(C.localization)
    rep = report[i]
    if mode == 2:    # "truth": certain
        for j in range(27, 34):
            rep[j] = 0.0
    else:
        rep[27], rep[28], rep[29], rep[30], rep[31], rep[32], rep[33] = _kf_std(b, P.bow_offset)
    if mode == 0:    # "kf"
        ex, ey, epsi, eu, ev, er = _kf_estimate(b)
        wu, wv = eu, ev
    elif mode == 1:  # "raw": the camera's own pose when it has a detection, else the GNSS/INS pose
        if detected:
            epsi = _wrap(-chead)
            ex, ey = _cg_from_tag(clon, clat, epsi, S)
        else:
            ex, ey, epsi = mx, my, mpsi
        cm = math.cos(mpsi)
        sm = math.sin(mpsi)
        eu = cm * mvx + sm * mvy
        ev = -sm * mvx + cm * mvy
        er = mr
        wu, wv = eu, ev
    else:            # "truth"
        ex, ey, epsi, eu, ev, er = b.x, b.y, b.psi, gu, gv, b.r   # velocities over ground, as kf and raw
        wu, wv = gu, gv
    zone = _in_zone(b.x, b.y, b.psi, P, T)
    limit = min(T.zone_rpm_limit, P.rpm_max) if zone else P.rpm_max
    o = obs[i]
    o[0] = min(max(ex, -300.0), 300.0)
    o[1] = min(max(ey, -300.0), 300.0)
    o[2] = math.cos(epsi)
    o[3] = math.sin(epsi)
    o[4] = min(max(eu, -10.0), 10.0)
    o[5] = min(max(ev, -10.0), 10.0)
    o[6] = min(max(er, -3.0), 3.0)
    o[7] = min(max(b.rpm / P.rpm_max, -1.0), 1.0)
    o[8] = min(max(b.alpha / P.azimuth_max, -1.0), 1.0)
    if b.anemometer > 0.5:
        # The anemometer sees the apparent wind, from the boat's velocity over ground.
        app_speed, app_angle = _apparent_wind(gu, gv, b.psi, ws, wf)
        meas_speed, meas_angle = _anemometer(app_speed, app_angle, xi[17], xi[18], S)
        o[9] = min(meas_speed, 60.0)
        o[10] = math.cos(meas_angle)
        o[11] = math.sin(meas_angle)
        rep[24], rep[25] = _true_wind(meas_speed, meas_angle, wu, wv, epsi)
    else:
        o[9] = 0.0
        o[10] = 0.0
        o[11] = 0.0
        rep[24] = 0.0
        rep[25] = 0.0
    o[12] = limit / P.rpm_max
    rep[0] = b.x
    rep[1] = b.y
    rep[2] = b.psi
    rep[3] = b.u
    rep[4] = b.v
    rep[5] = b.r
    rep[6] = ex
    rep[7] = ey
    rep[8] = epsi
    rep[9] = eu
    rep[10] = ev
    rep[11] = er
    rep[12] = lon
    rep[13] = lat
    rep[14] = head
    rep[15] = dist
    rep[16] = ws
    rep[17] = _wrap(wf)
    rep[18] = b.rpm
    rep[19] = b.alpha
    rep[20] = limit
    rep[23] = 1.0 if zone else 0.0
    rep[34] = mx
    rep[35] = my
    rep[36] = mpsi
    rep[37] = mvx
    rep[38] = mvy
    rep[39] = mr
    rep[40] = 1.0 if due else 0.0
    rep[41] = 1.0 if detected else 0.0
    rep[42] = clon
    rep[43] = clat
    rep[44] = chead
    return dist


@numba.njit
def _step_boat(i, boats, cfg, actions, noise, obs, report):  # pragma: no cover - compiled
    # One record holds the boat, trailer, sensor and step settings (few arguments: numba's dispatch
    # costs ~0.15 us per argument, a sizeable part of a single env's step).
    P = T = S = C = cfg[0]
    b = boats[i]
    # The shaping's potential before the step, from the bow's errors the report still holds from the last one.
    phi = _potential(report[i, 13], report[i, 14], report[i, 15], C)
    xi = noise[i, b.cursor]
    b.cursor += 1
    a0 = min(max(actions[i, 0], -1.0), 1.0)
    a1 = min(max(actions[i, 1], -1.0), 1.0)
    # The site rule (paper V-C): |RPM| capped in the loading zone, judged from the true bow position.
    limit = min(T.zone_rpm_limit, P.rpm_max) if _in_zone(b.x, b.y, b.psi, P, T) else P.rpm_max
    rpm_cmd = min(max(a0 * P.rpm_max, -limit), limit)
    alpha_cmd = a1 * P.azimuth_max
    b.gust_speed = _gauss_markov(b.gust_speed, xi[0], C.dt, b.gust_speed_tc, b.gust_speed_sigma * b.wind_mean_speed)
    b.gust_dir = _gauss_markov(b.gust_dir, xi[1], C.dt, b.gust_dir_tc, b.gust_dir_sigma)
    b.cur_speed_dev = _gauss_markov(b.cur_speed_dev, xi[2], C.dt, b.cur_tc, b.cur_speed_sigma)
    b.cur_dir_dev = _gauss_markov(b.cur_dir_dev, xi[3], C.dt, b.cur_tc, b.cur_dir_sigma)
    ws, wf, cx, cy = _wind_and_current(b)
    n_sub = int(C.substeps)
    h = C.dt / n_sub
    x, y, psi, u, v, r = b.x, b.y, b.psi, b.u, b.v, b.r
    rpm, alpha = b.rpm, b.alpha
    impact = 0.0
    # Padded guide-ons push the hull back (rigid ones: the status check); a hull more than its length
    # from the trailer cannot touch them within a step.
    near = (T.guide_on_max_impact > 0.0 and b.x > -T.length - P.loa - 1.0 and b.x < P.loa
            and abs(b.y) < 0.5 * P.beam + T.clearance + T.flare_width + T.rail_width + P.loa)
    for _ in range(n_sub):
        rpm, alpha = _actuators(rpm, alpha, rpm_cmd, alpha_cmd, h, P)
        if C.rk4 > 0.5:
            x, y, psi, u, v, r = _rk4(x, y, psi, u, v, r, rpm, alpha, ws, wf, cx, cy, h, P, 0.0)
        else:
            x, y, psi, u, v, r = _euler(x, y, psi, u, v, r, rpm, alpha, ws, wf, cx, cy, h, P, 0.0)
        if near:
            x, y, u, v, r, hit = _guide_ons(x, y, psi, u, v, r, P, T)
            impact = max(impact, hit)
    b.x, b.y, b.psi, b.u, b.v, b.r = x, y, psi, u, v, r
    b.rpm, b.alpha = rpm, alpha
    status = int(_status(x, y, psi, u, P, T))
    if impact > T.guide_on_max_impact and status != OUT_OF_BOUNDS:
        status = COLLISION
    dist = _observe(b, i, xi, P, T, S, C, obs, report, False)
    rep = report[i]
    rep[21] = _reward(phi, b.prev_dist, dist, rep[13], rep[14], a0, a1, status, C)
    b.prev_dist = dist
    rep[22] = status
    rep[26] = impact


@numba.njit
def _step_kernel(boats, cfg, actions, noise, obs, report):  # pragma: no cover - compiled
    for i in range(boats.shape[0]):
        if boats[i].active:
            _step_boat(i, boats, cfg, actions, noise, obs, report)


@numba.njit(parallel=True)
def _step_kernel_parallel(boats, cfg, actions, noise, obs, report):  # pragma: no cover - compiled
    for i in numba.prange(boats.shape[0]):
        if boats[i].active:
            _step_boat(i, boats, cfg, actions, noise, obs, report)


@numba.njit
def _step_one_kernel(s, a0, a1):  # pragma: no cover - compiled
    """Boat 0 of a one-boat simulator, arrays ``s`` (:func:`_bound_arrays`), under the action (a0, a1):
    the single env's step (two floats written here are cheaper than a write into ``actions`` from Python)."""
    boats, actions = s.boats, s.actions
    actions[0, 0] = a0
    actions[0, 1] = a1
    if boats[0].active:
        _step_boat(0, boats, s.cfg, actions, s.noise, s.obs, s.report)


def _entry_point(kernel, args: tuple) -> object:
    """The compiled entry point of the numba function ``kernel`` for the types of ``args`` (compiled now
    if need be).

    Calling it skips numba's per-call type dispatch (``typeof`` of every argument and the overload
    lookup): ~0.9 us of a single boat's step for the step kernel's six arguments, two of them record
    arrays, against ~0.25 us for the entry point. It does no type checks: it must only ever be called
    with arguments of exactly these types, which the simulator guarantees by binding its own arrays
    (:meth:`BoatSimulator.step`).
    """
    return kernel.compile(tuple(numba.typeof(a) for a in args))


_ARRAY_NAMES = ("boats", "cfg", "actions", "noise", "obs", "report")
_BOUND_CLASSES: dict[tuple, type] = {}


def _bound_arrays(args: tuple) -> object:
    """The simulator's arrays ``args`` (in the order of :data:`_ARRAY_NAMES`) in one numba jitclass
    instance: a single kernel argument that is passed in ~0.01 us, where the six arrays cost ~0.2 us
    (numba wraps every array argument anew on each call)."""
    types = tuple(numba.typeof(a) for a in args)
    cls = _BOUND_CLASSES.get(types)
    if cls is None:
        class SimArrays:
            def __init__(self, boats, cfg, actions, noise, obs, report):
                self.boats = boats
                self.cfg = cfg
                self.actions = actions
                self.noise = noise
                self.obs = obs
                self.report = report

        cls = _BOUND_CLASSES[types] = jitclass(list(zip(_ARRAY_NAMES, types)))(SimArrays)
    return cls(*args)


PARALLEL_MIN_BOATS = 256
"""From this many boats on, the kernel spreads the boats over the CPU cores (numba threads); below,
the start-up cost of the threads outweighs the gain."""


@numba.njit
def _observe_kernel(boats, i, cfg, xi, obs, report):  # pragma: no cover - compiled
    c = cfg[0]
    boats[i].prev_dist = _observe(boats[i], i, xi, c, c, c, c, obs, report, True)
    report[i, 21] = 0.0
    report[i, 22] = RUNNING


class BoatSimulator:
    """N boats on one trailer site, stepped together at the control rate.

    :param num_boats: number of boats N.
    :param params: the boat (all N boats are the same boat).
    :param trailer: trailer, ramp and loading-zone geometry.
    :param sensors: the sensor suite (:mod:`atls_gym.sensors`).
    :param dt: control step [s] (the paper's system rate is 10 Hz).
    :param substeps: physics sub-steps per control step (the actuators and RK4 run at dt / substeps).
    :param integrator: ``"rk4"`` (default) or ``"euler"``.
    :param reward: reward weights.
    :param localization: what the observation is built from (:data:`~atls_gym.localization.LOCALIZATION_MODES`):
        ``"kf"`` the Kalman filter (default), ``"raw"`` the latest raw measurement, ``"truth"`` the true state.
    :param filter_params: the filter's tuning (default :class:`~atls_gym.localization.FilterParams`).

    The arrays :attr:`boats`, :attr:`cfg`, :attr:`actions`, :attr:`noise`, :attr:`obs` and
    :attr:`report` are allocated once and bound to the compiled kernel on the first step: write into
    them (``sim.actions[:] = a``), never rebind them.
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
        if integrator not in ("rk4", "euler"):
            raise ValueError(f"integrator must be 'rk4' or 'euler', got {integrator!r}")
        if not (isinstance(substeps, int) and 1 <= substeps <= 100):
            raise ValueError(f"substeps must be an integer in [1, 100], got {substeps!r}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and 0 < dt <= 1.0):
            raise ValueError(f"dt must be in (0, 1] s, got {dt!r}")
        self.num_boats = num_boats
        self.params, self.trailer, self.sensors, self.reward = params, trailer, sensors, reward
        self.localization, self.filter_params = localization, filter_params
        self.dt, self.substeps, self.integrator = float(dt), substeps, integrator
        settings = dict(dt=dt, substeps=substeps, rk4=integrator == "rk4", **reward_settings(reward),
                        localization=LOCALIZATION_MODES.index(localization))
        gnss = sensors.gnss_ins
        for name, tau, sigma in (("gnss_position", gnss.position_bias_time_constant, gnss.position_bias_sigma),
                                 ("gnss_heading", gnss.heading_bias_time_constant, gnss.heading_bias_sigma),
                                 ("camera", sensors.camera.error_time_constant, 1.0)):
            # x' = a x + b xi: gauss_markov_step's coefficients for the step dt (tau 0: white)
            a = math.exp(-dt / tau) if tau > 0 else 0.0
            settings[f"gm_{name}_a"], settings[f"gm_{name}_b"] = a, sigma * math.sqrt(1.0 - a * a)
        self.cfg = _merge_records(params.as_record(), trailer.as_record(), sensors.as_record(),
                                  filter_params.as_record(), settings)
        self.boats = np.zeros(num_boats, dtype=BOAT_DTYPE)
        self.boats["active"] = True
        self.boats["cursor"] = NOISE_BLOCK
        self.noise = np.zeros((num_boats, NOISE_BLOCK, N_NOISE), dtype=np.float32)
        self.obs = np.zeros((num_boats, len(OBS_NAMES)), dtype=np.float32)
        self.report = np.zeros((num_boats, _N_REPORT))
        self.actions = np.zeros((num_boats, 2))
        self._refill_due = 0  # steps before some boat's noise block may run out
        self._kernel_args = (self.boats, self.cfg, self.actions, self.noise, self.obs, self.report)
        self._step_call = None      # the compiled kernels bound to the arrays, made on their first use
        self._step_one_call = None

    def __getstate__(self) -> dict:
        # The bound kernels hold compiled code and this simulator's arrays: a copy binds its own.
        return {**self.__dict__, "_step_call": None, "_step_one_call": None}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._kernel_args = (self.boats, self.cfg, self.actions, self.noise, self.obs, self.report)

    def reset_boat(self, i: int, rng: np.random.Generator, start: EpisodeStart) -> None:
        """Start boat ``i`` from ``start``; its gusts, sensor errors and first measurement are drawn from ``rng``."""
        b = self.boats[i]
        b["x"], b["y"], b["psi"] = start.pose
        b["u"], b["v"], b["r"] = start.speed, 0.0, 0.0
        b["rpm"], b["alpha"] = 0.0, 0.0   # engines idle in neutral, straight ahead
        self.report[i, REPORT["guide_on_impact"]] = 0.0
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
        _observe_kernel(self.boats, i, self.cfg, xi, self.obs, self.report)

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
            kernel = _step_kernel_parallel if self.num_boats >= PARALLEL_MIN_BOATS else _step_kernel
            call = self._step_call = functools.partial(_entry_point(kernel, self._kernel_args), *self._kernel_args)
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
            arrays = _bound_arrays(self._kernel_args)
            call = self._step_one_call = functools.partial(_entry_point(_step_one_kernel, (arrays, 0.0, 0.0)), arrays)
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


def _merge_records(*parts: np.ndarray | dict[str, float]) -> np.ndarray:
    """One float64 record from several records/dicts; field names must not clash."""
    names: list[str] = []
    values: list[float] = []
    for part in parts:
        items = part.items() if isinstance(part, dict) else ((n, part[0][n]) for n in part.dtype.names)
        for name, value in items:
            if name in names:
                raise ValueError(f"settings field {name!r} appears twice")
            names.append(name)
            values.append(float(value))
    rec = np.zeros(1, dtype=[(n, "f8") for n in names])
    rec[0] = tuple(values)
    return rec
