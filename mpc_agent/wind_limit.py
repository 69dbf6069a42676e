"""How much wind the boat can hold the trailer's axis against under the loading zone's RPM limit.

In the loading zone the engines are capped at ``TrailerParams.zone_rpm_limit`` (650 RPM, just above the
630 RPM neutral threshold): the thrust left is that of 650 RPM, or less by shifting in and out of
neutral. A boat that runs up the axis in a steady wind must cancel the wind's side force and yaw moment
with that thrust, crabbing into the wind. :func:`holdable_wind` finds the strongest steady wind, from a
given direction, for which such a steady run exists, from the same equations of motion the env and the
planner use (:func:`atls_gym.dynamics.forced_rhs`, :func:`atls_gym.propulsion.propulsion_forces`).

The steady run: heading ``psi`` (the crab angle), yaw rate 0, body velocities constant, the velocity over
ground along the axis (+x, toward the trailer) at a surge speed between the trailer's
``min_loading_speed`` and ``max_loading_speed``; the engines at the limit RPM with a duty ``d`` in [0, 1]
(the share of time in gear: the time-average of shifting between neutral and 650 RPM) and an azimuth
within ``BoatParams.azimuth_max``. Gusts come on top: a steady limit of W means a gust past W cannot be
held at all, however the planner steers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from atls_gym.backend import casadi_version
from atls_gym.dynamics import forced_rhs
from atls_gym.params import PREMIER_INTRIGUE, BoatParams
from atls_gym.propulsion import propulsion_forces
from atls_gym.trailer import TrailerParams
from atls_gym.wind import air_velocity

__all__ = ["SteadyRun", "holdable_wind"]

MAX_SEARCHED_WIND = 40.0
"""Upper end [m/s] of the search: beyond any wind the env accepts (30 m/s)."""


@dataclass(frozen=True)
class SteadyRun:
    """The strongest steady wind [m/s] from ``wind_from`` [rad, trailer frame, the direction it blows
    from; 0 blows down the ramp at the boat] for which the boat can run up the axis, and that run: crab
    angle ``psi`` [rad], body velocities ``u``, ``v`` [m/s], duty ``duty`` in [0, 1] at ``rpm`` [RPM] and
    azimuth ``alpha`` [rad]. ``wind_speed`` is :data:`MAX_SEARCHED_WIND` when the search found no limit."""

    wind_from: float
    wind_speed: float
    psi: float
    u: float
    v: float
    duty: float
    alpha: float
    rpm: float

    @property
    def state(self) -> np.ndarray:
        """The run's state ``[x, y, psi, u, v, r]`` at the origin."""
        return np.array([0.0, 0.0, self.psi, self.u, self.v, 0.0])


def holdable_wind(wind_from: float, *, params: BoatParams = PREMIER_INTRIGUE,
                  trailer: TrailerParams = TrailerParams(), max_crab: float = math.radians(30.0),
                  rpm: float | None = None) -> SteadyRun:
    """The strongest steady wind from ``wind_from`` [rad] the boat holds the axis against (see the module).

    :param max_crab: largest |crab angle| [rad] allowed (e.g. the rails' wedging limit, ~4 deg).
    :param rpm: engine speed in gear [RPM]; default the loading zone's limit ``trailer.zone_rpm_limit``.
    :raises ValueError: a non-finite direction, or ``max_crab`` outside (0, pi/2).
    """
    import casadi as ca

    if not math.isfinite(wind_from):
        raise ValueError(f"wind_from must be finite [rad], got {wind_from!r}")
    if not 0.0 < max_crab < 0.5 * math.pi:
        raise ValueError(f"max_crab must lie in (0, pi/2) [rad], got {max_crab!r}")
    rpm = trailer.zone_rpm_limit if rpm is None else float(rpm)
    props, rhs, air = (casadi_version(f) for f in (propulsion_forces, forced_rhs, air_velocity))
    best: SteadyRun | None = None
    starts = [(psi0, w0) for psi0 in (0.0, 0.5 * max_crab, -0.5 * max_crab, max_crab, -max_crab) for w0 in (1.0, 10.0)]
    for psi0, w0 in starts:   # several starts: the loads are not convex in the crab angle
        opti = ca.Opti()
        w, psi, u, v, duty, alpha = (opti.variable() for _ in range(6))
        tx, ty, tn = props(rpm, alpha, params)
        air_x, air_y = air(w, wind_from)
        xd, yd, _, du, dv, dr = rhs(0.0, 0.0, psi, u, v, 0.0, duty * tx, duty * ty, duty * tn, air_x, air_y,
                                    0.0, 0.0, params)
        opti.subject_to([du == 0, dv == 0, dr == 0, yd == 0,
                         opti.bounded(trailer.min_loading_speed, xd, trailer.max_loading_speed),
                         opti.bounded(0.0, duty, 1.0), opti.bounded(-params.azimuth_max, alpha, params.azimuth_max),
                         opti.bounded(-max_crab, psi, max_crab), opti.bounded(0.0, w, MAX_SEARCHED_WIND)])
        opti.minimize(-w)
        for var, value in ((w, w0), (psi, psi0), (u, 1.0), (v, 0.0), (duty, 0.5), (alpha, 0.0)):
            opti.set_initial(var, value)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "max_iter": 500})
        try:
            sol = opti.solve()
        except RuntimeError:   # this start found no steady run; another may
            continue
        run = SteadyRun(float(wind_from), *(float(sol.value(x)) for x in (w, psi, u, v, duty, alpha)), rpm)
        if best is None or run.wind_speed > best.wind_speed:
            best = run
    if best is None:
        raise RuntimeError(f"no steady run up the axis found for a wind from {math.degrees(wind_from):.1f} deg "
                           "even in calm air; the boat cannot reach min_loading_speed at this RPM")
    return best
