"""The bow camera and the trailer's AprilTag: 6.9 FPS, 58.4 deg FOV, detections from about 60 m.

The camera (paper Fig. 6: 2880x1860, 8 mm lens, HDR, 6.9 FPS, 58.4 deg horizontal FOV) sits at the bow
and looks along the heading; the AprilTag is at the docking point (paper III-B, III-C step (iii)). A
frame shows the tag when it is within ``range`` of the camera and inside the FOV; a frame that shows
it still misses the detection now and then (glare, spray, motion blur), more often far away.

A detection gives the tag's pose in the camera frame (x forward along the heading, y to port): the
*longitudinal* and *lateral* target distance and the *relative heading* of the trailer, the three
quantities of the paper's Fig. 7. Their errors grow linearly with the distance to the tag, as the paper
observed; they are a unit first-order Gauss-Markov process per component (the boat's roll and pitch
in the waves and the lighting change slowly, so successive frames err alike) times a std that is
affine in range. The tag itself sits on the trailer a little askew (``tag_yaw_sigma``, drawn once),
which biases every relative heading alike: no amount of filtering removes it. Defaults are calibrated
so that the Kalman filter's estimate reproduces the paper's measured accuracy within 23 m
(``benchmarks/localization.py``).

Frame timing: a phase accumulator per boat (``phase += fps * dt`` each step; a frame whenever it
passes 1), so the camera runs at exactly 6.9 FPS on average against the 10 Hz control rate, with no
random draw. In the env a frame due during a step is exposed at the end of that step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..backend import atan2, cos, fmin, model_function, select, sin, sqrt, tanh
from ._base import ParamBlock

__all__ = ["CameraParams", "camera_sees_tag", "camera_frame_due", "camera_sigmas", "miss_probability",
           "normal_cdf", "camera_detects", "tag_in_camera_frame", "camera_measurement"]


@dataclass(frozen=True)
class CameraParams(ParamBlock):
    """The bow camera: geometry, rate, detection and error model (m, rad, s)."""

    PREFIX = "camera"
    POSITIVE = ("fps", "fov", "range", "error_time_constant")
    AT_MOST_ONE = ("miss_at_tag",)

    fps: float = 6.9
    """Frame rate [1/s] (paper III-B)."""
    fov: float = math.radians(58.4)
    """Horizontal field of view [rad] (paper, Fig. 6)."""
    range: float = 60.0
    """Largest distance at which the tag is detected [m] (paper III-D: from about 60 m)."""
    long_sigma_at_tag: float = 0.35
    """Std of the longitudinal target distance at the tag [m] ..."""
    long_sigma_per_m: float = 0.07
    """... and its growth per metre of range [m/m]."""
    lat_sigma_at_tag: float = 0.19
    """Std of the lateral target distance at the tag [m] ..."""
    lat_sigma_per_m: float = 0.023
    """... and its growth per metre of range [m/m]."""
    heading_sigma_at_tag: float = math.radians(4.0)
    """Std of the trailer's relative heading at the tag [rad] ..."""
    heading_sigma_per_m: float = math.radians(0.3)
    """... and its growth per metre of range [rad/m] (a far tag is small in the image: its orientation is
    the least certain part of its pose)."""
    error_time_constant: float = 1.5
    """Correlation time of the pose errors [s] (wave roll and pitch, lighting)."""
    miss_at_tag: float = 0.03
    """Probability that a frame showing the tag misses the detection, near the tag ..."""
    miss_per_m: float = 0.004
    """... and its growth per metre of range (19 % of the frames missed at 40 m, 27 % at 60 m)."""
    tag_yaw_sigma: float = math.radians(3.0)
    """How well the tag's orientation on the trailer is known [rad] (drawn once per episode): the camera
    measures the tag's heading, not the trailer's, so a tag mounted askew by this much biases every
    relative heading alike (assumed: a tag squared to the winch stand by eye)."""


@model_function
def camera_sees_tag(bow_x: Any, bow_y: Any, psi: Any, s: Any) -> Any:
    """True where the tag (at the docking point) is within range and inside the bow camera's FOV.

    ``bow_x, bow_y`` [m]: bow (camera) position in the trailer frame; ``psi`` [rad]: heading.
    """
    dx = -bow_x
    dy = -bow_y
    rng = sqrt(dx * dx + dy * dy)
    # In the FOV: the angle between the heading and the line of sight is at most fov/2 (no atan2 needed).
    ahead = dx * cos(psi) + dy * sin(psi)
    return (rng <= s.camera_range) & (ahead >= rng * cos(0.5 * s.camera_fov))


@model_function
def camera_frame_due(phase: Any, dt: Any, s: Any) -> tuple[Any, Any]:
    """``(due, new_phase)``: whether a frame is taken in a step of ``dt`` [s], and the phase in [0, 1)."""
    advanced = phase + s.camera_fps * dt
    due = advanced >= 1.0
    return due, advanced - select(due, 1.0, 0.0)


@model_function
def camera_sigmas(distance: Any, s: Any) -> tuple[Any, Any, Any]:
    """Std of the (longitudinal [m], lateral [m], relative heading [rad]) errors at ``distance`` [m]."""
    return (s.camera_long_sigma_at_tag + s.camera_long_sigma_per_m * distance,
            s.camera_lat_sigma_at_tag + s.camera_lat_sigma_per_m * distance,
            s.camera_heading_sigma_at_tag + s.camera_heading_sigma_per_m * distance)


@model_function
def miss_probability(distance: Any, s: Any) -> Any:
    """Probability that a frame showing the tag at ``distance`` [m] gives no detection."""
    return fmin(s.camera_miss_at_tag + s.camera_miss_per_m * distance, 1.0)


@model_function
def normal_cdf(z: Any) -> Any:
    """The standard normal CDF, to 2e-4 (tanh form): turns a normal draw into a uniform one."""
    return 0.5 * (1.0 + tanh(0.7978845608028654 * (z + 0.044715 * z * z * z)))


@model_function
def camera_detects(sees: Any, due: Any, z_miss: Any, distance: Any, s: Any) -> Any:
    """True where a frame is taken, shows the tag, and detects it (``z_miss``: a standard normal draw)."""
    return sees & due & (normal_cdf(z_miss) >= miss_probability(distance, s))


@model_function
def tag_in_camera_frame(bow_x: Any, bow_y: Any, psi: Any) -> tuple[Any, Any, Any]:
    """The tag's true pose seen from the camera: (longitudinal [m], lateral [m], relative heading [rad]).

    Camera frame: origin at the bow, x along the heading, y to port. The relative heading is the
    trailer's heading (0 in the trailer frame) in the camera frame, ``-psi`` wrapped to (-pi, pi].
    """
    c = cos(psi)
    s = sin(psi)
    return -c * bow_x - s * bow_y, s * bow_x - c * bow_y, atan2(-sin(psi), c)


@model_function
def camera_measurement(bow_x: Any, bow_y: Any, psi: Any, e_lon: Any, e_lat: Any, e_head: Any, tag_yaw: Any,
                       s: Any) -> tuple[Any, Any, Any]:
    """A detection: the tag's pose in the camera frame with the errors ``e_*`` (unit std) scaled by range,
    the relative heading off by the tag's mounting error ``tag_yaw`` [rad] too."""
    lon, lat, rel = tag_in_camera_frame(bow_x, bow_y, psi)
    s_lon, s_lat, s_head = camera_sigmas(sqrt(lon * lon + lat * lat), s)
    head = rel + tag_yaw + s_head * e_head
    return lon + s_lon * e_lon, lat + s_lat * e_lat, atan2(sin(head), cos(head))
