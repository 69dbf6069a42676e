"""First sensor model: localization error and anemometer noise as the paper measured them.

This is the env's default observation model until the full sensor chain and Kalman filter of the
localization issue replace it; both sit behind one interface, :class:`SensorParams` plus the model
functions below, evaluated by the step kernel.

Localization error (paper section III): the camera sees the trailer's AprilTag within ``camera_range``
(~60 m) inside a ``camera_fov`` of 58.4 deg; there the pose error shrinks linearly as the boat closes in;
beyond, GNSS/INS alone gives a larger error. The error is a Gauss-Markov process (a filtered estimate is
correlated in time), expressed in the boat's frame (longitudinal along the heading, lateral to port), as
in the paper's Fig. 7. Defaults are calibrated so that within 0-23 m the mean absolute errors are the
paper's measured 0.58 m longitudinal, 0.26 m lateral and 2.3 deg heading (mean |e| = 0.798 sigma).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .backend import cos, fmin, model_function, sin, sqrt

__all__ = ["SensorParams", "camera_sees_tag", "localization_sigma"]


@dataclass(frozen=True)
class SensorParams:
    """Noise levels and geometry of the first sensor model (m, rad, s)."""

    camera_range: float = 60.0
    """AprilTag detection range [m] (paper III-D: detection from about 60 m)."""
    camera_fov: float = math.radians(58.4)
    """Horizontal field of view of the bow camera [rad] (paper, Fig. 6)."""
    long_sigma_at_tag: float = 0.45
    """Longitudinal error std at the tag [m]; grows by ``long_sigma_per_m`` per metre of range."""
    long_sigma_per_m: float = 0.025
    lat_sigma_at_tag: float = 0.20
    """Lateral error std at the tag [m]; grows by ``lat_sigma_per_m`` per metre of range."""
    lat_sigma_per_m: float = 0.011
    gnss_sigma: float = 1.5
    """Position error std without the camera [m] (GNSS/INS relative to the RTK-surveyed trailer)."""
    heading_sigma: float = math.radians(2.88)
    """Heading error std [rad]: 2.3 deg mean absolute error, as measured (AHRS-dominated, not range-bound)."""
    error_time_constant: float = 2.0
    """Correlation time of the localization error [s] (a filtered estimate drifts, it does not jump)."""
    speed_sigma: float = 0.05
    """White noise on the surge and sway estimates [m/s] (GNSS/INS velocity)."""
    yaw_rate_sigma: float = math.radians(0.5)
    """White noise on the yaw-rate estimate [rad/s] (gyro)."""
    wind_speed_sigma: float = 0.3
    """Anemometer speed noise [m/s] (10 Hz, apparent wind)."""
    wind_angle_sigma: float = math.radians(3.0)
    """Anemometer direction noise [rad]."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0:
                raise ValueError(f"SensorParams.{f.name} must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        for name in ("camera_range", "camera_fov", "error_time_constant"):
            if getattr(self, name) <= 0:
                raise ValueError(f"SensorParams.{name} must be positive, got {getattr(self, name)!r}")

    def as_record(self) -> np.ndarray:
        """The fields as a one-element numpy record array (what the compiled kernels read)."""
        rec = np.zeros(1, dtype=[(f.name, np.float64) for f in fields(self)])
        for f in fields(self):
            rec[0][f.name] = getattr(self, f.name)
        return rec


@model_function
def camera_sees_tag(bow_x: Any, bow_y: Any, psi: Any, s: Any) -> Any:
    """True where the trailer's tag (at the docking point) is within range and inside the bow camera's FOV.

    ``bow_x, bow_y`` [m]: bow (camera) position in the trailer frame; ``psi`` [rad]: heading.
    """
    dx = -bow_x
    dy = -bow_y
    rng = sqrt(dx * dx + dy * dy)
    # In the FOV: the angle between the heading and the line of sight is at most fov/2 (no atan2 needed).
    ahead = dx * cos(psi) + dy * sin(psi)
    return (rng <= s.camera_range) & (ahead >= rng * cos(0.5 * s.camera_fov))


@model_function
def localization_sigma(distance: Any, sees_tag: Any, s: Any) -> tuple[Any, Any]:
    """Std of the (longitudinal, lateral) position error [m] at ``distance`` [m] from the tag."""
    long_cam = fmin(s.long_sigma_at_tag + s.long_sigma_per_m * distance, s.gnss_sigma)
    lat_cam = fmin(s.lat_sigma_at_tag + s.lat_sigma_per_m * distance, s.gnss_sigma)
    return (sees_tag * long_cam + (1 - sees_tag) * s.gnss_sigma,
            sees_tag * lat_cam + (1 - sees_tag) * s.gnss_sigma)
