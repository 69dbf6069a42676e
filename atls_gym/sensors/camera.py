"""The bow camera and the trailer's AprilTag: 6.9 FPS, 58.4 deg FOV, detections from about 60 m.

The camera (paper Fig. 6: 2880x1860, 8 mm lens, HDR, 6.9 FPS, 58.4 deg horizontal FOV) sits at the bow
and looks along the heading; the AprilTag is at the docking point (paper III-B, III-C step (iii)). A
frame shows the tag when it is within ``range`` of the camera, inside the FOV, and far enough to fit in
the image; a frame that shows it still misses the detection now and then (glare, spray, motion blur),
more often far away.

A detection gives the tag's pose in the camera frame (x forward along the heading, y to port): the
*longitudinal* and *lateral* target distance and the *relative heading* of the trailer, the three
quantities of the paper's Fig. 7. Its errors come from the tag's geometry (:func:`camera_sigmas`): a
planar tag's pose is solved from its four corners in the image, so each error is the corner noise
(``pixel_sigma``) over the tag's size in pixels, ``w = tag_size f / d`` at range ``d`` (``f`` the focal
length in pixels). To first order, for a square tag seen head-on (the approach's view):

* range, from the tag's apparent size: ``0.8 d^2 pixel_sigma / (tag_size f)``;
* bearing, from the tag's centre: ``pixel_sigma / (2 f)`` rad, i.e. ``d pixel_sigma / (2 f)`` across;
* the tag's yaw, from the perspective difference of its left and right edges:
  ``2 pixel_sigma d^2 / (tag_size^2 f)`` rad. Seen head-on a planar tag's orientation is its least
  certain quantity (first order in the yaw, where its size is second order); seen obliquely, its
  foreshortened width tells the yaw too (:func:`camera_frame_sigmas`).

So every error vanishes toward the tag; the relative heading, useless from 20 m head-on, is good to a
fraction of a degree a few metres out, and far out it is best seen from off the trailer's axis. ``tests/test_sensors.py`` checks these against OpenCV's planar
PnP solver on projected corners. Errors the corners do not explain (the boat's motion during the HDR
exposure, the time stamp of a frame against the INS, the camera's calibration) add, in quadrature, a
part proportional to the range and a part constant in range (``*_sigma_per_m``, ``*_sigma_at_tag``).
The corners' part is drawn anew for every frame; the other part is a unit first-order Gauss-Markov
process (``error_time_constant``: the boat rolls and pitches in the chop, the light changes slowly)
times its std. The tag may sit on the trailer a little askew (``tag_yaw_sigma``,
drawn once per episode), which biases every relative heading alike.

Frame timing: a phase accumulator per boat (``phase += fps * dt`` each step; a frame whenever it
passes 1), so the camera runs at exactly 6.9 FPS on average against the 10 Hz control rate, with no
random draw. In the env a frame due during a step is exposed at the end of that step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..backend import atan2, cos, fabs, fmin, model_function, select, sin, sqrt, tanh
from ._base import ParamBlock

__all__ = ["CameraParams", "camera_sees_tag", "camera_frame_due", "camera_frame_sigmas", "camera_correlated_sigmas",
           "camera_sigmas", "miss_probability",
           "normal_cdf", "camera_detects", "tag_in_camera_frame", "view_angle", "camera_measurement", "focal_length_px",
           "min_detection_range"]


@dataclass(frozen=True)
class CameraParams(ParamBlock):
    """The bow camera and the tag: geometry, rate, detection and error model (m, rad, s, px)."""

    PREFIX = "camera"
    POSITIVE = ("fps", "fov", "range", "image_width", "image_height", "tag_size")
    AT_MOST_ONE = ("miss_at_tag",)

    fps: float = 6.9
    """Frame rate [1/s] (paper III-B)."""
    fov: float = math.radians(58.4)
    """Horizontal field of view [rad] (paper, Fig. 6)."""
    image_width: float = 2880.0
    """Image width [px] (paper, Fig. 6); with the FOV it gives the focal length, 2576 px."""
    image_height: float = 1860.0
    """Image height [px] (paper, Fig. 6): the tag fits in the frame from ``tag_size f / image_height``
    (0.69 m) on."""
    range: float = 60.0
    """Largest distance at which the tag is detected [m] (paper III-D: from about 60 m)."""
    tag_size: float = 0.5
    """Side of the tag's black square [m] (assumed). The paper's camera detects the tag from about 60 m:
    there a 0.5 m tag spans 21 px, 2.7 px per cell of the 8 cells a 36h11 tag has across its black
    border, about the least AprilTag decodes; a smaller tag would not be seen from 60 m."""
    pixel_sigma: float = 0.5
    """Std of a detected corner's image position [px], per axis: AprilTag's edge-fitted corners are
    good to a few tenths of a pixel on a sharp image; half a pixel allows for the blur of a 6.9 FPS HDR
    exposure from a moving boat. It sets how sharp the relative heading gets in the last metres."""
    bearing_sigma: float = math.radians(0.1)
    """Jitter of the bearing to the tag from frame to frame [rad]: a frame's time stamp against the INS
    heading (a few ms at the boat's yaw rates) and the lens calibration's residual (assumed). Without it
    the corners alone would give the bearing to 0.01 deg."""
    long_sigma_at_tag: float = 0.0
    """Std of the longitudinal target distance not explained by the corners, constant part [m] ..."""
    long_sigma_per_m: float = 0.09
    """... and its part per metre of range [m/m]. The paper measured 0.58 m within 23 m, 5 % of the range,
    far more than the corners explain (0.1 %); calibrated to it (``benchmarks/localization.py``)."""
    lat_sigma_at_tag: float = 0.0
    """Std of the lateral target distance not explained by the corners, constant part [m] ..."""
    lat_sigma_per_m: float = 0.035
    """... and its part per metre of range [m/m] (a bearing error: the boat's roll and pitch during the
    exposure move the image). Calibrated to the paper's 0.26 m within 23 m."""
    heading_sigma_at_tag: float = 0.0
    """Std of the trailer's relative heading not explained by the corners, constant part [rad] ..."""
    heading_sigma_per_m: float = math.radians(0.5)
    """... and its part per metre of range [rad/m]. Calibrated to the paper's 2.3 deg within 23 m."""
    error_time_constant: float = 1.5
    """Correlation time of the errors the corners do not explain [s] (0: independent frames)."""
    miss_at_tag: float = 0.03
    """Probability that a frame showing the tag misses the detection, near the tag ..."""
    miss_per_m: float = 0.004
    """... and its growth per metre of range (19 % of the frames missed at 40 m, 27 % at 60 m)."""
    tag_yaw_sigma: float = math.radians(0.25)
    """How well the tag is squared to the trailer [rad] (drawn once per episode): the camera measures
    the tag's heading, not the trailer's. Default: a tag board squared to the winch stand with a
    carpenter's square, its 0.5 m edge within about 2 mm of square (0.23 deg)."""


_RANGE_K = 0.8
"""Range error of a head-on tag per ``d^2 pixel_sigma / (tag_size f)`` (first order with the tag's size
from its four corners: 1/sqrt(2); the maximum-likelihood pose: 0.71-0.81)..."""
_RANGE_OBLIQUE = 0.6
"""... times ``1 + 0.6 |sin(view_angle)|`` seen obliquely (the pose: 0.97-0.98 at 20-30 deg)."""
_OBLIQUE_K = 0.73
"""The oblique view's yaw information relative to the first-order foreshortening (maximum-likelihood
pose at 15-45 m, 20-30 deg off the normal: 0.71-0.75)."""


@model_function
def focal_length_px(s: Any) -> Any:
    """The camera's focal length [px] from its image width and horizontal FOV (2576 px for the paper's)."""
    return 0.5 * s.camera_image_width * cos(0.5 * s.camera_fov) / sin(0.5 * s.camera_fov)


@model_function
def min_detection_range(s: Any) -> Any:
    """The closest range [m] at which the whole tag fits in the image (its height, the smaller side)."""
    return s.camera_tag_size * focal_length_px(s) / s.camera_image_height


@model_function
def camera_sees_tag(bow_x: Any, bow_y: Any, psi: Any, s: Any) -> Any:
    """True where the tag (at the docking point) is within range, inside the bow camera's FOV, and far
    enough to fit in the image.

    ``bow_x, bow_y`` [m]: bow (camera) position in the trailer frame; ``psi`` [rad]: heading.
    """
    dx = -bow_x
    dy = -bow_y
    rng = sqrt(dx * dx + dy * dy)
    # In the FOV: the angle between the heading and the line of sight is at most fov/2 (no atan2 needed).
    ahead = dx * cos(psi) + dy * sin(psi)
    return (rng <= s.camera_range) & (rng >= min_detection_range(s)) & (ahead >= rng * cos(0.5 * s.camera_fov))


@model_function
def camera_frame_due(phase: Any, dt: Any, s: Any) -> tuple[Any, Any]:
    """``(due, new_phase)``: whether a frame is taken in a step of ``dt`` [s], and the phase in [0, 1)."""
    advanced = phase + s.camera_fps * dt
    due = advanced >= 1.0
    return due, advanced - select(due, 1.0, 0.0)


@model_function
def camera_frame_sigmas(distance: Any, view_angle: Any, s: Any) -> tuple[Any, Any, Any]:
    """Std of the (longitudinal [m], lateral [m], relative heading [rad]) errors drawn anew for every
    frame at ``distance`` [m], seen ``view_angle`` [rad] off the tag's normal: the tag's corner noise
    (the module docstring's first-order formulas) and the bearing's jitter (``bearing_sigma``).

    The yaw of a tag seen head-on comes from the perspective of its edges alone (``sigma_p``, second
    order in the range); seen obliquely its foreshortened width tells it too, ``pixel_sigma d / (tag_size
    f |sin(view_angle)|)`` to first order. Combined: ``sigma_p / sqrt(1 + (2 k d sin(view_angle) /
    tag_size)^2)``. The coefficients (``_RANGE_K``, ``_RANGE_OBLIQUE``, ``k = _OBLIQUE_K``) are those of the
    maximum-likelihood
    pose (OpenCV's planar PnP refined by Levenberg-Marquardt), measured by Monte Carlo in
    ``tests/test_sensors.py``; head-on beyond a few metres the real estimate folds between its two
    mirror solutions and errs less than ``sigma_p`` says, so the formula is conservative there.
    """
    f = focal_length_px(s)
    d2 = distance * distance
    persp = 2.0 * s.camera_pixel_sigma * d2 / (s.camera_tag_size * s.camera_tag_size * f)
    oblique = _OBLIQUE_K * 2.0 * distance * sin(view_angle) / s.camera_tag_size
    bearing = s.camera_pixel_sigma / (2.0 * f)
    return (_RANGE_K * (1.0 + _RANGE_OBLIQUE * fabs(sin(view_angle))) * d2 * s.camera_pixel_sigma
            / (s.camera_tag_size * f),
            distance * sqrt(bearing * bearing + s.camera_bearing_sigma * s.camera_bearing_sigma),
            persp / sqrt(1.0 + oblique * oblique))


@model_function
def camera_correlated_sigmas(distance: Any, s: Any) -> tuple[Any, Any, Any]:
    """Std of the (longitudinal [m], lateral [m], relative heading [rad]) errors the corners do not
    explain, at ``distance`` [m]: constant plus proportional to the range, correlated over
    ``error_time_constant``."""
    return (s.camera_long_sigma_at_tag + s.camera_long_sigma_per_m * distance,
            s.camera_lat_sigma_at_tag + s.camera_lat_sigma_per_m * distance,
            s.camera_heading_sigma_at_tag + s.camera_heading_sigma_per_m * distance)


@model_function
def camera_sigmas(distance: Any, view_angle: Any, s: Any) -> tuple[Any, Any, Any]:
    """Total std of the (longitudinal [m], lateral [m], relative heading [rad]) errors of a detection at
    ``distance`` [m] seen ``view_angle`` [rad] off the tag's normal: :func:`camera_frame_sigmas` and
    :func:`camera_correlated_sigmas` in quadrature."""
    p_lon, p_lat, p_head = camera_frame_sigmas(distance, view_angle, s)
    o_lon, o_lat, o_head = camera_correlated_sigmas(distance, s)
    return (sqrt(p_lon * p_lon + o_lon * o_lon), sqrt(p_lat * p_lat + o_lat * o_lat),
            sqrt(p_head * p_head + o_head * o_head))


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
def view_angle(lon: Any, lat: Any, rel_heading: Any) -> Any:
    """The angle [rad] at which the camera sees the tag, off the tag's normal, from the tag's pose in the
    camera frame: the bearing of the tag minus its relative heading (0 seen head-on)."""
    a = atan2(lat, lon) - rel_heading
    return atan2(sin(a), cos(a))


@model_function
def camera_measurement(bow_x: Any, bow_y: Any, psi: Any, w_lon: Any, w_lat: Any, w_head: Any, e_lon: Any,
                       e_lat: Any, e_head: Any, tag_yaw: Any, s: Any) -> tuple[Any, Any, Any]:
    """A detection: the tag's pose in the camera frame with its errors: ``w_*`` (standard normal draws
    of this frame) times :func:`camera_frame_sigmas`, plus ``e_*`` (the unit correlated error processes)
    times :func:`camera_correlated_sigmas`; the relative heading off by the tag's mounting error ``tag_yaw``
    [rad] too.

    The longitudinal error is applied along the line of sight (range) and the lateral one across it
    (bearing), as the tag's geometry makes them; seen head-on these are the target distances'."""
    lon, lat, rel = tag_in_camera_frame(bow_x, bow_y, psi)
    rng = sqrt(lon * lon + lat * lat)
    p_lon, p_lat, p_head = camera_frame_sigmas(rng, view_angle(lon, lat, rel), s)
    o_lon, o_lat, o_head = camera_correlated_sigmas(rng, s)
    rng_m = rng + p_lon * w_lon + o_lon * e_lon
    bearing = atan2(lat, lon) + (p_lat * w_lat + o_lat * e_lat) / rng   # (at least min_detection_range away)
    head = rel + tag_yaw + p_head * w_head + o_head * e_head
    return rng_m * cos(bearing), rng_m * sin(bearing), atan2(sin(head), cos(head))
