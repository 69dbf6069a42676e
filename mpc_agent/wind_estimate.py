"""True wind from the anemometer, and a low-pass filter on it.

The anemometer measures the apparent wind: speed ``A`` [m/s] and the angle ``gamma`` [rad] it comes
from, bow = 0, positive to port. :func:`true_wind` converts it, with the boat's velocity over ground
``(u, v)`` [m/s] in the body frame and heading ``psi`` [rad] (trailer frame), to the true wind as the
model wants it: ``(speed [m/s], from_angle [rad])`` in the trailer frame. It is the env's own conversion
(:func:`atls_gym.sensors.true_wind`, the one the simulator's ``info["measured_wind"]`` uses), evaluated
on Python floats.
"""

from __future__ import annotations

import math

from atls_gym.backend import scalar_version
from atls_gym.sensors import true_wind as _true_wind_model

__all__ = ["true_wind", "WindFilter"]

true_wind = scalar_version(_true_wind_model)
"""``(speed, from_angle)`` of the true wind for an apparent wind ``(apparent_speed, gamma)`` seen by a boat
moving at ``(u, v)`` over ground with heading ``psi``: :func:`atls_gym.sensors.true_wind` on floats."""


class WindFilter:
    """First-order low-pass filter on the wind *vector* (trailer frame), time constant ``tau`` [s].

    Filtering the vector, not speed and angle apart, keeps the direction well behaved through calm
    moments. ``tau = 0`` passes the measurement through.
    """

    def __init__(self, tau: float, dt: float) -> None:
        if tau < 0 or dt <= 0:
            raise ValueError(f"WindFilter needs tau >= 0 and dt > 0, got tau={tau!r}, dt={dt!r}")
        self.k = 1.0 if tau == 0 else 1.0 - math.exp(-dt / tau)
        self._w: tuple[float, float] | None = None

    def reset(self) -> None:
        self._w = None

    def update(self, speed: float, from_angle: float) -> tuple[float, float]:
        """Feed one measurement ``(speed, from_angle)``; returns the filtered ``(speed, from_angle)``."""
        wx, wy = speed * math.cos(from_angle), speed * math.sin(from_angle)
        if self._w is None:
            self._w = (wx, wy)
        else:
            self._w = (self._w[0] + self.k * (wx - self._w[0]), self._w[1] + self.k * (wy - self._w[1]))
        fs = math.hypot(*self._w)
        return (fs, math.atan2(self._w[1], self._w[0])) if fs > 1e-9 else (0.0, 0.0)
