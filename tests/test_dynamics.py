"""Dynamics against the paper's equations (section II-C), on every backend."""

import math

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from atls_gym.backend import casadi_version, numba_version
from atls_gym.dynamics import body_acceleration, rk4_step, state_derivative, step
from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.propulsion import actuator_step, propeller_thrust, propulsion_forces


def thrust_per_engine(rpm):
    n = rpm / 60.0 / P.gear_ratio
    return P.rho * P.KT * P.prop_diameter ** 4 * abs(n) * n


def paper_matrices(nu):
    u, v, r = nu
    M = np.array([[P.m11, 0, 0], [0, P.m22, P.m23], [0, P.m32, P.m33]])
    c13, c23 = -P.m22 * v - P.m23 * r, P.m11 * u
    C = np.array([[0, 0, c13], [0, 0, c23], [-c13, -c23, 0]])
    D = np.array([[-P.Xu - P.Xuu * abs(u), 0, 0],
                  [0, -P.Yv - P.Yvv * abs(v), -P.Yr],
                  [0, -P.Nv - P.Nvv * abs(v), -P.Nr - P.Nrr * abs(r)]])
    return M, C, D


@pytest.mark.parametrize("nu,tau", [((1.2, 0.3, -0.05), (800.0, -50.0, 300.0)), ((-0.7, -0.2, 0.2), (-300, 40, -900))])
def test_body_acceleration_is_paper_mcd(nu, tau):
    M, C, D = paper_matrices(nu)
    expected = np.linalg.solve(M, np.array(tau) - C @ nu - D @ nu)
    assert np.allclose(body_acceleration(*nu, *tau, P), expected, rtol=1e-12)


def _steady_surge(params, rpm):
    s = np.zeros(6)
    for _ in range(1200):  # 120 s, > 15 surge time constants
        s = step(s, [rpm, 0.0], params, dt=0.1)
    assert abs(s[4]) < 1e-12 and abs(s[5]) < 1e-12 and abs(s[1]) < 1e-9
    return s[3]


@pytest.mark.parametrize("rpm", [650.0, 1200.0, 2000.0, -1500.0])
def test_steady_surge_solves_the_damping_equation(rpm):
    tau_x = 2 * thrust_per_engine(rpm)
    # The paper's surge equation alone: X_u u + X_|u|u |u| u = -tau_X (air drag made negligible).
    u_star = brentq(lambda u: P.Xu * u + P.Xuu * abs(u) * u + tau_x, -10, 10)
    assert _steady_surge(P.replace(rho_air=1e-12), rpm) == pytest.approx(u_star, rel=1e-6)
    # With air, the boat's own headwind adds Blendermann's X load, a few newtons.
    from atls_gym.wind import wind_load
    u_air = brentq(lambda u: P.Xu * u + P.Xuu * abs(u) * u + tau_x + wind_load(u, 0.0, 0.0, 0.0, 0.0, P)[0], -10, 10)
    assert _steady_surge(P, rpm) == pytest.approx(u_air, rel=1e-6)
    assert abs(u_air) < abs(u_star) and abs(u_air - u_star) < 0.01 * abs(u_star)
    # 650 RPM gives the paper's 'approx. 1 m/s' loading speed (DESIGN.md's gear-ratio choice)
    assert brentq(lambda u: P.Xu * u + P.Xuu * u * u + 2 * thrust_per_engine(650), 0, 5) == pytest.approx(1.30, abs=0.01)


def test_zero_thrust_decays():
    s = np.array([0, 0, 0, 2.0, 0.5, 0.2])
    speeds = []
    for _ in range(600):
        s = step(s, [0.0, 0.0], P)
        speeds.append(np.abs(s[3:]).sum())
    assert np.all(np.diff(speeds) <= 1e-12)
    assert abs(s[4]) < 1e-9 and abs(s[5]) < 1e-9          # sway and yaw die out within a minute


def test_coasting_surge_follows_the_analytic_solution():
    # m11 du/dt = X_u u + X_|u|u u^2 for u > 0 integrates to u(t) = a u0 e^(-at/m) / (a + b u0 (1 - e^(-at/m))).
    a, b, m, u0, t = -P.Xu, -P.Xuu, P.m11, 2.0, 60.0
    s = np.array([0, 0, 0, u0, 0, 0])
    quiet = P.replace(rho_air=1e-12)
    for _ in range(600):
        s = step(s, [0.0, 0.0], quiet)
    e = math.exp(-a * t / m)
    assert s[3] == pytest.approx(a * u0 * e / (a + b * u0 * (1 - e)), rel=1e-7)


def test_neutral_gear_below_630_rpm():
    assert propeller_thrust(629.9, P) == 0.0 and propeller_thrust(-629.9, P) == 0.0
    assert propeller_thrust(630.0, P) == pytest.approx(thrust_per_engine(630.0))
    assert propeller_thrust(-700.0, P) == pytest.approx(thrust_per_engine(-700.0))
    assert thrust_per_engine(-700.0) < 0
    smooth = propeller_thrust(np.array([500.0, 630.0, 800.0]), P, neutral_blend_rpm=20.0)
    assert smooth[0] < 1e-3 * thrust_per_engine(500) and smooth[1] == pytest.approx(0.5 * thrust_per_engine(630))


def test_thrust_allocation_typo_fixed():
    a = math.radians(20)
    tx, ty, tn = propulsion_forces(1500.0, a, P)
    f = thrust_per_engine(1500.0)
    assert tx == pytest.approx(2 * f * math.cos(a))
    assert ty == pytest.approx(2 * f * math.sin(a))       # F sin(a1) + F sin(a2), a1 = a2
    assert tn == pytest.approx(-2 * f * P.lever_x * math.sin(a))  # lever_y terms cancel
    # positive azimuth ahead turns the boat clockwise (starboard)
    assert tn < 0


def test_port_starboard_mirror_symmetry():
    rng = np.random.default_rng(0)
    mirror = np.array([1, -1, -1, 1, -1, -1])
    for _ in range(20):
        s = rng.normal(size=6) * [10, 10, 1, 2, 0.5, 0.2]
        c = np.array([rng.uniform(-2000, 2000), rng.uniform(-0.6, 0.6)])
        wind = (rng.uniform(0, 10), rng.uniform(-math.pi, math.pi))
        d = state_derivative(s, c, P, wind)
        dm = state_derivative(s * mirror, c * [1, -1], P, (wind[0], -wind[1]))
        assert np.allclose(dm, d * mirror, atol=1e-9)


def test_batched_numpy_matches_single():
    rng = np.random.default_rng(1)
    S = rng.normal(size=(4, 3, 6))
    C = np.stack([rng.uniform(-2000, 2000, (4, 3)), rng.uniform(-0.6, 0.6, (4, 3))], axis=-1)
    W = rng.uniform(0, 10, (4, 3))
    batched = state_derivative(S, C, P, (W, 0.3))
    for i in range(4):
        for j in range(3):
            assert np.allclose(batched[i, j], state_derivative(S[i, j], C[i, j], P, (W[i, j], 0.3)))


@pytest.mark.parametrize("sym", [ca.SX, ca.MX])
def test_casadi_matches_numpy(sym):
    s, c, w = sym.sym("s", 6), sym.sym("c", 2), sym.sym("w", 2)
    f = ca.Function("f", [s, c, w], [state_derivative(s, c, P, (w[0], w[1]), (0.2, 1.0))])
    g = ca.Function("g", [s, c, w], [step(s, c, P, (w[0], w[1]), dt=0.1, substeps=2)])
    rng = np.random.default_rng(2)
    for _ in range(5):
        x, u, wv = rng.normal(size=6), np.array([rng.uniform(700, 2000), 0.3]), np.array([6.0, 2.0])
        assert np.allclose(np.asarray(f(x, u, wv)).ravel(), state_derivative(x, u, P, wv, (0.2, 1.0)), rtol=1e-10)
        assert np.allclose(np.asarray(g(x, u, wv)).ravel(), step(x, u, P, wv, dt=0.1, substeps=2), rtol=1e-10)


def test_casadi_gradients_finite_at_rest_in_calm():
    s, c = ca.SX.sym("s", 6), ca.SX.sym("c", 2)
    jac = ca.Function("j", [s, c], [ca.jacobian(state_derivative(s, c, P, (0.0, 0.0), neutral_blend_rpm=30.0),
                                                ca.vertcat(s, c))])
    assert np.all(np.isfinite(np.asarray(jac(np.zeros(6), np.zeros(2)))))


def test_numba_matches_numpy():
    from atls_gym.sensors import SensorParams
    from atls_gym.simulator import BoatSimulator
    from atls_gym.trailer import TrailerParams
    fast = numba_version(rk4_step)
    # the settings record the env kernels pass (one record type per dispatcher: see backend.numba_version)
    cfg = BoatSimulator(1, P, TrailerParams(), SensorParams()).cfg
    args = (1.0, -2.0, 0.3, 1.5, 0.2, -0.05, 1800.0, 0.2, 7.0, -1.0, 0.1, 0.05, 0.05)
    expected = rk4_step(*args, P)
    got = fast(*args, cfg[0], 0.0)
    assert np.allclose(got, [float(e) for e in expected], rtol=1e-12)


def test_rk4_is_fourth_order():
    # From a steady turn, so that no |v|, |r| or bow/stern switch is crossed (those kinks cap the order).
    c, w = np.array([1500.0, 0.3]), (6.0, 2.0)
    s0 = step(np.array([0, 0, 0, 1.0, 0.0, 0.0]), c, P, w, dt=60.0, substeps=600)
    ref = step(s0, c, P, w, dt=1.0, substeps=256)
    e1 = np.abs(step(s0, c, P, w, dt=1.0, substeps=4) - ref).max()
    e2 = np.abs(step(s0, c, P, w, dt=1.0, substeps=8) - ref).max()
    assert 10 < e1 / e2 < 22          # ~16 for a 4th-order method
    e1 = np.abs(step(s0, c, P, w, dt=1.0, substeps=4, method="euler") - ref).max()
    e2 = np.abs(step(s0, c, P, w, dt=1.0, substeps=8, method="euler") - ref).max()
    assert 1.6 < e1 / e2 < 2.4       # ~2 for Euler


def test_current_moves_the_boat_over_ground():
    s = step(np.zeros(6), [0.0, 0.0], P.replace(rho_air=1e-12), current=(0.5, math.pi / 2), dt=1.0, substeps=10)
    assert s[1] == pytest.approx(0.5, rel=1e-6) and abs(s[0]) < 1e-9 and abs(s[3]) < 1e-9


def test_actuator_lag_and_rate_limit():
    rpm, alpha = 0.0, 0.0
    for _ in range(6):   # one time constant in 0.1 s steps
        rpm, alpha = actuator_step(rpm, alpha, 1000.0, 0.5, 0.1, P)
    assert rpm == pytest.approx(1000.0 * (1 - math.exp(-1.0)))
    assert alpha == pytest.approx(min(0.5, 6 * 0.1 * P.azimuth_rate))


@pytest.mark.parametrize("kwargs,match", [
    (dict(state=np.zeros(5), control=np.zeros(2)), "state"),
    (dict(state=np.zeros(6), control=np.zeros(3)), "control"),
    (dict(state=np.zeros(6), control=np.zeros(2), wind=3.0), "wind"),
])
def test_bad_shapes_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        state_derivative(**kwargs)


def test_bad_step_arguments():
    with pytest.raises(ValueError, match="method"):
        step(np.zeros(6), np.zeros(2), method="rk45")
    with pytest.raises(ValueError, match="substeps"):
        step(np.zeros(6), np.zeros(2), substeps=0)


def test_casadi_version_is_cached_and_rejects_plain_functions():
    from atls_gym.dynamics import rhs
    assert casadi_version(rhs) is casadi_version(rhs)
    with pytest.raises(TypeError):
        casadi_version(math.sin)
