"""The boat's GNSS/INS at 10 Hz: pose and velocities with a slowly varying bias and white noise.

A non-RTK GNSS receiver aided by an INS reports the position of the boat's CG (lever arm compensated),
its heading, its velocity over ground and its yaw rate (paper III-C, step (ii)). Errors, as typical
for an SBAS-grade receiver with a tactical MEMS INS (assumed values, :class:`GnssInsParams`):

* position: a first-order Gauss-Markov bias per axis (satellite geometry and atmosphere change over
  minutes) plus white noise;
* heading: a Gauss-Markov bias (INS alignment) plus white noise;
* velocity and yaw rate: white noise (Doppler velocity and a gyro are unbiased at this scale).

Everything is expressed in the *surveyed* trailer frame (:mod:`.trailer_survey`), so the survey error
rotates and shifts the whole GNSS/INS picture. The env samples the GNSS/INS every 0.1 s control step.
Velocities are over ground: with a current they differ from the state's through-water ``u, v``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..backend import atan2, cos, model_function, sin
from ._base import ParamBlock
from .trailer_survey import pose_in_frame, velocity_in_frame

__all__ = ["GnssInsParams", "gnss_ins_measurement"]


@dataclass(frozen=True)
class GnssInsParams(ParamBlock):
    """Noise of the GNSS/INS (1-sigma values; m, rad, s)."""

    PREFIX = "gnss"
    POSITIVE = ("position_bias_time_constant", "heading_bias_time_constant")

    position_bias_sigma: float = 1.5
    """Stationary std of the position bias per axis [m]: a single-frequency receiver without RTK, 2.1 m
    horizontal (1-sigma), about 4 m at 95 %. The paper's errors fall toward the trailer in every
    component, so beyond the camera's reach they are at least its 0.58 m within 23 m; and its Table II
    asks for 2.14-3.58 m there."""
    position_bias_time_constant: float = 120.0
    """Correlation time of the position bias [s]."""
    position_noise_sigma: float = 0.25
    """White noise on each position fix, per axis [m]."""
    heading_bias_sigma: float = math.radians(0.4)
    """Stationary std of the INS heading bias [rad] (GNSS-aided INS, moving boat)."""
    heading_bias_time_constant: float = 300.0
    """Correlation time of the heading bias [s]."""
    heading_noise_sigma: float = math.radians(0.2)
    """White noise on each heading [rad]."""
    velocity_sigma: float = 0.05
    """White noise on each velocity component over ground [m/s]."""
    yaw_rate_sigma: float = math.radians(0.5)
    """White noise on the yaw rate [rad/s] (gyro)."""


@model_function
def gnss_ins_measurement(x: Any, y: Any, psi: Any, vx: Any, vy: Any, r: Any,
                         survey_x: Any, survey_y: Any, survey_psi: Any,
                         bias_x: Any, bias_y: Any, bias_psi: Any,
                         n_x: Any, n_y: Any, n_psi: Any, n_vx: Any, n_vy: Any, n_r: Any,
                         g: Any) -> tuple[Any, Any, Any, Any, Any, Any]:
    """One GNSS/INS report ``(x, y, psi, vx, vy, r)`` in the surveyed trailer frame.

    ``x, y, psi`` [m, rad]: the true CG pose, ``vx, vy`` [m/s] the true velocity over ground and ``r``
    [rad/s] the yaw rate, all in the true trailer frame; ``survey_*`` the survey error; ``bias_*`` the
    sensor biases (surveyed frame); ``n_*`` standard normal draws; ``g`` the parameters (flat record).
    """
    sx, sy, _ = pose_in_frame(x, y, psi, survey_x, survey_y, survey_psi)
    svx, svy = velocity_in_frame(vx, vy, survey_psi)
    heading = psi - survey_psi + bias_psi + g.gnss_heading_noise_sigma * n_psi   # wrapped once, below
    return (sx + bias_x + g.gnss_position_noise_sigma * n_x,
            sy + bias_y + g.gnss_position_noise_sigma * n_y,
            atan2(sin(heading), cos(heading)),
            svx + g.gnss_velocity_sigma * n_vx,
            svy + g.gnss_velocity_sigma * n_vy,
            r + g.gnss_yaw_rate_sigma * n_r)
