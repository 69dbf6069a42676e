"""Bailing mechanism (paper, section V-E): docking feasibility from a funnel, reverse when infeasible.

Feasibility ("simplified reachability"): the boat is modelled at a **fixed surge speed** U with a yaw
rate bounded by the **maximum yaw rate** r_max (both from the dynamics at the loading RPM limit, see
:func:`loading_capability`), so it follows curves of radius at least R = U / r_max. The wind's side force
is kept as a steady sideways drift; the **wind torque is neglected**, as the paper does, so a gust's
yawing moment does not make the set flicker. The feasible set is the funnel of bow poses from which a
forward manoeuvre arc - straight (at most 90 deg off the docking heading) - arc reaches the docking line,
aligned, before the bow enters the trailer: the along-track distance it needs shrinks like
2 sqrt(R |y|) with the lateral offset y, hence a funnel opening away from the trailer.

:func:`funnel_margin` returns the spare distance [m] (negative: infeasible). A :class:`SchmittTrigger`
with separate enter/leave thresholds and dwell times decides when to bail and when to retry, so a noisy
margin near the boundary cannot make the boat chatter between forward and reverse. While bailing the boat
reverses at a fixed RPM holding its heading (:func:`reverse_action`).

Frames: trailer frame (origin at the docking point of the bow, x up the ramp, y left, psi CCW).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from atls_gym.dynamics import body_acceleration, step
from atls_gym.params import BoatParams
from atls_gym.wind import wind_load

__all__ = ["LoadingCapability", "loading_capability", "steady_turn", "wind_drift", "crab_angle", "funnel_margin",
           "stopping_distance", "SchmittTrigger", "reverse_action"]

_PHI = np.linspace(-0.5 * math.pi + 1e-3, 0.5 * math.pi - 1e-3, 721)
# Straight-segment headings as fractions of the initial heading error: a heading just past the tolerance
# is aligned by a shallow S whose straight lies within |th0| of the axis, between two points of _PHI
# (0.25 deg apart); without these the funnel read such a boat, on the axis, as infeasible and bailed it.
_PHI_FRACTIONS = np.linspace(-1.0, 1.0, 80)


@dataclass(frozen=True)
class LoadingCapability:
    """Fixed surge speed U [m/s] and maximum yaw rate r_max [rad/s] at one RPM limit."""

    rpm: float
    surge: float
    yaw_rate: float

    @property
    def radius(self) -> float:
        """Smallest turning radius R = U / r_max [m]."""
        return self.surge / self.yaw_rate


def steady_turn(params: BoatParams, rpm: float, azimuth: float, seconds: float = 120.0) -> np.ndarray:
    """Body velocities ``(u, v, r)`` after ``seconds`` of constant RPM and azimuth from rest, no wind."""
    s = np.zeros(6)
    for _ in range(int(seconds / 0.5)):
        s = step(s, [rpm, azimuth], params, dt=0.5, substeps=5)
    return s[3:]


@functools.lru_cache(maxsize=32)
def loading_capability(params: BoatParams, rpm: float) -> LoadingCapability:
    """U = straight-line steady speed at ``rpm``; r_max = steady yaw rate at ``rpm`` and full azimuth."""
    u_straight = float(steady_turn(params, rpm, 0.0)[0])
    r_turn = abs(float(steady_turn(params, rpm, params.azimuth_max)[2]))
    if not (u_straight > 0 and r_turn > 0):
        raise ValueError(f"the boat neither moves nor turns at {rpm!r} RPM: check neutral_rpm and the limits")
    return LoadingCapability(rpm=float(rpm), surge=u_straight, yaw_rate=r_turn)


def wind_drift(params: BoatParams, surge: float, psi: float, wind_speed: float, wind_from: float) -> float:
    """Steady sideways drift [m/s, to port +] of the boat at surge ``surge`` on heading ``psi`` in the wind.

    The sway equation of :func:`atls_gym.dynamics.body_acceleration` with the wind force of
    :func:`atls_gym.wind.wind_load` and **no wind torque, no yaw rate** (the paper neglects the torque),
    solved for v_dot = 0 by bisection.
    """
    if wind_speed <= 0:
        return 0.0

    def v_dot(v: float) -> float:
        wx, wy, _ = wind_load(surge, v, psi, wind_speed, wind_from, params)
        return float(body_acceleration(surge, v, 0.0, 0.0, float(wy), 0.0, params)[1])

    lo, hi = -5.0, 5.0
    f_lo = v_dot(lo)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        f_mid = v_dot(mid)
        if (f_mid > 0) == (f_lo > 0):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def crab_angle(surge: float, drift: float, max_crab: float) -> tuple[float, float]:
    """``(crab, residual)``: the heading offset [rad] from the docking heading that cancels the sideways
    ``drift`` [m/s] at ``surge`` [m/s] (u sin(crab) + drift = 0), capped at ``max_crab``, and the drift
    [m/s] the capped crab leaves. A boat holding the crab keeps its track on the docking line, so the
    funnel measures its heading from the crab, not from the docking heading.
    """
    if surge <= 0 or max_crab <= 0:
        return 0.0, drift
    crab = math.asin(max(-math.sin(max_crab), min(math.sin(max_crab), -drift / surge)))
    return crab, drift + surge * math.sin(crab)


@functools.lru_cache(maxsize=32)
def stopping_distance(params: BoatParams, surge: float, rpm: float, dt: float = 0.1) -> float:
    """Distance [m] a boat at ``surge`` [m/s] with the engine at ``+|rpm|`` travels after a reverse command
    of ``-|rpm|`` (through the engine lag) until it is down to 0.2 m/s; no wind. A bail begun closer to the
    rails than this ends on them anyway."""
    s = np.array([0.0, 0.0, 0.0, surge, 0.0, 0.0])
    n = abs(rpm)
    for _ in range(int(60.0 / dt)):
        if s[3] <= 0.2:
            break
        n += (-abs(rpm) - n) * dt / params.rpm_time_constant
        s = step(s, [n, 0.0], params, dt=dt)
    return float(s[0])


def funnel_margin(bow_x: float, bow_y: float, psi: float, *, radius: float, surge: float,
                  drift: float = 0.0, entry_x: float = -7.0, lateral_tolerance: float = 0.2,
                  heading_tolerance: float = math.radians(2.0), psi_d: float = 0.0) -> float:
    """Spare along-track distance [m] of the cheapest aligning manoeuvre; < 0 means docking infeasible.

    :param bow_x, bow_y: bow position [m], trailer frame.
    :param psi: heading [rad] (any branch); relative to the docking heading ``psi_d``.
    :param radius: smallest turning radius R = U / r_max [m].
    :param surge: the fixed surge speed U [m/s] (drift per metre travelled is drift / U).
    :param drift: steady sideways drift [m/s, + to the left of the docking line] from the wind force.
    :param entry_x: x [m] by which the bow must be aligned (the back end of the trailer's rails).
    :param lateral_tolerance: |y| [m] that counts as aligned.
    :param heading_tolerance: |heading error| [rad] that counts as aligned: a boat aligned within both
        tolerances needs no manoeuvre, so its margin is the distance left to the entry (>= 0 before it).

    The manoeuvre: an arc from the heading to phi (|phi| < 90 deg), a straight at phi, an arc back to the
    docking heading, all at radius R, with the drift accumulated over the manoeuvre's time. Its
    along-track length X(phi) is minimised over phi; the margin is ``(entry_x - bow_x) - min X``.
    """
    th0 = math.atan2(math.sin(psi - psi_d), math.cos(psi - psi_d))
    # Rotate into the docking frame (psi_d = 0 in the default trailer frame).
    c, s = math.cos(psi_d), math.sin(psi_d)
    y0 = -s * bow_x + c * bow_y
    x0 = c * bow_x + s * bow_y
    available = (c * entry_x) - x0 if psi_d == 0.0 else entry_x - x0
    y_eff = math.copysign(max(abs(y0) - lateral_tolerance, 0.0), y0)
    th0 = math.copysign(max(abs(th0) - heading_tolerance, 0.0), th0)
    if y_eff == 0.0 and th0 == 0.0:
        return available
    phi = np.concatenate((_PHI, th0 * _PHI_FRACTIONS))
    R = radius
    w = drift / surge
    s1 = np.sign(phi - th0)
    s2 = np.sign(-phi)
    l1 = R * np.abs(phi - th0)
    l2 = R * np.abs(phi)
    dx1 = s1 * R * (np.sin(phi) - math.sin(th0))
    dy1 = s1 * R * (math.cos(th0) - np.cos(phi))
    dx2 = -s2 * R * np.sin(phi)
    dy2 = s2 * R * (np.cos(phi) - 1.0)
    denom = np.sin(phi) + w
    with np.errstate(divide="ignore", invalid="ignore"):
        straight = -(y_eff + dy1 + dy2 + w * (l1 + l2)) / denom
    ok = np.isfinite(straight) & (straight >= -1e-9)
    if not np.any(ok):
        return -math.inf
    x_req = dx1 + dx2 + np.maximum(straight, 0.0) * np.cos(phi)
    return float(available - np.min(x_req[ok]))


class SchmittTrigger:
    """Hysteresis switch: on when the input stays below ``enter_below`` for ``enter_dwell`` updates, off
    when it stays above ``exit_above`` for ``exit_dwell`` updates (``exit_above >= enter_below``).
    """

    def __init__(self, enter_below: float, exit_above: float, enter_dwell: int = 1, exit_dwell: int = 1) -> None:
        if not exit_above >= enter_below:
            raise ValueError(f"SchmittTrigger needs exit_above >= enter_below, got {exit_above!r} < {enter_below!r}")
        if enter_dwell < 1 or exit_dwell < 1:
            raise ValueError(f"SchmittTrigger dwell times must be >= 1 update, got {enter_dwell!r}, {exit_dwell!r}")
        self.enter_below, self.exit_above = float(enter_below), float(exit_above)
        self.enter_dwell, self.exit_dwell = int(enter_dwell), int(exit_dwell)
        self.reset()

    def reset(self) -> None:
        self.on = False
        self._count = 0

    def update(self, value: float) -> bool:
        """Feed one value; returns the state after it (True = on)."""
        if not self.on:
            self._count = self._count + 1 if value < self.enter_below else 0
            if self._count >= self.enter_dwell:
                self.on, self._count = True, 0
        else:
            self._count = self._count + 1 if value > self.exit_above else 0
            if self._count >= self.exit_dwell:
                self.on, self._count = False, 0
        return self.on


def reverse_action(psi: float, psi_hold: float, r: float, rpm: float, params: BoatParams,
                   k_psi: float = 2.0, k_r: float = 4.0) -> tuple[float, float]:
    """Bail command ``(RPM, azimuth rad)``: fixed reverse ``rpm`` (< 0), azimuth holding ``psi_hold``.

    In reverse the thrust is negative, so a positive azimuth yaws the boat counter-clockwise (see
    :mod:`atls_gym.propulsion`); the heading error and yaw rate are fed back with that sign.
    """
    err = math.atan2(math.sin(psi - psi_hold), math.cos(psi - psi_hold))
    alpha = -(k_psi * err + k_r * r)
    return float(rpm), float(np.clip(alpha, -params.azimuth_max, params.azimuth_max))
