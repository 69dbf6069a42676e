"""Twin-outboard propulsion: propeller thrust with neutral gear, thrust allocation, actuator dynamics.

Model functions (see :mod:`atls_gym.backend`): they run on numpy arrays, CasADi symbols and under numba.
Engine speed ``n_rpm`` is the engine RPM the helm shows, negative in reverse gear; ``alpha`` [rad] is the
azimuth of both engines (steered together), positive turning the thrust to port, which yaws the boat to
starboard (clockwise seen from above) when going ahead.
"""

from __future__ import annotations

from typing import Any

from .backend import cos, exp, fabs, fmax, fmin, model_function, select, sin, tanh

__all__ = ["propeller_thrust", "propulsion_forces", "actuator_step"]


@model_function
def propeller_thrust(n_rpm: Any, p: Any, neutral_blend_rpm: float = 0.0) -> Any:
    """Thrust of one outboard [N] at engine speed ``n_rpm`` [RPM]: F = rho K_T D^4 |n| n (paper, eq. for F).

    ``n`` in the law is the propeller speed in rev/s (K_T is dimensionless): n = n_rpm / 60 / gear_ratio.
    Below ``p.neutral_rpm`` in magnitude the gear is in neutral and the thrust is zero (paper, V-C).
    ``neutral_blend_rpm > 0`` replaces that step by a smooth gate of that width, for gradient-based
    planners; the environment always uses the step.
    """
    n = n_rpm / (60.0 * p.gear_ratio)
    force = p.rho * p.KT * p.prop_diameter ** 4 * fabs(n) * n
    if neutral_blend_rpm > 0.0:
        return force * 0.5 * (1.0 + tanh((fabs(n_rpm) - p.neutral_rpm) / neutral_blend_rpm))
    return select(fabs(n_rpm) < p.neutral_rpm, 0.0, force)


@model_function
def propulsion_forces(n_rpm: Any, alpha: Any, p: Any, neutral_blend_rpm: float = 0.0) -> tuple[Any, Any, Any]:
    """tau_prop = (tau_X [N], tau_Y [N], tau_N [N m]) in the body frame (x forward, y to port, N CCW).

    The paper's allocation for engines 1 (port, y = +L_y) and 2 (starboard, y = -L_y), both at ``L_x``
    aft of the CG. Fixed typo: the paper writes tau_Y = F sin(a1) + F sin(a1); the second term is
    F sin(a2). Both engines run at the same speed and azimuth (the paper's assumption), a1 = a2 = alpha.
    """
    force = propeller_thrust(n_rpm, p, neutral_blend_rpm)
    a1 = alpha
    a2 = alpha
    tau_x = force * cos(a1) + force * cos(a2)
    tau_y = force * sin(a1) + force * sin(a2)
    tau_n = (force * (-p.lever_x * sin(a1) - p.lever_y * cos(a1))
             + force * (-p.lever_x * sin(a2) + p.lever_y * cos(a2)))
    return tau_x, tau_y, tau_n


@model_function
def actuator_step(rpm: Any, alpha: Any, rpm_cmd: Any, alpha_cmd: Any, dt: float, p: Any) -> tuple[Any, Any]:
    """Advance the engines by ``dt`` [s] toward the commands: (engine RPM, azimuth rad).

    Engine speed follows a first-order lag with time constant ``p.rpm_time_constant`` (exact over dt);
    the azimuth moves toward its command at most ``p.azimuth_rate`` [rad/s]. Commands are assumed already
    within the limits. The paper's planner ignores both (a sim-to-real gap users can study).
    """
    k = 1.0 - exp(-dt / p.rpm_time_constant)
    max_turn = p.azimuth_rate * dt
    return rpm + k * (rpm_cmd - rpm), alpha + fmin(fmax(alpha_cmd - alpha, -max_turn), max_turn)
