"""The anemometer at 10 Hz: apparent wind in the body frame, and its conversion to the true wind.

The anemometer on the boat measures the apparent (relative) wind: its speed and the angle ``gamma`` it
comes from, bow = 0, positive to port (the convention of :func:`atls_gym.wind.apparent_wind`), each with
white noise. The paper converts it to the absolute wind (section VI-B); :func:`true_wind` does so with
the boat's estimated velocity over ground and heading, giving the wind as the model wants it:
``(speed [m/s], from_angle [rad])`` in the trailer frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..backend import atan2, cos, fmax, model_function, select, sin, sqrt
from ._base import ParamBlock

__all__ = ["AnemometerParams", "anemometer_measurement", "true_wind"]


@dataclass(frozen=True)
class AnemometerParams(ParamBlock):
    """Noise of the anemometer (1-sigma, white at 10 Hz)."""

    PREFIX = "anemometer"

    speed_sigma: float = 0.3
    """On the apparent wind speed [m/s]."""
    angle_sigma: float = math.radians(3.0)
    """On the apparent wind angle [rad]."""


@model_function
def anemometer_measurement(speed: Any, angle: Any, n_speed: Any, n_angle: Any, s: Any) -> tuple[Any, Any]:
    """The measured apparent wind ``(speed >= 0 [m/s], angle [rad])`` from the true apparent wind.

    The angle is not wrapped: it is used through its cosine and sine (the env observes those), and
    wrapping would cost the step kernel an ``atan2`` for nothing.
    """
    return (fmax(speed + s.anemometer_speed_sigma * n_speed, 0.0), angle + s.anemometer_angle_sigma * n_angle)


@model_function
def true_wind(apparent_speed: Any, gamma: Any, u: Any, v: Any, psi: Any) -> tuple[Any, Any]:
    """``(speed [m/s], from_angle [rad])`` of the true wind, trailer frame, from an apparent wind
    ``(apparent_speed, gamma)`` seen by a boat moving at ``(u, v)`` over ground (body frame) with heading
    ``psi``: the inverse of :func:`atls_gym.wind.apparent_wind`. A calm wind is returned as from 0.
    """
    # The apparent wind comes from the boat's motion through the air, so the air's velocity is the
    # boat's velocity minus the apparent-wind vector (body frame), then turned into the trailer frame.
    wbx = u - apparent_speed * cos(gamma)
    wby = v - apparent_speed * sin(gamma)
    c = cos(psi)
    s = sin(psi)
    wx = c * wbx - s * wby
    wy = s * wbx + c * wby
    speed = sqrt(wx * wx + wy * wy)
    return speed, select(speed > 1e-9, atan2(-wy, -wx), 0.0)
