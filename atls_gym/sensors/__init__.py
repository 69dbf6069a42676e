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

from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from ._base import record_from_items
from .anemometer import AnemometerParams, anemometer_measurement, true_wind
from .camera import (CameraParams, camera_detects, camera_frame_due, camera_measurement, camera_sees_tag,
                     camera_sigmas, miss_probability, normal_cdf, tag_in_camera_frame)
from .gnss_ins import GnssInsParams, gnss_ins_measurement
from .trailer_survey import SurveyParams, draw_survey_error, pose_in_frame, velocity_in_frame

__all__ = ["SensorParams", "SurveyParams", "GnssInsParams", "CameraParams", "AnemometerParams",
           "pose_in_frame", "velocity_in_frame", "draw_survey_error", "gnss_ins_measurement",
           "camera_sees_tag", "camera_frame_due", "camera_sigmas", "miss_probability", "normal_cdf",
           "camera_detects", "tag_in_camera_frame", "camera_measurement", "anemometer_measurement",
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
        return record_from_items(self.flat_items())
