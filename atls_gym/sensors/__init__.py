"""The sensor suite of the paper (section III-C), one module per sensor.

* :mod:`.trailer_survey`: the trailer's pose fixed from RTK/AHRS at the start, with its small error;
* :mod:`.gnss_ins`: the boat's GNSS/INS at 10 Hz (pose and velocities, bias and noise);
* :mod:`.camera`: the bow camera detecting the trailer's AprilTag at 6.9 FPS inside its FOV and range;
* :mod:`.anemometer`: the apparent wind at 10 Hz, and its conversion to the true wind.

The Kalman filter that fuses them is :mod:`atls_gym.localization`. Every sensor model is a model function
(:mod:`atls_gym.backend`): the step kernel runs them compiled, tests and the live boat on numpy. Their
parameters reach the model functions as one flat record (:meth:`SensorParams.as_record`), each field
named ``<block prefix>_<field>``, e.g. ``camera_fps``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from ..layout import flat_record
from ..params import resolve_preset
from .anemometer import AnemometerParams, anemometer_measurement, true_wind
from .camera import (CameraParams, camera_detects, camera_frame_due, camera_measurement, camera_correlated_sigmas,
                     camera_frame_sigmas, camera_sees_tag, camera_sigmas, focal_length_px, min_detection_range, miss_probability, normal_cdf,
                     tag_in_camera_frame, view_angle)
from .gnss_ins import GnssInsParams, gnss_ins_measurement
from .trailer_survey import SurveyParams, draw_survey_error, pose_in_frame, velocity_in_frame

__all__ = ["SensorParams", "SENSOR_PRESETS", "resolve_sensors", "focal_length_px", "min_detection_range", "SurveyParams", "GnssInsParams", "CameraParams", "AnemometerParams",
           "pose_in_frame", "velocity_in_frame", "draw_survey_error", "gnss_ins_measurement",
           "camera_sees_tag", "camera_frame_due", "camera_sigmas", "camera_frame_sigmas", "camera_correlated_sigmas", "miss_probability", "normal_cdf",
           "camera_detects", "tag_in_camera_frame", "view_angle", "camera_measurement", "anemometer_measurement",
           "true_wind"]

_BLOCKS = {"survey": SurveyParams, "gnss_ins": GnssInsParams, "camera": CameraParams,
           "anemometer": AnemometerParams}


@dataclass(frozen=True)
class SensorParams:
    """The whole sensor suite: one parameter block per sensor (defaults: the paper's boat)."""

    survey: SurveyParams = field(default_factory=SurveyParams)
    gnss_ins: GnssInsParams = field(default_factory=GnssInsParams)
    camera: CameraParams = field(default_factory=CameraParams)
    anemometer: AnemometerParams = field(default_factory=AnemometerParams)

    def __post_init__(self) -> None:
        for name, cls in _BLOCKS.items():
            value = getattr(self, name)
            if not isinstance(value, cls):
                raise ValueError(f"SensorParams.{name} must be a {cls.__name__}, got {value!r}")

    def flat_items(self) -> Iterator[tuple[str, float]]:
        """Every parameter as ``(prefix_field, value)``."""
        for name in _BLOCKS:
            yield from getattr(self, name).flat_items()

    def as_record(self) -> np.ndarray:
        """All parameters as a one-element numpy record array (what the compiled kernels read)."""
        return flat_record(self.flat_items())


def _degraded() -> SensorParams:
    """The sensor suite of ATLS-Gym 0.1 (env version history): a 3 deg survey heading, a tag mounted 3 deg
    askew, and a camera whose errors grow linearly from 0.35 m / 0.19 m / 4 deg at the tag, correlated over
    1.5 s. None of these is in the paper; kept as a hard case for robustness studies."""
    return SensorParams(
        survey=SurveyParams(heading_sigma=math.radians(3.0)),
        gnss_ins=GnssInsParams(position_bias_sigma=0.8),
        camera=CameraParams(pixel_sigma=0.0, long_sigma_at_tag=0.35, long_sigma_per_m=0.07, lat_sigma_at_tag=0.19,
                            lat_sigma_per_m=0.023, heading_sigma_at_tag=math.radians(4.0),
                            heading_sigma_per_m=math.radians(0.3), error_time_constant=1.5,
                            tag_yaw_sigma=math.radians(3.0)))


SENSOR_PRESETS: dict[str, SensorParams] = {"paper": SensorParams(), "degraded": _degraded()}
"""Named sensor suites: ``"paper"`` (the default, ``SensorParams()``), calibrated to the paper's measured
localization accuracy; ``"degraded"``, the previous default, kept for robustness studies."""


def resolve_sensors(sensors: str | SensorParams | None) -> SensorParams:
    """A :class:`SensorParams` from a preset name (:data:`SENSOR_PRESETS`), an instance, or ``None`` (the
    ``"paper"`` preset); anything else is a ``ValueError`` naming it."""
    return resolve_preset(sensors, SENSOR_PRESETS, SensorParams, "paper", "sensors", "sensors")
