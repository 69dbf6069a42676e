"""The compiled step of the boat simulator: sensors and filter (:func:`observe`), one boat's step
(:func:`step_boat`) and the entry points that dispatch over the boats.

Every function here is compiled by numba from the model functions (:mod:`atls_gym.backend`): the
actuators (:mod:`~atls_gym.propulsion`), gusts and current (:mod:`~atls_gym.wind`), the integrators of
the Fossen equations (:data:`~atls_gym.dynamics.INTEGRATORS`), the loading-zone rule and episode checks
(:mod:`~atls_gym.trailer`), the sensors (:mod:`~atls_gym.sensors`), the Kalman filter
(:mod:`~atls_gym.localization`) and the reward (:mod:`~atls_gym.reward`). Arrays are read and written by the names of
:mod:`atls_gym.layout`, which numba takes as constants.

This file is not imported as ``atls_gym.kernel`` in normal use: :mod:`atls_gym.kernel_cache` copies it
into a cache directory named by a hash of its source and of every model function's module, and loads
the copy with numba's on-disk cache switched on (``CACHE`` below), so only the first process on a
machine compiles it. Imports are therefore absolute.

Arguments: ``boats`` the boat records (:data:`~atls_gym.layout.BOAT_DTYPE`), ``cfg`` the one-element
settings record (boat, trailer, sensor, filter and step settings merged: few arguments, since numba's
dispatch costs ~0.15 us per argument), ``actions`` (N, 2) normalised, ``noise`` (N, NOISE_BLOCK, N_NOISE)
standard normals, ``obs`` (N, 13) and ``report`` (N, REPORT.size) written here. The model functions take
``cfg[0]`` wherever they want a parameter object (boat, trailer or sensors: the merged record has
every field).
"""

from __future__ import annotations

import math

import numba

from atls_gym.backend import numba_version
from atls_gym.dynamics import INTEGRATORS
from atls_gym.layout import NOISE, OBS, OBS_HIGH, OBS_LOW, REPORT
from atls_gym.localization import (cg_from_tag, filter_estimate, filter_estimate_std, filter_init, filter_predict,
                                   filter_update_camera, filter_update_gnss, filter_update_ins)
from atls_gym.propulsion import actuator_step
from atls_gym.reward import potential, step_reward
from atls_gym.sensors import (anemometer_measurement, camera_detects, camera_frame_due, camera_measurement,
                              camera_sees_tag, gnss_ins_measurement, true_wind)
from atls_gym.trailer import (COLLISION, DIVERGED, OUT_OF_BOUNDS, RUNNING, docking_errors,
                              guide_on_contact, in_loading_zone, trailer_status)
from atls_gym.wind import apparent_wind, gauss_markov_step, gusty_wind

CACHE: bool = globals().get("CACHE", False)
"""Cache the compiled kernels on disk beside this file: set by :mod:`atls_gym.kernel_cache` before the
module runs (only for its hashed copy; never for ``atls_gym/kernel.py`` itself, whose compiled code
would outlive an edit to a model function in another module)."""

R = REPORT.at
O = OBS.at   # noqa: E741 (the observation's columns)
X = NOISE.at
LOCALIZATION_KF, LOCALIZATION_RAW, LOCALIZATION_TRUTH = range(3)   # cfg.localization (LOCALIZATION_MODES)
RK4 = tuple(INTEGRATORS).index("rk4")                              # cfg.integrator (INTEGRATORS' order)

_rk4 = numba_version(INTEGRATORS["rk4"])
_euler = numba_version(INTEGRATORS["euler"])
_actuators = numba_version(actuator_step)
_gauss_markov = numba_version(gauss_markov_step)
_gusty_wind = numba_version(gusty_wind)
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
_step_reward = numba_version(step_reward)


@numba.njit(cache=CACHE)
def _wrap(angle):  # pragma: no cover - compiled
    return math.atan2(math.sin(angle), math.cos(angle))


@numba.njit(cache=CACHE)
def _into_observation_space(o):  # pragma: no cover - compiled
    """An observation row made finite and inside the env's space: NaN entries 0 (inside every field's
    bounds), the rest clipped to ``OBS_LOW..OBS_HIGH``."""
    for j in range(o.shape[0]):
        value = o[j]
        o[j] = 0.0 if value != value else min(max(value, OBS_LOW[j]), OBS_HIGH[j])


@numba.njit(cache=CACHE)
def wind_and_current(b):  # pragma: no cover - compiled
    """Boat ``b``'s true wind (speed m/s, from rad) and current velocity (x, y m/s, trailer frame) now.

    Gusts never take the wind above ``wind_max_speed`` (the scenario's site limit; never below the mean)."""
    cs = max(0.0, b.cur_mean_speed + b.cur_speed_dev)
    cset = b.cur_mean_set + b.cur_dir_dev
    ws, wf = _gusty_wind(b.wind_mean_speed, b.wind_mean_from, b.gust_speed, b.gust_dir, b.wind_max_speed)
    return ws, wf, cs * math.cos(cset), cs * math.sin(cset)


@numba.njit(cache=CACHE)
def observe(b, i, xi, cfg, obs, report, init):  # pragma: no cover - compiled
    """Sensors, Kalman filter, observation and report of boat ``b`` (row ``i``) in its current true state;
    ``xi`` its standard normals of the step, ``cfg`` the settings record (``cfg[0]`` of the kernels).
    Returns the bow's distance to the docking point [m].

    ``init``: the episode's first measurement, which starts the filter (the error processes and the
    camera phase stay as ``reset_boat`` drew them; no camera frame).
    """
    lon, lat, head, dist = _docking_errors(b.x, b.y, b.psi, cfg)
    bx, by = lon, lat   # the bow (camera), trailer frame
    c = math.cos(b.psi)
    s = math.sin(b.psi)
    ws, wf, cx, cy = wind_and_current(b)
    if not init:
        # Gauss-Markov steps of the sensor errors, coefficients precomputed (gauss_markov_step's exp and
        # sqrt are a sizeable part of this function's cost).
        b.gnss_bx = cfg.gm_gnss_position_a * b.gnss_bx + cfg.gm_gnss_position_b * xi[X.gnss_bias]
        b.gnss_by = cfg.gm_gnss_position_a * b.gnss_by + cfg.gm_gnss_position_b * xi[X.gnss_bias + 1]
        b.gnss_bpsi = cfg.gm_gnss_heading_a * b.gnss_bpsi + cfg.gm_gnss_heading_b * xi[X.gnss_bias + 2]
        b.cam_e_lon = cfg.gm_camera_a * b.cam_e_lon + cfg.gm_camera_b * xi[X.camera_error]
        b.cam_e_lat = cfg.gm_camera_a * b.cam_e_lat + cfg.gm_camera_b * xi[X.camera_error + 1]
        b.cam_e_head = cfg.gm_camera_a * b.cam_e_head + cfg.gm_camera_b * xi[X.camera_error + 2]
    # Velocity over ground (what GNSS/INS measures and the anemometer moves with): through water + current.
    gu = b.u + c * cx + s * cy
    gv = b.v - s * cx + c * cy
    g = X.gnss_ins
    mx, my, mpsi, mvx, mvy, mr = _gnss_ins(b.x, b.y, b.psi, c * gu - s * gv, s * gu + c * gv, b.r,
                                           b.survey_x, b.survey_y, b.survey_psi, b.gnss_bx, b.gnss_by,
                                           b.gnss_bpsi, xi[g], xi[g + 1], xi[g + 2], xi[g + 3], xi[g + 4],
                                           xi[g + 5], cfg)
    due = False
    if not init:
        due, b.cam_phase = _frame_due(b.cam_phase, cfg.dt, cfg)
    detected = False
    if due:  # (the geometry only when a frame is taken: the kernel's time is precious)
        detected = _detects(_sees_tag(bx, by, b.psi, cfg), due, xi[X.camera_miss], dist, cfg)
    clon = 0.0
    clat = 0.0
    chead = 0.0
    if detected:
        k = X.camera_corners
        clon, clat, chead = _camera(bx, by, b.psi, xi[k], xi[k + 1], xi[k + 2], b.cam_e_lon, b.cam_e_lat,
                                    b.cam_e_head, b.tag_yaw, cfg)
    # The filter runs in every mode (same cost, same draws); the mode only picks what is observed.
    if init:
        _kf_init(b, mx, my, mpsi, cfg)
    else:
        _kf_predict(b, cfg.dt, cfg)
        _kf_gnss(b, mx, my, mpsi, cfg)
    _kf_ins(b, mvx, mvy, mr, cfg)
    if detected:
        _kf_camera(b, clon, clat, chead, cfg)
    mode = int(cfg.localization)
    rep = report[i]
    e = R.estimate_std
    if mode == LOCALIZATION_TRUTH:    # certain
        for j in range(e, R.bow_lateral_std + 1):
            rep[j] = 0.0
    else:
        rep[e], rep[e + 1], rep[e + 2], rep[e + 3], rep[e + 4], rep[e + 5], rep[R.bow_lateral_std] = \
            _kf_std(b, cfg.bow_offset)
    if mode == LOCALIZATION_KF:
        ex, ey, epsi, eu, ev, er = _kf_estimate(b)
        wu, wv = eu, ev
    elif mode == LOCALIZATION_RAW:   # the camera's own pose when it has a detection, else the GNSS/INS pose
        if detected:
            epsi = _wrap(-chead)
            ex, ey = _cg_from_tag(clon, clat, epsi, cfg)
        else:
            ex, ey, epsi = mx, my, mpsi
        cm = math.cos(mpsi)
        sm = math.sin(mpsi)
        eu = cm * mvx + sm * mvy
        ev = -sm * mvx + cm * mvy
        er = mr
        wu, wv = eu, ev
    else:
        ex, ey, epsi, eu, ev, er = b.x, b.y, b.psi, gu, gv, b.r   # velocities over ground, as kf and raw
        wu, wv = gu, gv
    zone = _in_zone(b.x, b.y, b.psi, cfg, cfg)
    limit = min(cfg.zone_rpm_limit, cfg.rpm_max) if zone else cfg.rpm_max
    o = obs[i]
    o[O.x] = min(max(ex, -300.0), 300.0)
    o[O.y] = min(max(ey, -300.0), 300.0)
    o[O.cos_psi] = math.cos(epsi)
    o[O.sin_psi] = math.sin(epsi)
    o[O.u] = min(max(eu, -10.0), 10.0)
    o[O.v] = min(max(ev, -10.0), 10.0)
    o[O.r] = min(max(er, -3.0), 3.0)
    o[O.rpm] = min(max(b.rpm / cfg.rpm_max, -1.0), 1.0)
    o[O.azimuth] = min(max(b.alpha / cfg.azimuth_max, -1.0), 1.0)
    if b.anemometer > 0.5:
        # The anemometer sees the apparent wind, from the boat's velocity over ground.
        app_speed, app_angle = _apparent_wind(gu, gv, b.psi, ws, wf)
        meas_speed, meas_angle = _anemometer(app_speed, app_angle, xi[X.anemometer], xi[X.anemometer + 1], cfg)
        o[O.wind_speed] = min(meas_speed, 60.0)
        o[O.cos_wind] = math.cos(meas_angle)
        o[O.sin_wind] = math.sin(meas_angle)
        rep[R.measured_wind], rep[R.measured_wind + 1] = _true_wind(meas_speed, meas_angle, wu, wv, epsi)
    else:
        o[O.wind_speed] = 0.0
        o[O.cos_wind] = 0.0
        o[O.sin_wind] = 0.0
        rep[R.measured_wind] = 0.0
        rep[R.measured_wind + 1] = 0.0
    o[O.rpm_limit] = limit / cfg.rpm_max
    t = R.true_state
    rep[t], rep[t + 1], rep[t + 2], rep[t + 3], rep[t + 4], rep[t + 5] = b.x, b.y, b.psi, b.u, b.v, b.r
    t = R.estimated_state
    rep[t], rep[t + 1], rep[t + 2], rep[t + 3], rep[t + 4], rep[t + 5] = ex, ey, epsi, eu, ev, er
    rep[R.longitudinal_error] = lon
    rep[R.lateral_error] = lat
    rep[R.heading_error] = head
    rep[R.distance] = dist
    rep[R.wind_speed] = ws
    rep[R.wind_from] = _wrap(wf)
    rep[R.rpm] = b.rpm
    rep[R.azimuth] = b.alpha
    rep[R.rpm_limit] = limit
    rep[R.in_loading_zone] = 1.0 if zone else 0.0
    t = R.gnss_ins
    rep[t], rep[t + 1], rep[t + 2], rep[t + 3], rep[t + 4], rep[t + 5] = mx, my, mpsi, mvx, mvy, mr
    rep[R.camera_frame] = 1.0 if due else 0.0
    rep[R.camera_detected] = 1.0 if detected else 0.0
    rep[R.camera], rep[R.camera + 1], rep[R.camera + 2] = clon, clat, chead
    return dist


@numba.njit(cache=CACHE)
def step_boat(i, boats, cfg, actions, noise, obs, report):  # pragma: no cover - compiled
    """Advance boat ``i`` one control step: actuators, gusts and current, ``cfg.substeps`` integrator
    steps with the guide-ons, the episode checks, then :func:`observe` and the reward.

    The guard against a model that leaves the numbers (a boat or a wind it is not valid for): a step that
    ends with a NaN or inf in the boat's state (``trailer_status`` says :data:`~atls_gym.trailer.DIVERGED`)
    is not kept, so the boat's record and report stay at its last finite state, and ends the episode with
    a finite observation inside the env's space and a finite reward: the shaping's ``-Phi(s)`` of the last
    kept state (0 if that was not finite either), the time, effort and failure terms.
    """
    c = cfg[0]
    b = boats[i]
    rep = report[i]
    # The shaping's potential before the step, from the bow's errors the report still holds from the last one.
    phi = _potential(rep[R.lateral_error], rep[R.heading_error], rep[R.distance], c)
    xi = noise[i, b.cursor]
    b.cursor += 1
    a0 = min(max(actions[i, 0], -1.0), 1.0)
    a1 = min(max(actions[i, 1], -1.0), 1.0)
    # The site rule (paper V-C): |RPM| capped in the loading zone, judged from the true bow position.
    limit = min(c.zone_rpm_limit, c.rpm_max) if _in_zone(b.x, b.y, b.psi, c, c) else c.rpm_max
    rpm_cmd = min(max(a0 * c.rpm_max, -limit), limit)
    alpha_cmd = a1 * c.azimuth_max
    b.gust_speed = _gauss_markov(b.gust_speed, xi[X.gust_speed], c.dt, b.gust_speed_tc,
                                 b.gust_speed_sigma * b.wind_mean_speed)
    b.gust_dir = _gauss_markov(b.gust_dir, xi[X.gust_dir], c.dt, b.gust_dir_tc, b.gust_dir_sigma)
    b.cur_speed_dev = _gauss_markov(b.cur_speed_dev, xi[X.current_speed], c.dt, b.cur_tc, b.cur_speed_sigma)
    b.cur_dir_dev = _gauss_markov(b.cur_dir_dev, xi[X.current_dir], c.dt, b.cur_tc, b.cur_dir_sigma)
    ws, wf, cx, cy = wind_and_current(b)
    n_sub = int(c.substeps)
    h = c.dt / n_sub
    x, y, psi, u, v, r = b.x, b.y, b.psi, b.u, b.v, b.r
    rpm, alpha = b.rpm, b.alpha
    impact = 0.0
    # Padded guide-ons push the hull back (rigid ones: the status check); a hull more than its length
    # from the trailer cannot touch them within a step.
    near = (c.guide_on_max_impact > 0.0 and b.x > -c.length - c.loa - 1.0 and b.x < c.loa
            and abs(b.y) < 0.5 * c.beam + c.clearance + c.flare_width + c.rail_width + c.loa)
    rk4 = int(c.integrator) == RK4
    for _ in range(n_sub):
        rpm, alpha = _actuators(rpm, alpha, rpm_cmd, alpha_cmd, h, c)
        if rk4:
            x, y, psi, u, v, r = _rk4(x, y, psi, u, v, r, rpm, alpha, ws, wf, cx, cy, h, c, 0.0)
        else:
            x, y, psi, u, v, r = _euler(x, y, psi, u, v, r, rpm, alpha, ws, wf, cx, cy, h, c, 0.0)
        if near:
            x, y, u, v, r, hit = _guide_ons(x, y, psi, u, v, r, c, c)
            impact = max(impact, hit)
    status = int(_status(x, y, psi, u, c, c, v, r))
    diverged = status == DIVERGED
    if diverged:
        impact = 0.0   # (of a step that is not kept)
    else:
        b.x, b.y, b.psi, b.u, b.v, b.r = x, y, psi, u, v, r
        b.rpm, b.alpha = rpm, alpha
        if impact > c.guide_on_max_impact and status != OUT_OF_BOUNDS:
            status = COLLISION
    dist = observe(b, i, xi, c, obs, report, False)
    if diverged:   # (the state may have been non-finite before the step too: nothing from it is trusted)
        _into_observation_space(obs[i])
        if not math.isfinite(phi):   # (a report of a non-finite state: stepped again after diverging)
            phi = 0.0
        reward = -phi - c.w_time - c.w_effort * (a0 * a0 + a1 * a1)
        reward -= c.w_failure   # (the failure term; tests/test_kernel_cache.py edits this line)
    else:
        reward = _step_reward(phi, b.prev_dist, dist, rep[R.lateral_error], rep[R.heading_error], a0, a1, status, c)
    b.prev_dist = dist
    rep[R.reward] = reward
    rep[R.status] = status
    rep[R.guide_on_impact] = impact


@numba.njit(cache=CACHE)
def step_kernel(boats, cfg, actions, noise, obs, report):  # pragma: no cover - compiled
    """Every active boat one step, one after the other."""
    for i in range(boats.shape[0]):
        if boats[i].active:
            step_boat(i, boats, cfg, actions, noise, obs, report)


@numba.njit(parallel=True, cache=CACHE)
def step_kernel_parallel(boats, cfg, actions, noise, obs, report):  # pragma: no cover - compiled
    """Every active boat one step, the boats spread over the CPU cores (numba threads)."""
    for i in numba.prange(boats.shape[0]):
        if boats[i].active:
            step_boat(i, boats, cfg, actions, noise, obs, report)


@numba.njit(cache=CACHE)
def step_one_kernel(sim, a0, a1):  # pragma: no cover - compiled
    """Boat 0 of a one-boat simulator under the action (a0, a1): the single env's step.

    ``sim`` is the one-element record array that holds all of a one-boat simulator's arrays as fields
    (``BoatSimulator``): one argument instead of six is ~1 us less per call, and a record type, unlike a
    jitclass, is the same in every process, so the compiled code is found in the cache."""
    s = sim[0]
    actions = s.actions
    actions[0, 0] = a0
    actions[0, 1] = a1
    boats = s.boats
    if boats[0].active:
        step_boat(0, boats, s.cfg, actions, s.noise, s.obs, s.report)


@numba.njit(cache=CACHE)
def observe_kernel(boats, i, cfg, xi, obs, report):  # pragma: no cover - compiled
    """The first observation of boat ``i``'s episode (it starts the filter), reward 0, running."""
    boats[i].prev_dist = observe(boats[i], i, xi, cfg[0], obs, report, True)
    report[i, R.reward] = 0.0
    report[i, R.status] = RUNNING
