"""Fossen 3-DOF equations of motion of the boat (paper, section II-C), written once for every user.

State ``s = [x, y, psi, u, v, r]``: position [m] and heading [rad] of the CG in the **trailer frame**
(origin at the docking point, x along the docking heading up the ramp, y to the left, psi CCW from x),
and body velocities surge u [m/s], sway v [m/s] (positive to port), yaw rate r [rad/s] (CCW). With a
current, u and v are through the water (Fossen's relative velocity); the position moves with the current.
Control ``c = [n, alpha]``: engine speed [RPM, negative in reverse] and azimuth of both engines [rad].

    eta_dot = R(psi) nu (+ current),        M nu_dot + C(nu) nu + D(nu) nu = tau_prop + tau_wind

with M, C(v), D(v) exactly as the paper gives them (Table I in :mod:`atls_gym.params`). Fixed typo: the
paper writes eta = [x y r]; it is [x y psi].

:func:`state_derivative` and :func:`step` evaluate on numpy arrays with any leading batch axes and on
CasADi ``SX``/``MX`` symbols; the planner, system identification and both environments all call these
equations (the environments through the numba copy of :func:`rk4_step`).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from .backend import casadi_version, cos, fabs, model_function, sin
from .params import PREMIER_INTRIGUE, BoatParams
from .propulsion import propulsion_forces
from .wind import air_velocity, wind_load_relative

__all__ = ["state_derivative", "step", "body_acceleration", "rhs", "forced_rhs", "rk4_step", "euler_step",
           "INTEGRATORS", "integrator_step", "STATE_NAMES", "CONTROL_NAMES"]

STATE_NAMES = ("x", "y", "psi", "u", "v", "r")
CONTROL_NAMES = ("n_rpm", "alpha")


@model_function
def body_acceleration(u: Any, v: Any, r: Any, tau_x: Any, tau_y: Any, tau_n: Any, p: Any) -> tuple[Any, Any, Any]:
    """nu_dot = M^-1 (tau - C(nu) nu - D(nu) nu) with the paper's M, C and D; returns (u_dot, v_dot, r_dot)."""
    c13 = -p.m22 * v - p.m23 * r
    c23 = p.m11 * u
    d11 = -p.Xu - p.Xuu * fabs(u)
    d22 = -p.Yv - p.Yvv * fabs(v)
    d23 = -p.Yr
    d32 = -p.Nv - p.Nvv * fabs(v)
    d33 = -p.Nr - p.Nrr * fabs(r)
    f1 = tau_x - c13 * r - d11 * u
    f2 = tau_y - c23 * r - (d22 * v + d23 * r)
    f3 = tau_n + c13 * u + c23 * v - (d32 * v + d33 * r)
    det = p.m22 * p.m33 - p.m23 * p.m32
    return f1 / p.m11, (p.m33 * f2 - p.m23 * f3) / det, (p.m22 * f3 - p.m32 * f2) / det


@model_function
def forced_rhs(x: Any, y: Any, psi: Any, u: Any, v: Any, r: Any, tau_x: Any, tau_y: Any, tau_n: Any,
               air_x: Any, air_y: Any, current_x: Any, current_y: Any, p: Any) -> tuple[Any, Any, Any, Any, Any, Any]:
    """ds/dt given the propulsion forces ``tau_*`` (body frame, N and N m), the air velocity ``air_*`` and
    the current velocity ``current_*`` [m/s], both in the trailer frame. The integrators hold forces,
    air and current over a step, so they are computed once per step rather than once per stage.
    """
    c = cos(psi)
    s = sin(psi)
    # The wind acts on the motion through the air: over ground (through water + current) minus the air's.
    ax = u + c * (current_x - air_x) + s * (current_y - air_y)
    ay = v - s * (current_x - air_x) + c * (current_y - air_y)
    wx, wy, wn = wind_load_relative(ax, ay, p)
    du, dv, dr = body_acceleration(u, v, r, tau_x + wx, tau_y + wy, tau_n + wn, p)
    return u * c - v * s + current_x, u * s + v * c + current_y, r, du, dv, dr


@model_function
def rhs(x: Any, y: Any, psi: Any, u: Any, v: Any, r: Any, n_rpm: Any, alpha: Any,
        wind_speed: Any, wind_from: Any, current_x: Any, current_y: Any, p: Any,
        neutral_blend_rpm: float = 0.0) -> tuple[Any, Any, Any, Any, Any, Any]:
    """ds/dt by components; ``current_x, current_y`` [m/s] is the current velocity in the trailer frame."""
    tx, ty, tn = propulsion_forces(n_rpm, alpha, p, neutral_blend_rpm)
    air_x, air_y = air_velocity(wind_speed, wind_from)
    return forced_rhs(x, y, psi, u, v, r, tx, ty, tn, air_x, air_y, current_x, current_y, p)


@model_function
def euler_step(x: Any, y: Any, psi: Any, u: Any, v: Any, r: Any, n_rpm: Any, alpha: Any,
               wind_speed: Any, wind_from: Any, current_x: Any, current_y: Any, h: float, p: Any,
               neutral_blend_rpm: float = 0.0) -> tuple[Any, Any, Any, Any, Any, Any]:
    """One explicit Euler step of length ``h`` [s] (the paper's planner discretisation)."""
    k = rhs(x, y, psi, u, v, r, n_rpm, alpha, wind_speed, wind_from, current_x, current_y, p,
            neutral_blend_rpm)
    return (x + h * k[0], y + h * k[1], psi + h * k[2], u + h * k[3], v + h * k[4], r + h * k[5])


@model_function
def rk4_step(x: Any, y: Any, psi: Any, u: Any, v: Any, r: Any, n_rpm: Any, alpha: Any,
             wind_speed: Any, wind_from: Any, current_x: Any, current_y: Any, h: float, p: Any,
             neutral_blend_rpm: float = 0.0) -> tuple[Any, Any, Any, Any, Any, Any]:
    """One classical Runge-Kutta step of length ``h`` [s], control, wind and current held."""
    tx, ty, tn = propulsion_forces(n_rpm, alpha, p, neutral_blend_rpm)
    air_x, air_y = air_velocity(wind_speed, wind_from)
    a = (tx, ty, tn, air_x, air_y, current_x, current_y, p)
    k1 = forced_rhs(x, y, psi, u, v, r, *a)
    g = 0.5 * h
    k2 = forced_rhs(x + g * k1[0], y + g * k1[1], psi + g * k1[2], u + g * k1[3], v + g * k1[4], r + g * k1[5], *a)
    k3 = forced_rhs(x + g * k2[0], y + g * k2[1], psi + g * k2[2], u + g * k2[3], v + g * k2[4], r + g * k2[5], *a)
    k4 = forced_rhs(x + h * k3[0], y + h * k3[1], psi + h * k3[2], u + h * k3[3], v + h * k3[4], r + h * k3[5], *a)
    w = h / 6.0
    return (x + w * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            y + w * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            psi + w * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
            u + w * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
            v + w * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
            r + w * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]))


INTEGRATORS: dict[str, Callable[..., tuple[Any, ...]]] = {"rk4": rk4_step, "euler": euler_step}
"""The integrators by name: the env's (``integrator=``), the simulator kernel's and the planner's
(``MPCConfig.integrator``) choice. :func:`integrator_step` is the one place a name is checked."""


def integrator_step(name: str, what: str = "integrator") -> Callable[..., tuple[Any, ...]]:
    """The step function of the integrator ``name`` (:data:`INTEGRATORS`).

    :raises ValueError: an unknown name, as ``"<what> must be one of 'rk4', 'euler', got ..."``.
    """
    if not isinstance(name, str) or name not in INTEGRATORS:
        raise ValueError(f"{what} must be one of {', '.join(map(repr, INTEGRATORS))}, got {name!r}")
    return INTEGRATORS[name]


# ---------------------------------------------------------------------------------------------- public
def _is_casadi(*values: Any) -> bool:
    for value in values:
        module = type(value).__module__
        if module.startswith("casadi"):
            return True
        if isinstance(value, (tuple, list)) and _is_casadi(*value):
            return True
    return False


def _current_xy(current: Sequence[Any], casadi: bool) -> tuple[Any, Any]:
    speed, set_angle = current
    if casadi:
        import casadi as ca

        return speed * ca.cos(set_angle), speed * ca.sin(set_angle)
    speed = np.asarray(speed, dtype=float)
    set_angle = np.asarray(set_angle, dtype=float)
    return speed * np.cos(set_angle), speed * np.sin(set_angle)


def _pair(value: Any, name: str) -> tuple[Any, Any]:
    try:
        a, b = value
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (speed, angle), got {value!r}") from None
    return a, b


def _numpy_args(state: Any, control: Any) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(state, dtype=float)
    c = np.asarray(control, dtype=float)
    if s.ndim < 1 or s.shape[-1] != 6:
        raise ValueError(f"state must have shape (..., 6) = [x, y, psi, u, v, r], got shape {s.shape}")
    if c.ndim < 1 or c.shape[-1] != 2:
        raise ValueError(f"control must have shape (..., 2) = [n_rpm, alpha], got shape {c.shape}")
    return s, c


def _components(state: Any, control: Any, casadi: bool) -> tuple[list[Any], list[Any]]:
    if casadi:
        if state.shape != (6, 1) or control.shape != (2, 1):
            raise ValueError(f"CasADi state must be 6x1 and control 2x1, got {state.shape} and {control.shape}")
        return [state[i] for i in range(6)], [control[i] for i in range(2)]
    return [state[..., i] for i in range(6)], [control[..., i] for i in range(2)]


def _stack(parts: Sequence[Any], casadi: bool) -> Any:
    if casadi:
        import casadi as ca

        return ca.vertcat(*parts)
    return np.stack(np.broadcast_arrays(*parts), axis=-1)


def state_derivative(state: Any, control: Any, params: BoatParams = PREMIER_INTRIGUE,
                     wind: Sequence[Any] = (0.0, 0.0), current: Sequence[Any] = (0.0, 0.0),
                     *, neutral_blend_rpm: float = 0.0) -> Any:
    """ds/dt of the boat for ``state = [x, y, psi, u, v, r]`` and ``control = [n_rpm, alpha]``.

    :param state: trailer-frame pose [m, m, rad] and body velocities [m/s, m/s, rad/s]; numpy shape
        ``(..., 6)`` or a CasADi 6x1 symbol/matrix.
    :param control: engine speed [RPM] (negative = reverse; neutral below ``params.neutral_rpm``) and
        azimuth [rad]; shape ``(..., 2)`` or CasADi 2x1.
    :param params: the boat (:class:`~atls_gym.params.BoatParams`).
    :param wind: true wind ``(speed m/s, from_angle rad)``, trailer frame, direction it blows from; each
        entry may be a scalar, an array broadcasting against the batch axes, or a CasADi expression.
    :param current: ``(speed m/s, set_angle rad)``, direction it flows toward; default none.
    :param neutral_blend_rpm: smooth the neutral-gear step over this many RPM (planners); 0 = exact step.
    :returns: ds/dt with the broadcast batch shape ``(..., 6)`` (numpy) or a 6x1 CasADi expression.
    """
    wind = _pair(wind, "wind")
    current = _pair(current, "current")
    casadi = _is_casadi(state, control, wind, current)
    if not casadi:
        state, control = _numpy_args(state, control)
    xs, us = _components(state, control, casadi)
    cx, cy = _current_xy(current, casadi)
    fn = casadi_version(rhs) if casadi else rhs
    return _stack(fn(*xs, *us, wind[0], wind[1], cx, cy, params, neutral_blend_rpm), casadi)


def step(state: Any, control: Any, params: BoatParams = PREMIER_INTRIGUE, wind: Sequence[Any] = (0.0, 0.0),
         current: Sequence[Any] = (0.0, 0.0), *, dt: float = 0.1, substeps: int = 1, method: str = "rk4",
         neutral_blend_rpm: float = 0.0) -> Any:
    """The state after ``dt`` [s] with control, wind and current held, integrated in ``substeps`` steps.

    ``method`` is ``"rk4"`` (default) or ``"euler"``. Same arguments and backends as
    :func:`state_derivative`.
    """
    integrator = integrator_step(method, "method")
    if not (isinstance(substeps, int) and substeps >= 1):
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    wind = _pair(wind, "wind")
    current = _pair(current, "current")
    casadi = _is_casadi(state, control, wind, current)
    if not casadi:
        state, control = _numpy_args(state, control)
    xs, us = _components(state, control, casadi)
    cx, cy = _current_xy(current, casadi)
    fn = casadi_version(integrator) if casadi else integrator
    h = dt / substeps
    for _ in range(substeps):
        xs = list(fn(*xs, *us, wind[0], wind[1], cx, cy, h, params, neutral_blend_rpm))
    return _stack(xs, casadi)
