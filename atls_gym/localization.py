"""The localization Kalman filter (paper III-B, III-C): trailer survey, GNSS/INS and the bow camera fused at 10 Hz.

The paper uses a Kalman filter to bring the 6.9 FPS camera up to the 10 Hz system rate and to smooth
the relative heading. This one fuses the GNSS/INS (pose, velocity over ground, yaw rate; expressed in
the surveyed trailer frame, so the survey's error comes with it) and the camera's AprilTag detections
(:mod:`atls_gym.sensors`). It runs identically in two places: compiled inside the env's step kernel,
and on numpy in :class:`LocalizationFilter`, which takes time-stamped measurements for the boat's live
mode. Both call the model functions below (:mod:`atls_gym.backend`): the env and the boat run the same
equations.

Design: one extended Kalman filter of :data:`N_STATES` states (:data:`STATE_NAMES`), kept in the
*surveyed* trailer frame, the frame the GNSS/INS reports in (the true trailer frame turned by the
survey's heading error; origin at the docking point, x up the ramp, y to the left, angles
counter-clockwise):

* the boat: CG position ``x, y`` [m] from the docking point, heading ``psi`` [rad], velocity over
  ground ``vx, vy`` [m/s], yaw rate ``r`` [rad/s], all in the surveyed frame; constant velocity and yaw
  rate with white accelerations;
* the trailer's heading in the surveyed frame ``trailer_psi`` [rad] (minus the survey's heading error),
  a constant with the survey's prior;
* the GNSS/INS errors: the GNSS position bias ``gnss_bx, gnss_by`` [m] (the survey's 2 cm position error
  counted in it) and the INS heading bias ``ins_bpsi`` [rad], first-order Gauss-Markov as
  :class:`~atls_gym.sensors.GnssInsParams` models them;
* the tag's mounting error ``tag_yaw`` [rad], a constant: the camera measures the tag's heading;
* the camera's correlated errors ``camera_e_lon, camera_e_lat, camera_e_head`` (unit Gauss-Markov
  processes, as :mod:`atls_gym.sensors.camera` draws them): the filter knows successive frames err alike
  and does not average that part away.

The GNSS/INS measures pose and velocity plus its biases, linearly; the camera the tag's range and
bearing from the bow and its relative heading, ``trailer_psi + tag_yaw - psi``. In this frame the one
thing the sensors cannot tell, the trailer's heading beyond what the survey says of it, is a single
state that enters linearly: only the tag's relative heading observes it, which is how the real problem
is. (Range and bearing place the boat relative to the tag, a point; they say nothing of the direction
the trailer points in. A filter kept in the true trailer frame would carry that direction in every
linearised Jacobian and grow falsely confident.) The estimate is turned into the true trailer frame on
the way out (:func:`filter_estimate`), with its covariance (:func:`filter_estimate_std`). As the boat
closes in and the tag grows in the image, its relative heading sharpens and the estimate converges to
the camera's accuracy. Every measurement is a scalar with a sparse Jacobian row (at most four states),
fused one after the other, re-linearised in between: an update is a few hundred multiplications and no
matrix inverse. The covariance is the whole 14 x 14 matrix, so the filter's uncertainty is consistent
(its NEES is tested against chi-square bounds) and is given to agents (``info["estimate_std"]``).

Measurement noise and the error models come from the sensor parameters (the datasheet and survey values
a real filter is tuned with); the process noise and the initial velocity priors are :class:`FilterParams`.
Model functions read both from one flat record (``S.camera_fps``, ``S.filter_accel_psd``, ``S.bow_offset``
...), the kernel's config.

Time stamps (:class:`LocalizationFilter`): measurements are fused in time order. One older than the
newest is *late*: it is inserted in order into a short buffer (``buffer_seconds``, 1 s by default) and
the filter re-runs from the state just before it. One older than the buffer is dropped and counted
(:attr:`LocalizationFilter.dropped`). Measurements with equal time stamps are fused in the kernel's
order (GNSS/INS pose, INS velocity, camera) and, of one kind, in arrival order. So within the buffer
the result does not depend on the order in which measurements arrive. Predictions compose exactly
(``predict(t1)`` then ``predict(t2)`` equals ``predict(t2)``), so replaying never changes the equations.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .backend import atan2, cos, exp, fabs, fmax, model_function, sin, sqrt
from .params import PREMIER_INTRIGUE, BoatParams
from .sensors import SensorParams, camera_correlated_sigmas, camera_frame_sigmas, tag_in_camera_frame
from .layout import FILTER_DTYPE, FILTER_STATE_NAMES, flat_record
from .sensors._base import ParamBlock

__all__ = ["FilterParams", "LOCALIZATION_MODES", "STATE_NAMES", "N_STATES", "FILTER_DTYPE", "cg_from_tag", "ekf_update", "filter_init", "filter_predict", "filter_update_gnss",
           "filter_update_ins", "filter_update_camera", "filter_estimate", "filter_estimate_std",
           "ego_frame_errors", "filter_config", "LocalizationFilter"]

LOCALIZATION_MODES = ("kf", "raw", "truth")
"""What the env's observation is built from: the filter (default), the latest raw measurement, or the truth."""

STATE_NAMES = FILTER_STATE_NAMES
"""The filter's states, in order, in the surveyed trailer frame (see the module docstring)."""
N_STATES = len(STATE_NAMES)
_X, _Y, _PSI, _VX, _VY, _R, _TPSI, _BX, _BY, _BPSI, _TAG, _ELON, _ELAT, _EHEAD = range(N_STATES)


@dataclass(frozen=True)
class FilterParams(ParamBlock):
    """Tuning of the Kalman filter: process noise and the velocity priors (SI units)."""

    PREFIX = "filter"
    POSITIVE = ("accel_psd", "yaw_accel_psd", "velocity_init_sigma", "yaw_rate_init_sigma")

    accel_psd: float = 0.5
    """White-acceleration spectral density of the position model [m^2/s^3]. A boat's accelerations are
    smooth, not white: a smaller density makes the filter believe its velocity less than it may (the
    normalised velocity errors are 0.89 at 0.05); from about 0.2 on the INS velocity of every step sets
    it, and the filter's errors match its covariance (``tests/test_localization.py``)."""
    yaw_accel_psd: float = 0.02
    """White yaw-acceleration spectral density [rad^2/s^3] (the same reasoning, with the gyro)."""
    velocity_init_sigma: float = 2.0
    """Std of the velocity before the first INS velocity [m/s]."""
    yaw_rate_init_sigma: float = 0.2
    """Std of the yaw rate before the first gyro reading [rad/s]."""


@model_function
def _wrap(angle: Any) -> Any:
    return atan2(sin(angle), cos(angle))


@model_function
def cg_from_tag(lon: Any, lat: Any, psi: Any, p: Any) -> tuple[Any, Any]:
    """The CG position [m] (trailer frame) of a boat with heading ``psi`` [rad] whose bow camera sees the
    tag at ``(lon, lat)`` [m] (camera frame): the inverse of :func:`~atls_gym.sensors.tag_in_camera_frame`."""
    c = cos(psi)
    s = sin(psi)
    return -(c * lon - s * lat) - p.bow_offset * c, -(s * lon + c * lat) - p.bow_offset * s


# ------------------------------------------------------------------------------------------ the filter
# The filter functions work in place on a record ``k`` with the fields of FILTER_DTYPE: a row of the
# kernel's boat array, or the numpy record of a LocalizationFilter.

@model_function
def ekf_update(k: Any, i0: Any, h0: Any, i1: Any, h1: Any, i2: Any, h2: Any, i3: Any, h3: Any,
               innovation: Any, variance: Any) -> None:
    """Fuse one scalar measurement into the filter ``k``: ``z = h . state + noise`` to first order.

    ``h`` has at most four non-zero entries ``h0..h3`` at the states ``i0..i3`` (repeat an index with a
    zero entry for fewer); ``innovation`` is z minus its prediction (the caller wraps angles) and
    ``variance`` the measurement's noise variance. K = P h / (h' P h + R); x += K innovation;
    P -= K (P h)', computed on the upper triangle and mirrored, so P stays exactly symmetric.
    """
    x = k.kf_x
    p = k.kf_P
    m = k.kf_m
    for j in range(N_STATES):
        m[j] = p[j, i0] * h0 + p[j, i1] * h1 + p[j, i2] * h2 + p[j, i3] * h3
    # The floor only matters for noise-free sensors (variance 0 on a state the filter already knows
    # exactly): then P h is 0 too and the update is none, rather than 0/0.
    inv = 1.0 / fmax(h0 * m[i0] + h1 * m[i1] + h2 * m[i2] + h3 * m[i3] + variance, 1e-30)
    g = innovation * inv
    for a in range(N_STATES):
        x[a] = x[a] + m[a] * g
        ma = m[a] * inv
        for b in range(a, N_STATES):
            v = p[a, b] - ma * m[b]
            p[a, b] = v
            p[b, a] = v


@model_function
def _quadratic(p: Any, i0: Any, j0: Any, i1: Any, j1: Any, i2: Any, j2: Any, i3: Any, j3: Any) -> Any:
    """J P J' for a row J with entries ``j0..j3`` at the states ``i0..i3`` (distinct, or zero entries)."""
    return (j0 * (p[i0, i0] * j0 + p[i0, i1] * j1 + p[i0, i2] * j2 + p[i0, i3] * j3)
            + j1 * (p[i1, i0] * j0 + p[i1, i1] * j1 + p[i1, i2] * j2 + p[i1, i3] * j3)
            + j2 * (p[i2, i0] * j0 + p[i2, i1] * j1 + p[i2, i2] * j2 + p[i2, i3] * j3)
            + j3 * (p[i3, i0] * j0 + p[i3, i1] * j1 + p[i3, i2] * j2 + p[i3, i3] * j3))


@model_function
def filter_init(k: Any, x: Any, y: Any, psi: Any, s: Any) -> None:
    """Start the filter from a first GNSS/INS pose ``(x, y, psi)`` (surveyed trailer frame).

    The pose starts at the fix and every error state at 0, with the covariance of what that leaves: the
    fix errs by the GNSS/INS biases and noise (so its error is anti-correlated with the biases' own).
    Velocity and yaw rate start at 0 with :class:`FilterParams` priors, until the first INS update.
    """
    st = k.kf_x
    p = k.kf_P
    for i in range(N_STATES):
        st[i] = 0.0
        for j in range(N_STATES):
            p[i, j] = 0.0
    st[_X] = x
    st[_Y] = y
    st[_PSI] = psi
    vb = (s.gnss_position_bias_sigma * s.gnss_position_bias_sigma
          + s.survey_position_sigma * s.survey_position_sigma)
    vh = s.gnss_heading_bias_sigma * s.gnss_heading_bias_sigma
    p[_X, _X] = vb + s.gnss_position_noise_sigma * s.gnss_position_noise_sigma
    p[_Y, _Y] = p[_X, _X]
    p[_X, _BX] = -vb
    p[_BX, _X] = -vb
    p[_Y, _BY] = -vb
    p[_BY, _Y] = -vb
    p[_BX, _BX] = vb
    p[_BY, _BY] = vb
    p[_PSI, _PSI] = vh + s.gnss_heading_noise_sigma * s.gnss_heading_noise_sigma
    p[_PSI, _BPSI] = -vh
    p[_BPSI, _PSI] = -vh
    p[_BPSI, _BPSI] = vh
    p[_TPSI, _TPSI] = s.survey_heading_sigma * s.survey_heading_sigma
    p[_TAG, _TAG] = s.camera_tag_yaw_sigma * s.camera_tag_yaw_sigma
    p[_VX, _VX] = s.filter_velocity_init_sigma * s.filter_velocity_init_sigma
    p[_VY, _VY] = p[_VX, _VX]
    p[_R, _R] = s.filter_yaw_rate_init_sigma * s.filter_yaw_rate_init_sigma
    p[_ELON, _ELON] = 1.0
    p[_ELAT, _ELAT] = 1.0
    p[_EHEAD, _EHEAD] = 1.0


@model_function
def filter_predict(k: Any, dt: Any, s: Any) -> None:
    """Advance the filter by ``dt`` [s] (> 0): P' = F P F' + Q with the exact Q of the constant-rate
    models and of the Gauss-Markov biases."""
    st = k.kf_x
    p = k.kf_P
    dh = exp(-dt / s.gnss_heading_bias_time_constant)
    dp = exp(-dt / s.gnss_position_bias_time_constant)
    de = exp(-dt / fmax(s.camera_error_time_constant, 1e-9))
    st[_X] = st[_X] + dt * st[_VX]
    st[_Y] = st[_Y] + dt * st[_VY]
    st[_PSI] = _wrap(st[_PSI] + dt * st[_R])
    st[_BPSI] = dh * st[_BPSI]
    st[_BX] = dp * st[_BX]
    st[_BY] = dp * st[_BY]
    st[_ELON] = de * st[_ELON]
    st[_ELAT] = de * st[_ELAT]
    st[_EHEAD] = de * st[_EHEAD]
    for j in range(N_STATES):   # F P: rows
        p[_X, j] = p[_X, j] + dt * p[_VX, j]
        p[_Y, j] = p[_Y, j] + dt * p[_VY, j]
        p[_PSI, j] = p[_PSI, j] + dt * p[_R, j]
        p[_BPSI, j] = dh * p[_BPSI, j]
        p[_BX, j] = dp * p[_BX, j]
        p[_BY, j] = dp * p[_BY, j]
        p[_ELON, j] = de * p[_ELON, j]
        p[_ELAT, j] = de * p[_ELAT, j]
        p[_EHEAD, j] = de * p[_EHEAD, j]
    for j in range(N_STATES):   # (F P) F': columns
        p[j, _X] = p[j, _X] + dt * p[j, _VX]
        p[j, _Y] = p[j, _Y] + dt * p[j, _VY]
        p[j, _PSI] = p[j, _PSI] + dt * p[j, _R]
        p[j, _BPSI] = dh * p[j, _BPSI]
        p[j, _BX] = dp * p[j, _BX]
        p[j, _BY] = dp * p[j, _BY]
        p[j, _ELON] = de * p[j, _ELON]
        p[j, _ELAT] = de * p[j, _ELAT]
        p[j, _EHEAD] = de * p[j, _EHEAD]
    q = s.filter_accel_psd
    qy = s.filter_yaw_accel_psd
    dt2 = dt * dt
    p[_X, _X] = p[_X, _X] + q * dt2 * dt / 3.0
    p[_X, _VX] = p[_X, _VX] + 0.5 * q * dt2
    p[_VX, _X] = p[_X, _VX]
    p[_VX, _VX] = p[_VX, _VX] + q * dt
    p[_Y, _Y] = p[_Y, _Y] + q * dt2 * dt / 3.0
    p[_Y, _VY] = p[_Y, _VY] + 0.5 * q * dt2
    p[_VY, _Y] = p[_Y, _VY]
    p[_VY, _VY] = p[_VY, _VY] + q * dt
    p[_PSI, _PSI] = p[_PSI, _PSI] + qy * dt2 * dt / 3.0
    p[_PSI, _R] = p[_PSI, _R] + 0.5 * qy * dt2
    p[_R, _PSI] = p[_PSI, _R]
    p[_R, _R] = p[_R, _R] + qy * dt
    vh = s.gnss_heading_bias_sigma * s.gnss_heading_bias_sigma
    vb = s.gnss_position_bias_sigma * s.gnss_position_bias_sigma
    p[_BPSI, _BPSI] = p[_BPSI, _BPSI] + vh * (1.0 - dh * dh)
    p[_BX, _BX] = p[_BX, _BX] + vb * (1.0 - dp * dp)
    p[_BY, _BY] = p[_BY, _BY] + vb * (1.0 - dp * dp)
    p[_ELON, _ELON] = p[_ELON, _ELON] + 1.0 - de * de
    p[_ELAT, _ELAT] = p[_ELAT, _ELAT] + 1.0 - de * de
    p[_EHEAD, _EHEAD] = p[_EHEAD, _EHEAD] + 1.0 - de * de


@model_function
def filter_update_gnss(k: Any, x: Any, y: Any, psi: Any, s: Any) -> None:
    """Fuse a GNSS/INS pose ``(x, y, psi)`` [m, m, rad] (surveyed trailer frame): pose plus biases."""
    st = k.kf_x
    vn = s.gnss_position_noise_sigma * s.gnss_position_noise_sigma
    ekf_update(k, _PSI, 1.0, _BPSI, 1.0, _PSI, 0.0, _PSI, 0.0, _wrap(psi - st[_PSI] - st[_BPSI]),
               s.gnss_heading_noise_sigma * s.gnss_heading_noise_sigma)
    ekf_update(k, _X, 1.0, _BX, 1.0, _X, 0.0, _X, 0.0, x - st[_X] - st[_BX], vn)
    ekf_update(k, _Y, 1.0, _BY, 1.0, _Y, 0.0, _Y, 0.0, y - st[_Y] - st[_BY], vn)


@model_function
def filter_update_ins(k: Any, vx: Any, vy: Any, r: Any, s: Any) -> None:
    """Fuse the INS velocity over ground ``(vx, vy)`` [m/s] (surveyed trailer frame) and yaw rate ``r``."""
    st = k.kf_x
    vv = s.gnss_velocity_sigma * s.gnss_velocity_sigma
    ekf_update(k, _VX, 1.0, _VX, 0.0, _VX, 0.0, _VX, 0.0, vx - st[_VX], vv)
    ekf_update(k, _VY, 1.0, _VY, 0.0, _VY, 0.0, _VY, 0.0, vy - st[_VY], vv)
    ekf_update(k, _R, 1.0, _R, 0.0, _R, 0.0, _R, 0.0, r - st[_R], s.gnss_yaw_rate_sigma * s.gnss_yaw_rate_sigma)


@model_function
def _camera_range_update(k: Any, rng: Any, variance: Any, s: Any) -> None:
    # The measured range is r + o(r) e: its correlated part grows with the true range, so the prediction
    # takes it at the predicted range and its slope in r carries the factor (1 + do/dr e).
    st = k.kf_x
    c = cos(st[_PSI])
    sn = sin(st[_PSI])
    bx = st[_X] + s.bow_offset * c   # the bow (camera), from the tag at the docking point
    by = st[_Y] + s.bow_offset * sn
    r_hat = fmax(sqrt(bx * bx + by * by), 1e-6)
    o_hat = s.camera_long_sigma_at_tag + s.camera_long_sigma_per_m * r_hat
    g = (1.0 + s.camera_long_sigma_per_m * st[_ELON]) / r_hat
    ekf_update(k, _X, bx * g, _Y, by * g, _PSI, (-bx * sn + by * c) * s.bow_offset * g, _ELON, o_hat,
               rng - (r_hat + o_hat * st[_ELON]), variance)


@model_function
def _camera_bearing_update(k: Any, bearing: Any, ob: Any, variance: Any, s: Any) -> None:
    # the line of sight from the bow to the tag minus the heading, plus the correlated error ob e
    st = k.kf_x
    c = cos(st[_PSI])
    sn = sin(st[_PSI])
    bx = st[_X] + s.bow_offset * c
    by = st[_Y] + s.bow_offset * sn
    r2 = fmax(bx * bx + by * by, 1e-12)
    ekf_update(k, _X, -by / r2, _Y, bx / r2, _PSI, (bx * c + by * sn) * s.bow_offset / r2 - 1.0, _ELAT, ob,
               _wrap(bearing - (atan2(-by, -bx) - st[_PSI] + ob * st[_ELAT])), variance)


@model_function
def filter_update_camera(k: Any, lon: Any, lat: Any, rel_heading: Any, s: Any) -> None:
    """Fuse an AprilTag detection: the tag at ``(lon, lat)`` [m] in the camera frame (x along the
    heading, y to port) and the trailer's ``rel_heading`` [rad] in it.

    Fused as the camera's geometry measures it (:mod:`atls_gym.sensors.camera`): the range to the tag,
    its bearing from the heading (neither depends on the frame's orientation), then the relative heading, the trailer's heading and the tag's mounting error minus
    the boat's; each with its correlated error state and its corner noise (white).
    """
    st = k.kf_x
    p = k.kf_P
    rng = sqrt(lon * lon + lat * lat)
    # The noise level from the range measured (precise) and the view angle estimated (a far tag's
    # measured relative heading is too noisy to say how obliquely it is seen): the bow's bearing from the
    # trailer's axis, the line of sight's direction in the surveyed frame minus the trailer's heading.
    c = cos(st[_PSI])
    sn = sin(st[_PSI])
    bx = st[_X] + s.bow_offset * c
    by = st[_Y] + s.bow_offset * sn
    r2 = fmax(bx * bx + by * by, 1e-12)
    view = atan2(-by, -bx) - st[_TPSI]
    sd_view = sqrt(fmax(_quadratic(p, _X, -by / r2, _Y, bx / r2, _PSI, (bx * c + by * sn) * s.bow_offset / r2,
                                   _TPSI, -1.0), 0.0))
    # An oblique view tells the tag's yaw much better than a head-on one, and the change is steep (a
    # fraction of a degree at 40 m): the filter takes the view angle its uncertainty allows closest to
    # head-on, so it never counts on information an actual head-on view would not give.
    view_c = fmax(fabs(atan2(sin(view), cos(view))) - 2.0 * sd_view, 0.0)
    p_lon, p_lat, p_head = camera_frame_sigmas(rng, view_c, s)
    o_lat, o_head = camera_correlated_sigmas(rng, s)[1:]
    # The correlated errors that grow with the range, (a + b r) e, are products of two uncertain states:
    # their first-order prediction misses b dr de, which near the tag, where the corners are good to
    # millimetres, is the larger error. The second-order EKF counts it as noise: b^2 (var_r var_e + cov^2).
    jx = -bx / sqrt(r2)   # d(range)/d(x, y, psi) (the range is |bow|, the tag at the origin)
    jy = -by / sqrt(r2)
    jp = (bx * sn - by * c) * s.bow_offset / sqrt(r2)
    var_r = _quadratic(p, _X, jx, _Y, jy, _PSI, jp, _R, 0.0)
    cov_lon = jx * p[_X, _ELON] + jy * p[_Y, _ELON] + jp * p[_PSI, _ELON]
    cov_head = jx * p[_X, _EHEAD] + jy * p[_Y, _EHEAD] + jp * p[_PSI, _EHEAD]
    b_lon = s.camera_long_sigma_per_m
    b_head = s.camera_heading_sigma_per_m
    _camera_range_update(k, rng, p_lon * p_lon + b_lon * b_lon * (var_r * p[_ELON, _ELON] + cov_lon * cov_lon)
                         + 1e-12, s)
    pb = p_lat / rng
    _camera_bearing_update(k, atan2(lat, lon), o_lat / rng, pb * pb + 1e-12, s)
    ekf_update(k, _TPSI, 1.0, _TAG, 1.0, _PSI, -1.0, _EHEAD, o_head,
               _wrap(rel_heading - (st[_TPSI] + st[_TAG] - st[_PSI] + o_head * st[_EHEAD])),
               p_head * p_head + b_head * b_head * (var_r * p[_EHEAD, _EHEAD] + cov_head * cov_head) + 1e-12)


@model_function
def filter_estimate(k: Any) -> tuple[Any, Any, Any, Any, Any, Any]:
    """The estimated state ``(x, y, psi, u, v, r)``: CG pose in the true trailer frame (the surveyed frame
    turned by the estimated trailer heading; psi wrapped) and body velocities over ground."""
    st = k.kf_x
    ct = cos(st[_TPSI])
    stp = sin(st[_TPSI])
    c = cos(st[_PSI])
    s = sin(st[_PSI])
    return (ct * st[_X] + stp * st[_Y], -stp * st[_X] + ct * st[_Y], _wrap(st[_PSI] - st[_TPSI]),
            c * st[_VX] + s * st[_VY], -s * st[_VX] + c * st[_VY], st[_R])


@model_function
def filter_estimate_std(k: Any, bow_offset: Any) -> tuple[Any, Any, Any, Any, Any, Any, Any]:
    """Standard deviations of the estimate ``(x, y, psi, u, v, r)`` of :func:`filter_estimate`, and of the
    bow's position across the trailer axis, ``y + bow_offset sin(psi)`` [m], the number that decides
    whether the bow clears the guide-ons (each linearised at the estimate)."""
    st = k.kf_x
    p = k.kf_P
    ct = cos(st[_TPSI])
    stp = sin(st[_TPSI])
    x = ct * st[_X] + stp * st[_Y]
    y = -stp * st[_X] + ct * st[_Y]
    c = cos(st[_PSI])
    s = sin(st[_PSI])
    u = c * st[_VX] + s * st[_VY]
    v = -s * st[_VX] + c * st[_VY]
    lc = bow_offset * cos(st[_PSI] - st[_TPSI])
    # x = ct xs + st ys, y = -st xs + ct ys (dx/dt = y, dy/dt = -x); psi = psi_s - t;
    # u = c vx + s vy (du/dpsi = v); v = -s vx + c vy (dv/dpsi = -u); bow: y + L sin(psi_s - t)
    var_x = _quadratic(p, _X, ct, _Y, stp, _TPSI, y, _R, 0.0)
    var_y = _quadratic(p, _X, -stp, _Y, ct, _TPSI, -x, _R, 0.0)
    var_psi = _quadratic(p, _PSI, 1.0, _TPSI, -1.0, _R, 0.0, _X, 0.0)
    var_u = _quadratic(p, _VX, c, _VY, s, _PSI, v, _R, 0.0)
    var_v = _quadratic(p, _VX, -s, _VY, c, _PSI, -u, _R, 0.0)
    var_bow = _quadratic(p, _X, -stp, _Y, ct, _TPSI, -x - lc, _PSI, lc)
    return (sqrt(fmax(var_x, 0.0)), sqrt(fmax(var_y, 0.0)), sqrt(fmax(var_psi, 0.0)), sqrt(fmax(var_u, 0.0)),
            sqrt(fmax(var_v, 0.0)), sqrt(fmax(p[_R, _R], 0.0)), sqrt(fmax(var_bow, 0.0)))


@model_function
def ego_frame_errors(x_est: Any, y_est: Any, psi_est: Any, x: Any, y: Any, psi: Any,
                     p: Any) -> tuple[Any, Any, Any, Any]:
    """Errors of an estimated pose as the paper's Fig. 7 measures them: of the docking point seen from
    the bow in the ego frame. Returns (longitudinal [m], lateral [m], relative heading [rad], distance [m]):
    estimated minus true target distance along and across the heading, the same for the trailer's
    relative heading, and the true distance from the bow to the docking point.

    A turn of the whole estimate about the docking point leaves the target where the boat sees it, so
    the survey's heading error shows here only in the heading; a displaced or turned boat shows fully.
    """
    c = cos(psi_est)
    s = sin(psi_est)
    e_lon, e_lat, e_head = tag_in_camera_frame(x_est + p.bow_offset * c, y_est + p.bow_offset * s, psi_est)
    c = cos(psi)
    s = sin(psi)
    t_lon, t_lat, t_head = tag_in_camera_frame(x + p.bow_offset * c, y + p.bow_offset * s, psi)
    return e_lon - t_lon, e_lat - t_lat, _wrap(e_head - t_head), sqrt(t_lon * t_lon + t_lat * t_lat)


# ------------------------------------------------------------------------------------------ the boat
def filter_config(sensors: SensorParams, tuning: FilterParams, params: BoatParams) -> np.ndarray:
    """The flat record the filter functions read: sensor parameters, filter tuning and the bow offset."""
    return flat_record(sensors.flat_items(), tuning.flat_items(), [("bow_offset", params.bow_offset)])


class LocalizationFilter:
    """The env's Kalman filter on time-stamped measurements (the boat's live mode).

    :param sensors: the sensor suite (noise levels the filter is tuned with).
    :param params: the boat (the camera's offset from the CG: ``bow_offset``).
    :param tuning: process noise and offset models.
    :param buffer_seconds: how far back a late measurement is still fused in order [s].

    Times ``t`` are seconds on one monotonic clock. Frames (trailer frame, :mod:`atls_gym.sensors`):
    GNSS/INS in the surveyed trailer frame, the camera in its own frame. Fed the env's measurements at
    the env's times, in the kernel's order (GNSS/INS pose, velocity, camera), it reproduces the env's
    estimate. The first GNSS/INS pose starts the filter; what comes before is kept and used only once
    a pose earlier than it arrives. See the module docstring for late and out-of-order measurements.
    """

    def __init__(self, sensors: SensorParams | None = None, params: BoatParams | None = None,
                 tuning: FilterParams | None = None, *, buffer_seconds: float = 1.0) -> None:
        if not (isinstance(buffer_seconds, (int, float)) and math.isfinite(buffer_seconds) and buffer_seconds >= 0):
            raise ValueError(f"buffer_seconds must be a finite number >= 0, got {buffer_seconds!r}")
        self.sensors = sensors or SensorParams()
        self.params = params or PREMIER_INTRIGUE
        self.tuning = tuning or FilterParams()
        self.buffer_seconds = float(buffer_seconds)
        self._cfg = filter_config(self.sensors, self.tuning, self.params).view(np.recarray)[0]
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new approach)."""
        self._k = np.zeros(1, FILTER_DTYPE).view(np.recarray)
        self._time: float | None = None     # time of the state in self._k; None before the first pose
        self._base = (self._k.copy(), None)  # the state before the oldest buffered measurement
        self._horizon = -math.inf           # newest time stamp - buffer_seconds: older measurements are dropped
        self._events: list[tuple[float, int, str, tuple[float, ...]]] = []
        self._after: list[tuple[np.recarray, float | None]] = []  # the state after each event
        self._seq = 0
        self.dropped = 0
        """Measurements dropped for being older than the buffer."""

    # -------------------------------------------------------------------- measurements
    def predict(self, t: float) -> None:
        """Advance the estimate to time ``t`` [s] without a measurement."""
        self._add(t, "predict", ())

    def update_gnss(self, t: float, x: float, y: float, psi: float) -> bool:
        """Fuse a GNSS/INS pose: CG ``x, y`` [m] and heading ``psi`` [rad], surveyed trailer frame."""
        return self._add(t, "gnss", (x, y, psi))

    def update_ins(self, t: float, vx: float, vy: float, r: float) -> bool:
        """Fuse the INS velocity over ground ``vx, vy`` [m/s] (surveyed trailer frame) and yaw rate ``r``
        [rad/s, CCW]."""
        return self._add(t, "ins", (vx, vy, r))

    def update_camera(self, t: float, lon: float, lat: float, rel_heading: float) -> bool:
        """Fuse an AprilTag detection exposed at ``t``: the tag at ``lon`` ahead and ``lat`` to port [m] of
        the bow camera, and the trailer's heading relative to the boat ``rel_heading`` [rad, CCW]."""
        return self._add(t, "camera", (lon, lat, rel_heading))

    # -------------------------------------------------------------------- queries
    @property
    def initialized(self) -> bool:
        """Whether a GNSS/INS pose has started the filter."""
        return self._time is not None

    @property
    def time(self) -> float | None:
        """Time [s] of the newest fused measurement (or prediction); None before the first pose."""
        return self._time

    def estimate(self, t: float | None = None) -> np.ndarray:
        """The state ``[x, y, psi, u, v, r]`` (as :func:`filter_estimate`) at ``t`` [s], extrapolated from
        the newest measurement without changing the filter (default: at :attr:`time`)."""
        return self._at(t)[0]

    def std(self, t: float | None = None) -> np.ndarray:
        """Standard deviations of the estimate ``[x, y, psi, u, v, r]`` at ``t`` [s], and of the bow's
        position across the trailer axis (:func:`filter_estimate_std`; 7 numbers)."""
        return self._at(t)[1]

    def covariance(self, t: float | None = None) -> np.ndarray:
        """The filter's whole covariance (:data:`N_STATES` x :data:`N_STATES`, states :data:`STATE_NAMES`)
        at ``t`` [s]."""
        return self._at(t)[2]

    # -------------------------------------------------------------------- internals
    def _at(self, t: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._time is None:
            raise RuntimeError("LocalizationFilter has no estimate before its first GNSS/INS pose")
        k = self._k.copy()
        if t is not None:
            t = _finite_time(t)
            if t < self._time:
                raise ValueError(f"estimate time {t!r} is before the newest measurement at {self._time!r}")
            if t > self._time:
                filter_predict(k[0], t - self._time, self._cfg)
        r = k[0]
        state = np.array([float(v) for v in filter_estimate(r)])
        std = np.array([float(v) for v in filter_estimate_std(r, self.params.bow_offset)])
        return state, std, r.kf_P.copy()

    def _add(self, t: float, kind: str, values: tuple[float, ...]) -> bool:
        t = _finite_time(t)
        for v in values:
            if not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v)):
                raise ValueError(f"{kind} measurement values must be finite numbers, got {values!r}")
        if t < self._horizon:
            self.dropped += 1
            return False
        event = (t, self._seq, kind, tuple(float(v) for v in values))
        self._seq += 1
        rank = _KIND_ORDER[kind]
        j = bisect.bisect_right([(e[0], _KIND_ORDER[e[2]]) for e in self._events], (t, rank))
        self._events.insert(j, event)
        self._after.insert(j, self._base)  # placeholder, replaced below
        k, time = (self._base if j == 0 else self._after[j - 1])
        self._k, self._time = k.copy(), time
        for i in range(j, len(self._events)):
            self._apply(self._events[i])
            self._after[i] = (self._k.copy(), self._time)
        self._trim()
        return True

    def _apply(self, event: tuple[float, int, str, tuple[float, ...]]) -> None:
        t, _, kind, v = event
        k, s = self._k[0], self._cfg
        if self._time is None:
            if kind == "gnss":
                filter_init(k, v[0], v[1], v[2], s)
                self._time = t
            return  # nothing to fuse into before the first pose
        if t > self._time:
            filter_predict(k, t - self._time, s)
            self._time = t
        if kind == "gnss":
            filter_update_gnss(k, v[0], v[1], v[2], s)
        elif kind == "ins":
            filter_update_ins(k, v[0], v[1], v[2], s)
        elif kind == "camera":
            filter_update_camera(k, v[0], v[1], v[2], s)

    def _trim(self) -> None:
        horizon = self._events[-1][0] - self.buffer_seconds
        n = 0
        while n < len(self._events) - 1 and self._events[n][0] < horizon:
            n += 1
        self._horizon = max(self._horizon, horizon)
        if n:  # fold what is older than the buffer into the base state
            self._base = self._after[n - 1]
            del self._events[:n], self._after[:n]


_KIND_ORDER = {"gnss": 0, "ins": 1, "camera": 2, "predict": 3}  # at equal time stamps, as the kernel fuses


def _finite_time(t: Any) -> float:
    if isinstance(t, bool) or not isinstance(t, (int, float, np.floating, np.integer)) or not math.isfinite(t):
        raise ValueError(f"time stamps must be finite numbers of seconds, got {t!r}")
    return float(t)
