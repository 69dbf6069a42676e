"""The localization Kalman filter (paper III-B, III-C): GNSS/INS and the bow camera fused at 10 Hz.

The paper uses a Kalman filter to bring the 6.9 FPS camera up to the 10 Hz system rate and to smooth
the relative heading. This one fuses the GNSS/INS (pose, velocity over ground, yaw rate; expressed in
the surveyed trailer frame, so the survey's error comes with it) and the camera's AprilTag detections
(:mod:`atls_gym.sensors`). It runs identically in two places: compiled inside the env's step kernel,
and on numpy in :class:`LocalizationFilter`, which takes time-stamped measurements for the boat's live
mode. Both call the model functions below (:mod:`atls_gym.backend`): the env and the boat run the same
equations.

Design: three decoupled linear Kalman filters of three states each, covariances written out by
component (6 numbers per filter), all in the trailer frame (origin at the docking point, x up the
ramp, y to the left, angles counter-clockwise):

* x axis: CG position ``x`` [m], velocity over ground ``vx`` [m/s], GNSS/INS position offset ``bx`` [m];
* y axis: the same for ``y``;
* heading: ``psi`` [rad], yaw rate ``r`` [rad/s], GNSS/INS heading offset ``bpsi`` [rad].

Each is a constant-rate model (white acceleration) plus a first-order Gauss-Markov *offset* of the
GNSS/INS against the tag's frame (GNSS bias and survey error). GNSS/INS measures value + offset
(H = [1 0 1]) and rate (H = [0 1 0]); the camera measures the value itself (H = [1 0 0]), which makes
the offsets observable and pulls the estimate onto the trailer as the tag comes into view.

Why this and not an EKF on the full state: at 10 Hz the motion that matters is kinematic and linear
per axis; every measurement is a scalar, so an update is a dozen multiplications and no matrix
inverse; the 27 numbers fit in the boat record of the compiled kernel (~100 ns per boat and step);
and each filter can be checked by hand. What the decoupling gives up, and how it is made good:

1. Position and heading are linked through the camera (a fix is placed in the trailer frame with a
   heading) and through the survey (its heading error turns the GNSS/INS frame about the docking
   point). A joint filter carries this in cross-covariances; here (a) a camera fix is placed with the
   filter's heading, treated as known - the bearing to the tag is the camera's most precise quantity
   and the tag's orientation its noisiest, so the estimated relative pose of the trailer, what docking
   needs, stays consistent with the camera; (b) when a frame corrects the heading, the pose turns
   about the tag with it (:func:`_turn_about_tag`); (c) GNSS/INS fixes are turned by the estimated
   heading offset (:func:`gnss_to_tag_frame`), so the position offset left is a slow bias.
2. The camera's error ellipse (longitudinal and lateral differ) is projected on the trailer axes
   without its cross term.
3. The camera's errors are correlated from frame to frame; the filter inflates their variance by the
   matching factor (:func:`camera_variance_factor`) instead of carrying them as states.

Measurement noise comes from the sensor parameters (the datasheet values a real filter is tuned with);
the process noise and the offset models are :class:`FilterParams`. Model functions read both from one
flat record (``S.camera_fps``, ``S.filter_accel_psd``, ``S.bow_offset`` ...), the kernel's config.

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

from .backend import atan2, cos, exp, fmax, model_function, sin, sqrt
from .params import PREMIER_INTRIGUE, BoatParams
from .sensors import SensorParams, camera_sigmas, tag_in_camera_frame
from .sensors._base import ParamBlock, record_from_items

__all__ = ["FilterParams", "LOCALIZATION_MODES", "FILTER_FIELDS", "FILTER_DTYPE", "kf3_predict", "kf3_update",
           "cg_from_tag", "gnss_to_tag_frame", "camera_variance_factor", "filter_init", "filter_predict",
           "filter_update_gnss", "filter_update_ins", "filter_update_camera", "filter_estimate",
           "ego_frame_errors", "filter_config", "LocalizationFilter"]

LOCALIZATION_MODES = ("kf", "raw", "truth")
"""What the env's observation is built from: the filter (default), the latest raw measurement, or the truth."""

FILTER_FIELDS = tuple(
    f"kf_{name}" for axis in ("x", "y", "psi")
    for name in ((axis, f"v{axis}", f"b{axis}") if axis != "psi" else ("psi", "r", "bpsi"))
    + tuple(f"{axis}{ij}" for ij in ("00", "01", "02", "11", "12", "22"))
)
"""The 27 numbers of the filter: per filter the three states and the upper triangle of the covariance
(``kf_x``, ``kf_vx``, ``kf_bx``, ``kf_x00`` ... ``kf_x22``; the same for ``y``; ``kf_psi``, ``kf_r``,
``kf_bpsi``, ``kf_psi00`` ... ``kf_psi22``)."""

FILTER_DTYPE = np.dtype([(name, "f8") for name in FILTER_FIELDS])


@dataclass(frozen=True)
class FilterParams(ParamBlock):
    """Tuning of the Kalman filter: process noise and the model of the GNSS/INS offset (SI units)."""

    PREFIX = "filter"
    POSITIVE = ("accel_psd", "yaw_accel_psd", "position_bias_sigma", "position_bias_time_constant",
                "heading_bias_sigma", "heading_bias_time_constant", "velocity_init_sigma",
                "yaw_rate_init_sigma", "camera_noise_scale")

    accel_psd: float = 0.05
    """White-acceleration spectral density of the position model [m^2/s^3] (a 5 t boat changes speed
    by a few tenths of m/s per second)."""
    yaw_accel_psd: float = 0.002
    """White yaw-acceleration spectral density [rad^2/s^3]."""
    position_bias_sigma: float = 1.5
    """Std of the GNSS/INS position offset against the tag [m]: the GNSS bias (~1 m) plus the survey's
    heading error times the range (3 deg at 30 m ~ 1.6 m)."""
    position_bias_time_constant: float = 60.0
    """Its correlation time [s] (the survey part changes as the boat moves)."""
    heading_bias_sigma: float = math.radians(3.0)
    """Std of the GNSS/INS heading offset against the tag [rad] (survey AHRS and INS)."""
    heading_bias_time_constant: float = 60.0
    """Its correlation time [s]."""
    velocity_init_sigma: float = 2.0
    """Std of the velocity before the first INS velocity [m/s]."""
    yaw_rate_init_sigma: float = 0.2
    """Std of the yaw rate before the first gyro reading [rad/s]."""
    camera_noise_scale: float = 1.0
    """Extra factor on the camera's error std in the filter, on top of the correlation inflation (see
    :func:`camera_variance_factor`)."""


# ------------------------------------------------------------------------------------------ one filter
@model_function
def kf3_predict(a: Any, b: Any, c: Any, p00: Any, p01: Any, p02: Any, p11: Any, p12: Any, p22: Any,
                dt: Any, q: Any, decay: Any, q_bias: Any) -> tuple[Any, ...]:
    """Predict a 3-state filter ``[a, b, c]`` (value, rate, offset) by ``dt`` [s].

    a' = a + dt b; b' = b (white rate change, spectral density ``q``); c' = decay c (Gauss-Markov with
    ``decay = exp(-dt/tau)``, driving variance ``q_bias``). P' = F P F' + Q with the exact Q of the
    constant-rate model. Returns the new state and covariance (upper triangle).
    """
    dt2 = dt * dt
    return (a + dt * b, b, decay * c,
            p00 + dt * (2.0 * p01 + dt * p11) + q * dt2 * dt / 3.0,
            p01 + dt * p11 + 0.5 * q * dt2,
            decay * (p02 + dt * p12),
            p11 + q * dt,
            decay * p12,
            decay * decay * p22 + q_bias)


@model_function
def kf3_update(a: Any, b: Any, c: Any, p00: Any, p01: Any, p02: Any, p11: Any, p12: Any, p22: Any,
               h0: Any, h1: Any, h2: Any, innovation: Any, variance: Any, gate: Any) -> tuple[Any, ...]:
    """Fuse one scalar measurement ``z = h . [a, b, c] + noise`` into a 3-state filter.

    ``innovation`` = z - h . x (the caller computes it, wrapping angles); ``variance`` the measurement's
    noise variance; ``gate`` 1 to fuse, 0 to leave the filter as it is (a branch-free mask for batches).
    K = P h / (h' P h + R); x += K innovation; P -= K (P h)' (symmetric by construction).
    """
    m0 = p00 * h0 + p01 * h1 + p02 * h2
    m1 = p01 * h0 + p11 * h1 + p12 * h2
    m2 = p02 * h0 + p12 * h1 + p22 * h2
    # The floor only matters for noise-free sensors (variance 0 on a state the filter already knows
    # exactly): then P h is 0 too and the update is none, rather than 0/0.
    g = gate / fmax(h0 * m0 + h1 * m1 + h2 * m2 + variance, 1e-30)
    k0 = g * m0
    k1 = g * m1
    k2 = g * m2
    return (a + k0 * innovation, b + k1 * innovation, c + k2 * innovation,
            p00 - k0 * m0, p01 - k0 * m1, p02 - k0 * m2, p11 - k1 * m1, p12 - k1 * m2, p22 - k2 * m2)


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


@model_function
def gnss_to_tag_frame(x: Any, y: Any, heading_offset: Any) -> tuple[Any, Any]:
    """A GNSS/INS position or velocity (surveyed trailer frame) turned into the tag's frame.

    The GNSS/INS heading reads ``psi + heading_offset``; the offset is mostly the survey's heading error
    (the INS's own bias is a fraction of it), which turns the whole surveyed frame about the docking
    point. Turning the fixes back by the estimated offset keeps the velocity pointing where the camera
    sees the boat move and leaves the position offset a slow bias the filter can track.
    """
    c = cos(heading_offset)
    s = sin(heading_offset)
    return c * x + s * y, -s * x + c * y


@model_function
def camera_variance_factor(s: Any) -> Any:
    """How much the filter inflates the camera's error variance because successive frames err alike.

    The camera's errors are Gauss-Markov with correlation time tau, sampled at fps; fusing the frames as
    if independent would count the same error many times. For a first-order process with frame-to-frame
    correlation a = exp(-1 / (fps tau)), the variance of a long average is (1 + a) / (1 - a) times that
    of independent frames: inflating each frame's variance by this factor gives the filter the right
    long-run information (13.8 for 6.9 FPS and 1 s, i.e. a std 3.7 times the frame's).
    """
    a = exp(-1.0 / (s.camera_fps * s.camera_error_time_constant))
    return (1.0 + a) / (1.0 - a)


# ------------------------------------------------------------------------------------------ the filter
# The filter functions work in place on a record ``k`` holding FILTER_FIELDS: a row of the kernel's boat
# array, or the numpy record of a LocalizationFilter (or a recarray of many, for batched numpy use).

@model_function
def filter_init(k: Any, x: Any, y: Any, psi: Any, s: Any) -> None:
    """Start the filter from a first GNSS/INS pose ``(x, y, psi)`` (surveyed trailer frame).

    The offsets start at 0 with their prior; the pose then errs by offset + noise, anti-correlated with
    the offset's own error (x_hat = z, b_hat = 0), which the covariance says. Velocity and yaw rate
    start at 0 with :class:`FilterParams` priors, until the first INS update.
    """
    vb = s.filter_position_bias_sigma * s.filter_position_bias_sigma
    vn = s.gnss_position_noise_sigma * s.gnss_position_noise_sigma
    vv = s.filter_velocity_init_sigma * s.filter_velocity_init_sigma
    hb = s.filter_heading_bias_sigma * s.filter_heading_bias_sigma
    hn = s.gnss_heading_noise_sigma * s.gnss_heading_noise_sigma
    vr = s.filter_yaw_rate_init_sigma * s.filter_yaw_rate_init_sigma
    zero = 0.0 * x
    k.kf_x, k.kf_vx, k.kf_bx = x, zero, zero
    k.kf_x00, k.kf_x01, k.kf_x02, k.kf_x11, k.kf_x12, k.kf_x22 = vb + vn, zero, -vb + zero, vv + zero, zero, vb + zero
    k.kf_y, k.kf_vy, k.kf_by = y, zero, zero
    k.kf_y00, k.kf_y01, k.kf_y02, k.kf_y11, k.kf_y12, k.kf_y22 = vb + vn, zero, -vb + zero, vv + zero, zero, vb + zero
    k.kf_psi, k.kf_r, k.kf_bpsi = psi, zero, zero
    k.kf_psi00, k.kf_psi01, k.kf_psi02 = hb + hn, zero, -hb + zero
    k.kf_psi11, k.kf_psi12, k.kf_psi22 = vr + zero, zero, hb + zero


@model_function
def filter_predict(k: Any, dt: Any, s: Any) -> None:
    """Advance the filter by ``dt`` [s] (> 0)."""
    dp = exp(-dt / s.filter_position_bias_time_constant)
    qp = s.filter_position_bias_sigma * s.filter_position_bias_sigma * (1.0 - dp * dp)
    dh = exp(-dt / s.filter_heading_bias_time_constant)
    qh = s.filter_heading_bias_sigma * s.filter_heading_bias_sigma * (1.0 - dh * dh)
    (k.kf_x, k.kf_vx, k.kf_bx, k.kf_x00, k.kf_x01, k.kf_x02, k.kf_x11, k.kf_x12, k.kf_x22) = kf3_predict(
        k.kf_x, k.kf_vx, k.kf_bx, k.kf_x00, k.kf_x01, k.kf_x02, k.kf_x11, k.kf_x12, k.kf_x22,
        dt, s.filter_accel_psd, dp, qp)
    (k.kf_y, k.kf_vy, k.kf_by, k.kf_y00, k.kf_y01, k.kf_y02, k.kf_y11, k.kf_y12, k.kf_y22) = kf3_predict(
        k.kf_y, k.kf_vy, k.kf_by, k.kf_y00, k.kf_y01, k.kf_y02, k.kf_y11, k.kf_y12, k.kf_y22,
        dt, s.filter_accel_psd, dp, qp)
    (k.kf_psi, k.kf_r, k.kf_bpsi, k.kf_psi00, k.kf_psi01, k.kf_psi02, k.kf_psi11, k.kf_psi12,
     k.kf_psi22) = kf3_predict(
        k.kf_psi, k.kf_r, k.kf_bpsi, k.kf_psi00, k.kf_psi01, k.kf_psi02, k.kf_psi11, k.kf_psi12, k.kf_psi22,
        dt, s.filter_yaw_accel_psd, dh, qh)


@model_function
def filter_update_gnss(k: Any, x: Any, y: Any, psi: Any, gate: Any, s: Any) -> None:
    """Fuse a GNSS/INS pose ``(x, y, psi)`` [m, m, rad] (surveyed trailer frame): pose + offset.

    The heading first; then the position, turned about the docking point by the estimated heading
    offset (see :func:`gnss_to_tag_frame`), so that what remains of the offset is a slow bias.
    """
    (k.kf_psi, k.kf_r, k.kf_bpsi, k.kf_psi00, k.kf_psi01, k.kf_psi02, k.kf_psi11, k.kf_psi12,
     k.kf_psi22) = kf3_update(
        k.kf_psi, k.kf_r, k.kf_bpsi, k.kf_psi00, k.kf_psi01, k.kf_psi02, k.kf_psi11, k.kf_psi12, k.kf_psi22,
        1.0, 0.0, 1.0, _wrap(psi - k.kf_psi - k.kf_bpsi), s.gnss_heading_noise_sigma * s.gnss_heading_noise_sigma,
        gate)
    vn = s.gnss_position_noise_sigma * s.gnss_position_noise_sigma
    tx, ty = gnss_to_tag_frame(x, y, k.kf_bpsi)
    (k.kf_x, k.kf_vx, k.kf_bx, k.kf_x00, k.kf_x01, k.kf_x02, k.kf_x11, k.kf_x12, k.kf_x22) = kf3_update(
        k.kf_x, k.kf_vx, k.kf_bx, k.kf_x00, k.kf_x01, k.kf_x02, k.kf_x11, k.kf_x12, k.kf_x22,
        1.0, 0.0, 1.0, tx - k.kf_x - k.kf_bx, vn, gate)
    (k.kf_y, k.kf_vy, k.kf_by, k.kf_y00, k.kf_y01, k.kf_y02, k.kf_y11, k.kf_y12, k.kf_y22) = kf3_update(
        k.kf_y, k.kf_vy, k.kf_by, k.kf_y00, k.kf_y01, k.kf_y02, k.kf_y11, k.kf_y12, k.kf_y22,
        1.0, 0.0, 1.0, ty - k.kf_y - k.kf_by, vn, gate)


@model_function
def filter_update_ins(k: Any, vx: Any, vy: Any, r: Any, gate: Any, s: Any) -> None:
    """Fuse the INS velocity over ground ``(vx, vy)`` [m/s] (surveyed trailer frame) and yaw rate ``r``."""
    vv = s.gnss_velocity_sigma * s.gnss_velocity_sigma
    tvx, tvy = gnss_to_tag_frame(vx, vy, k.kf_bpsi)
    (k.kf_x, k.kf_vx, k.kf_bx, k.kf_x00, k.kf_x01, k.kf_x02, k.kf_x11, k.kf_x12, k.kf_x22) = kf3_update(
        k.kf_x, k.kf_vx, k.kf_bx, k.kf_x00, k.kf_x01, k.kf_x02, k.kf_x11, k.kf_x12, k.kf_x22,
        0.0, 1.0, 0.0, tvx - k.kf_vx, vv, gate)
    (k.kf_y, k.kf_vy, k.kf_by, k.kf_y00, k.kf_y01, k.kf_y02, k.kf_y11, k.kf_y12, k.kf_y22) = kf3_update(
        k.kf_y, k.kf_vy, k.kf_by, k.kf_y00, k.kf_y01, k.kf_y02, k.kf_y11, k.kf_y12, k.kf_y22,
        0.0, 1.0, 0.0, tvy - k.kf_vy, vv, gate)
    (k.kf_psi, k.kf_r, k.kf_bpsi, k.kf_psi00, k.kf_psi01, k.kf_psi02, k.kf_psi11, k.kf_psi12,
     k.kf_psi22) = kf3_update(
        k.kf_psi, k.kf_r, k.kf_bpsi, k.kf_psi00, k.kf_psi01, k.kf_psi02, k.kf_psi11, k.kf_psi12, k.kf_psi22,
        0.0, 1.0, 0.0, r - k.kf_r, s.gnss_yaw_rate_sigma * s.gnss_yaw_rate_sigma, gate)


@model_function
def _turn_about_tag(k: Any, angle: Any) -> None:
    """Turn the estimated position, velocity and GNSS/INS position offset about the docking point by
    ``angle`` [rad].

    Camera fixes are placed with the filter's heading, so the position they built is tied to it: when a
    camera frame corrects the heading, the pose must turn with it about the tag, or the boat would see
    the trailer somewhere the camera never saw it (d times the correction, 0.7 m for 3 deg at 14 m). A
    joint filter does the same through the position-heading covariance the placement creates; here the
    turn is applied directly and the covariances, small-angle, are left as they are.
    """
    c = cos(angle)
    s = sin(angle)
    k.kf_x, k.kf_y = c * k.kf_x - s * k.kf_y, s * k.kf_x + c * k.kf_y
    k.kf_vx, k.kf_vy = c * k.kf_vx - s * k.kf_vy, s * k.kf_vx + c * k.kf_vy
    k.kf_bx, k.kf_by = c * k.kf_bx - s * k.kf_by, s * k.kf_bx + c * k.kf_by


@model_function
def filter_update_camera(k: Any, lon: Any, lat: Any, rel_heading: Any, gate: Any, s: Any) -> None:
    """Fuse an AprilTag detection: the tag at ``(lon, lat)`` [m] in the camera frame (x along the
    heading, y to port) and the trailer's ``rel_heading`` [rad] in it.

    The heading first (the camera measures psi = -rel_heading directly), turning the pose about the tag
    with the heading's correction (:func:`_turn_about_tag`); then the position: the fix is placed with
    the just-updated heading (see the module docstring) and its longitudinal/lateral variances are
    projected onto the trailer axes.
    """
    scale = s.filter_camera_noise_scale * sqrt(camera_variance_factor(s))
    s_lon, s_lat, s_head = camera_sigmas(sqrt(lon * lon + lat * lat), s)
    psi_before = k.kf_psi
    (k.kf_psi, k.kf_r, k.kf_bpsi, k.kf_psi00, k.kf_psi01, k.kf_psi02, k.kf_psi11, k.kf_psi12,
     k.kf_psi22) = kf3_update(
        k.kf_psi, k.kf_r, k.kf_bpsi, k.kf_psi00, k.kf_psi01, k.kf_psi02, k.kf_psi11, k.kf_psi12, k.kf_psi22,
        1.0, 0.0, 0.0, _wrap(-rel_heading - k.kf_psi), scale * scale * s_head * s_head, gate)
    _turn_about_tag(k, k.kf_psi - psi_before)
    c = cos(k.kf_psi)
    sn = sin(k.kf_psi)
    fx, fy = cg_from_tag(lon, lat, k.kf_psi, s)
    v_lon = scale * scale * s_lon * s_lon
    v_lat = scale * scale * s_lat * s_lat
    (k.kf_x, k.kf_vx, k.kf_bx, k.kf_x00, k.kf_x01, k.kf_x02, k.kf_x11, k.kf_x12, k.kf_x22) = kf3_update(
        k.kf_x, k.kf_vx, k.kf_bx, k.kf_x00, k.kf_x01, k.kf_x02, k.kf_x11, k.kf_x12, k.kf_x22,
        1.0, 0.0, 0.0, fx - k.kf_x, c * c * v_lon + sn * sn * v_lat, gate)
    (k.kf_y, k.kf_vy, k.kf_by, k.kf_y00, k.kf_y01, k.kf_y02, k.kf_y11, k.kf_y12, k.kf_y22) = kf3_update(
        k.kf_y, k.kf_vy, k.kf_by, k.kf_y00, k.kf_y01, k.kf_y02, k.kf_y11, k.kf_y12, k.kf_y22,
        1.0, 0.0, 0.0, fy - k.kf_y, sn * sn * v_lon + c * c * v_lat, gate)


@model_function
def filter_estimate(k: Any) -> tuple[Any, Any, Any, Any, Any, Any]:
    """The estimated state ``(x, y, psi, u, v, r)``: CG pose (trailer frame, psi wrapped) and body
    velocities over ground (the filter's velocity turned by its heading)."""
    c = cos(k.kf_psi)
    s = sin(k.kf_psi)
    return (k.kf_x, k.kf_y, atan2(s, c), c * k.kf_vx + s * k.kf_vy, -s * k.kf_vx + c * k.kf_vy, k.kf_r)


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
    return record_from_items(list(sensors.flat_items()) + list(tuning.flat_items())
                             + [("bow_offset", params.bow_offset)])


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
        """Standard deviations of ``[x, y, psi, vx, vy, r]`` (trailer frame) at ``t`` [s]."""
        return self._at(t)[1]

    # -------------------------------------------------------------------- internals
    def _at(self, t: float | None) -> tuple[np.ndarray, np.ndarray]:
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
        std = np.sqrt([r.kf_x00, r.kf_y00, r.kf_psi00, r.kf_x11, r.kf_y11, r.kf_psi11])
        return state, std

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
            filter_update_gnss(k, v[0], v[1], v[2], 1.0, s)
        elif kind == "ins":
            filter_update_ins(k, v[0], v[1], v[2], 1.0, s)
        elif kind == "camera":
            filter_update_camera(k, v[0], v[1], v[2], 1.0, s)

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
