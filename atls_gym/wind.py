"""Wind and current: Blendermann (1994) wind loads from the apparent wind, gusts, and an optional current.

Conventions (DESIGN.md section 2): the true wind is ``(speed [m/s], from_angle [rad])``, ``from_angle``
the direction it blows **from**, in the trailer frame (x up the ramp, y to the left, CCW positive); a
wind from 0 blows down the ramp, toward a boat waiting behind the trailer. A current is
``(speed [m/s], set_angle [rad])``, ``set_angle`` the direction it flows **toward** (set and drift),
trailer frame. The apparent (relative) wind angle ``gamma`` is measured from the bow, positive to port:
a headwind is 0, a wind on the port beam +pi/2, as an anemometer on the boat reports it.

The load model functions run on numpy arrays, CasADi symbols and under numba (:mod:`atls_gym.backend`).
The gust and current processes are first-order Gauss-Markov processes driven by standard normals that
the caller draws from the env's ``np_random``, so a seed fixes the whole episode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .backend import atan2, cos, exp, fmax, fmin, model_function, select, sin, sqrt

__all__ = ["apparent_wind", "wind_load", "wind_load_relative", "air_velocity", "gauss_markov_step", "gusty_wind",
           "GustModel", "CurrentModel"]

# Regularises |relative wind| so that gradients stay finite at zero relative wind (a boat at rest in calm
# air, the planner's first state with the anemometer off). Changes loads by < 1e-6 relative above 1 m/s.
_EPS2 = 1e-6
_HALF_PI = 0.5 * math.pi


@model_function
def apparent_wind(u: Any, v: Any, psi: Any, wind_speed: Any, wind_from: Any) -> tuple[Any, Any]:
    """Apparent wind seen from the boat: (speed [m/s], angle gamma [rad] it comes from, bow = 0, port +).

    ``u, v`` [m/s] are the boat's velocity over ground in the body frame, ``psi`` [rad] its heading in the
    trailer frame; ``wind_speed, wind_from`` the true wind (trailer frame, direction it blows from).
    """
    ax, ay = _relative_motion(u, v, psi, wind_speed, wind_from)
    return sqrt(ax * ax + ay * ay), atan2(ay, ax)


@model_function
def air_velocity(wind_speed: Any, wind_from: Any) -> tuple[Any, Any]:
    """Velocity of the air [m/s] in the trailer frame for a wind of ``wind_speed`` from ``wind_from``."""
    return -wind_speed * cos(wind_from), -wind_speed * sin(wind_from)


@model_function
def _relative_motion(u: Any, v: Any, psi: Any, wind_speed: Any, wind_from: Any) -> tuple[Any, Any]:
    # Velocity of the boat through the air in the body frame: the apparent wind comes from this direction.
    air_x, air_y = air_velocity(wind_speed, wind_from)
    c = cos(psi)
    s = sin(psi)
    return u - (c * air_x + s * air_y), v - (-s * air_x + c * air_y)


@model_function
def wind_load(u: Any, v: Any, psi: Any, wind_speed: Any, wind_from: Any, p: Any) -> tuple[Any, Any, Any]:
    """tau_wind (X [N], Y [N], N [N m]) in the body frame for the boat at heading ``psi`` moving at (u, v)
    over ground [m/s] (body frame) in the true wind ``(wind_speed, wind_from)``. See
    :func:`wind_load_relative` for the coefficients.
    """
    ax, ay = _relative_motion(u, v, psi, wind_speed, wind_from)
    return wind_load_relative(ax, ay, p)


@model_function
def wind_load_relative(ax: Any, ay: Any, p: Any) -> tuple[Any, Any, Any]:
    """tau_wind = q_a [C_X A_Fw, C_Y A_Lw, C_N A_Lw L_oa] in the body frame (x fwd, y port, N CCW).

    ``(ax, ay)`` [m/s] is the boat's velocity through the air in the body frame (over-ground velocity
    minus the air's), the direction the apparent wind comes from: gamma = atan2(ay, ax).

    Blendermann (1994) coefficients as in Fossen's handbook, with ``gamma`` the apparent wind angle,
    C_Dl_AF the bow value for |gamma| <= pi/2 and the stern value beyond, C_Dl = C_Dl_AF A_Fw / A_Lw,
    den = 1 - delta/2 (1 - C_Dl/C_Dt) sin^2(2 gamma), C_X = -C_Dl_AF cos(gamma)/den,
    C_Y = C_Dt sin(gamma)/den, C_N = (s_L/L_oa - 0.18(gamma - pi/2)) C_Y.

    The published form holds for 0 <= gamma <= pi only. It is evaluated at |gamma| with C_Y and C_N
    multiplied by sign(gamma); without that a wind from one side turns the boat the wrong way. The
    handbook's frame has y to starboard and z down; ours has y to port and z up, so Y and N change sign.
    Returns (X [N], Y [N], N [N m]).
    """
    rel2 = ax * ax + ay * ay
    rel = sqrt(rel2 + _EPS2)
    cos_g = ax / rel
    sin_g = ay / rel                                  # carries sign(gamma)
    abs_gamma = atan2(sqrt(ay * ay + _EPS2), ax)      # |gamma| in (0, pi), smooth
    cdl_af = select(ax >= 0.0, p.cdl_af_bow, p.cdl_af_stern)
    cdl = cdl_af * p.area_frontal / p.area_lateral
    sin_2g = 2.0 * sin_g * cos_g
    den = 1.0 - 0.5 * p.delta * (1.0 - cdl / p.cdt) * sin_2g * sin_2g
    q = 0.5 * p.rho_air * rel2
    c_x = -cdl_af * cos_g / den
    c_y = p.cdt * sin_g / den                         # = C_Y(|gamma|) sign(gamma), handbook frame
    c_n = (p.windage_sL / p.loa - 0.18 * (abs_gamma - _HALF_PI)) * c_y
    return q * c_x * p.area_frontal, -q * c_y * p.area_lateral, -q * c_n * p.area_lateral * p.loa


@model_function
def gauss_markov_step(value: Any, xi: Any, dt: float, time_constant: Any, sigma: Any) -> Any:
    """One exact step of a zero-mean first-order Gauss-Markov process with stationary std ``sigma``.

    ``xi`` is a standard normal draw; ``time_constant`` [s] the correlation time.
    """
    a = exp(-dt / time_constant)
    return a * value + sigma * sqrt(1.0 - a * a) * xi


@model_function
def gusty_wind(mean_speed: Any, mean_from: Any, gust_speed: Any, gust_dir: Any, max_speed: Any) -> tuple[Any, Any]:
    """The true wind now, ``(speed [m/s], from [rad])``: the mean plus the gusts' deviations (speed in m/s,
    direction in rad), the speed kept within ``[0, max(max_speed, mean_speed)]`` (a site's limit on gusts;
    ``inf`` for none). The simulator's and the sysid maneuvers' wind."""
    return fmin(fmax(0.0, mean_speed + gust_speed), fmax(max_speed, mean_speed)), mean_from + gust_dir


@dataclass(frozen=True)
class GustModel:
    """Gusts on the mean wind: Gauss-Markov deviations of speed and direction (DESIGN.md section 3).

    ``speed_sigma`` is a fraction of the mean speed (turbulence intensity); the wind speed never goes
    below zero. Defaults: intensity 20 %, 2 s on speed; 10 deg, 20 s on direction (direction changes
    slower than speed, as in the paper's Fig. 10).
    """

    speed_sigma: float = 0.20
    speed_time_constant: float = 2.0
    direction_sigma: float = math.radians(10.0)
    direction_time_constant: float = 20.0

    def __post_init__(self) -> None:
        _check_nonnegative(self, "speed_sigma", "direction_sigma")
        _check_positive(self, "speed_time_constant", "direction_time_constant")


@dataclass(frozen=True)
class CurrentModel:
    """A uniform current with slow Gauss-Markov variation (the paper's future work; off by default)."""

    speed_sigma: float = 0.05
    direction_sigma: float = math.radians(5.0)
    time_constant: float = 60.0

    def __post_init__(self) -> None:
        _check_nonnegative(self, "speed_sigma", "direction_sigma")
        _check_positive(self, "time_constant")


def _check_positive(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{type(obj).__name__}.{name} must be a positive finite number, got {value!r}")


def _check_nonnegative(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ValueError(f"{type(obj).__name__}.{name} must be a finite number >= 0, got {value!r}")
