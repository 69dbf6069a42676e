"""True wind from the anemometer: the inverse of :func:`atls_gym.wind.apparent_wind`, and a low-pass filter.

The anemometer measures the apparent wind: speed ``A`` [m/s] and the angle ``gamma`` [rad] it comes
from, bow = 0, positive to port. With the boat's velocity over ground ``(u, v)`` [m/s] in the body frame
and heading ``psi`` [rad] (trailer frame), the apparent-wind vector ``A (cos gamma, sin gamma)`` is the
boat's velocity minus the wind velocity, in the body frame; the wind velocity follows, and the true
wind is returned as the model wants it: ``(speed [m/s], from_angle [rad])`` in the trailer frame.
"""

from __future__ import annotations

import math

__all__ = ["true_wind", "WindFilter"]


def true_wind(apparent_speed: float, gamma: float, u: float, v: float, psi: float) -> tuple[float, float]:
    """``(speed, from_angle)`` of the true wind for an apparent wind ``(apparent_speed, gamma)``.

    Inverse of :func:`atls_gym.wind.apparent_wind` (same conventions). A calm true wind returns from 0.
    """
    ax = apparent_speed * math.cos(gamma)
    ay = apparent_speed * math.sin(gamma)
    wbx, wby = u - ax, v - ay                     # wind velocity (where the air goes), body frame
    c, s = math.cos(psi), math.sin(psi)
    wx, wy = c * wbx - s * wby, s * wbx + c * wby  # trailer frame
    speed = math.hypot(wx, wy)
    if speed < 1e-9:
        return 0.0, 0.0
    return speed, math.atan2(-wy, -wx)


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
