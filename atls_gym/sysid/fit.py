"""Identify the hydrodynamic coefficients of Table I from maneuver logs (paper, section II-C).

The model inverted is exactly :func:`atls_gym.dynamics.body_acceleration`,

    M nu_dot + C(nu) nu + D(nu) nu = tau_prop + tau_wind,

which is linear in the 14 coefficients theta = (m11, m22, m23, m32, m33, X_u, X_|u|u, Y_v, Y_|v|v, Y_r,
N_v, N_|v|v, N_r, N_|r|r): ``Phi(nu, nu_dot) theta = tau`` with :func:`regressor` (a test checks it
against the model's forces). The propulsion forces (K_T from the paper's open-water test, lever arms,
neutral gear: :func:`atls_gym.propulsion.propulsion_forces`) and the wind load computed from the
measured true wind (:func:`atls_gym.wind.wind_load`) are known and form the right-hand side.

Procedure, following the paper: surge is decoupled from sway/yaw and the damping is fitted to
steady-state data by least squares with the pseudo-inverse; the inertia is then fitted to the transients
with the damping fixed; the two alternate until they agree (the steady sway/yaw equations contain the
Coriolis terms m11 u r, (m11 - m22) u v and m23 u r, so the damping needs the inertia).

1. X_u, X_|u|u from steady straight runs (v = r = 0: the surge equation alone);
2. Y_v, Y_|v|v, Y_r and N_v, N_|v|v, N_r, N_|r|r from steady turns;
3. m11, m22, m23, m32, m33 from everything that is not steady, all three equations stacked.

Signals are filtered consistently rather than differentiated naively: nu_dot is the Savitzky-Golay
derivative of the logged velocities (a least-squares slope over ``window`` seconds), and every other
term of the equation is smoothed with the *exact* kernel that this derivative applies to the true
nu_dot (summation by parts). The filtered equation then holds without lag or distortion, so transients
as fast as the yaw response (~0.5 s) keep their information even with a 4 s window that averages the
sensor noise down. Standard errors come from the least-squares covariance with a Newey-West
(heteroscedasticity and autocorrelation consistent) middle term, since filtered residuals are
correlated over the window.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.ndimage import correlate1d
from scipy.signal import savgol_coeffs

from ..params import PREMIER_INTRIGUE, BoatParams
from ..propulsion import propulsion_forces
from ..wind import wind_load
from .log_format import ManeuverLog, atomic_write_text

__all__ = ["PARAM_NAMES", "INERTIA", "SURGE_DAMPING", "SWAY_YAW_DAMPING", "regressor", "FitOptions",
           "Coefficient", "FitResult", "fit_logs", "write_boat_toml", "format_report"]

PARAM_NAMES = ("m11", "m22", "m23", "m32", "m33", "Xu", "Xuu", "Yv", "Yvv", "Yr", "Nv", "Nvv", "Nr", "Nrr")
"""The identified coefficients (``BoatParams`` field names), the column order of :func:`regressor`."""
INERTIA = PARAM_NAMES[:5]
SURGE_DAMPING = ("Xu", "Xuu")
SWAY_YAW_DAMPING = ("Yv", "Yvv", "Yr", "Nv", "Nvv", "Nr", "Nrr")
_IDX = {name: i for i, name in enumerate(PARAM_NAMES)}
LOO_HALF = 5
_EQUATIONS = ("surge", "sway", "yaw")
_FORCE_UNITS = ("N", "N", "N m")


def regressor(u: np.ndarray, v: np.ndarray, r: np.ndarray, u_dot: np.ndarray, v_dot: np.ndarray,
              r_dot: np.ndarray, *, second: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """``Phi`` with ``Phi @ theta = M nu_dot + C(nu) nu + D(nu) nu`` (surge [N], sway [N], yaw [N m]).

    Inputs are body velocities [m/s, m/s, rad/s] and their rates, any (equal) shape ``S``; returns shape
    ``S + (3, 14)``, columns in :data:`PARAM_NAMES` order. Term by term the paper's M, C(v) and D(v)
    as :func:`atls_gym.dynamics.body_acceleration` evaluates them (c13 = -m22 v - m23 r, c23 = m11 u,
    d11 = -X_u - X_|u|u |u|, ...); ``tests/test_sysid_fit.py`` checks the two agree.

    ``second = (u2, v2, r2)``, if given, is a second, independent measurement of the velocities used as
    one factor of each square (|u2| u, |v2| v, |r2| r, r2 r): with noisy data the square of one noisy
    signal is biased by its variance (E[(v+e)|v+e|] = v|v| + sigma^2 sign(v)), a product of two
    independent ones is not.
    """
    u, v, r, u_dot, v_dot, r_dot = np.broadcast_arrays(*(np.asarray(a, dtype=float)
                                                         for a in (u, v, r, u_dot, v_dot, r_dot)))
    u2, v2, r2 = (u, v, r) if second is None else (np.asarray(a, dtype=float) for a in second)
    phi = np.zeros(u.shape + (3, len(PARAM_NAMES)))
    X, Y, N = phi[..., 0, :], phi[..., 1, :], phi[..., 2, :]
    i = _IDX
    # surge: m11 u_dot - c13 r + d11 u
    X[..., i["m11"]] = u_dot
    X[..., i["m22"]] = -v * r
    X[..., i["m23"]] = -r2 * r
    X[..., i["Xu"]] = -u
    X[..., i["Xuu"]] = -np.abs(u2) * u
    # sway: m22 v_dot + m23 r_dot + c23 r + d22 v + d23 r
    Y[..., i["m11"]] = u * r
    Y[..., i["m22"]] = v_dot
    Y[..., i["m23"]] = r_dot
    Y[..., i["Yv"]] = -v
    Y[..., i["Yvv"]] = -np.abs(v2) * v
    Y[..., i["Yr"]] = -r
    # yaw: m32 v_dot + m33 r_dot - c13 u - c23 v + d32 v + d33 r
    N[..., i["m11"]] = -u * v
    N[..., i["m22"]] = u * v
    N[..., i["m23"]] = u * r
    N[..., i["m32"]] = v_dot
    N[..., i["m33"]] = r_dot
    N[..., i["Nv"]] = -v
    N[..., i["Nvv"]] = -np.abs(v2) * v
    N[..., i["Nr"]] = -r
    N[..., i["Nrr"]] = -np.abs(r2) * r
    return phi


def _leave_one_out(x: np.ndarray, half: int) -> np.ndarray:
    """x at each sample estimated from its neighbours only (quadratic fit to +-half samples, centre left
    out), so that its noise is independent of the sample's own; edges: nearest value."""
    j = np.array([k for k in range(-half, half + 1) if k != 0], dtype=float)
    c = np.linalg.pinv(np.vander(j, 3, increasing=True))[0]
    kernel = np.insert(c, half, 0.0)
    return correlate1d(x, kernel, mode="nearest")


@dataclass(frozen=True)
class FitOptions:
    """Settings of the identification; the defaults suit a 10 Hz GNSS/INS log.

    :param window: length of the derivative/smoothing filter [s]. Longer averages more noise; the
        consistent filtering means it does not bias the fit.
    :param steady_min: shortest steady segment used [s].
    :param steady_accel: steady means |u_dot|, |v_dot| below this [m/s^2] ...
    :param steady_yaw_accel: ... and |r_dot| below this [rad/s^2] ...
    :param steady_rpm_band: ... and the RPM within this band [RPM] and ...
    :param steady_azimuth_band: ... the azimuth within this band [rad] over the segment.
    :param straight_azimuth: a steady segment with |azimuth| and |r| below this [rad, rad/s] is a
        straight run; one with |azimuth| at least twice this is a turn.
    :param min_speed: rows slower than this [m/s] are not used (near-zero speed carries little
        information about damping and suffers most from the neutral-gear step).
    :param iterations: maximum damping/inertia alternations (stops earlier at ``tolerance``).
    :param tolerance: relative change of every coefficient between iterations that ends them.
    """

    window: float = 4.0
    steady_min: float = 4.0
    steady_accel: float = 0.05
    steady_yaw_accel: float = 0.01
    steady_rpm_band: float = 40.0
    steady_azimuth_band: float = math.radians(1.0)
    straight_azimuth: float = math.radians(1.0)
    min_speed: float = 0.3
    iterations: int = 30
    tolerance: float = 1e-7

    def __post_init__(self) -> None:
        for name in ("window", "steady_min", "steady_accel", "steady_yaw_accel", "steady_rpm_band",
                     "steady_azimuth_band", "straight_azimuth", "tolerance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"FitOptions.{name} must be a positive number, got {value!r}")
        if not (math.isfinite(self.min_speed) and self.min_speed >= 0):
            raise ValueError(f"FitOptions.min_speed must be >= 0 [m/s], got {self.min_speed!r}")
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise ValueError(f"FitOptions.iterations must be a positive integer, got {self.iterations!r}")


@dataclass(frozen=True)
class Coefficient:
    """One identified coefficient: value, standard error, and which stage fitted it."""

    name: str
    value: float
    std_error: float
    unit: str
    stage: str

    @property
    def relative_error(self) -> float:
        """Standard error relative to |value| (inf at 0)."""
        return self.std_error / abs(self.value) if self.value else math.inf


@dataclass(frozen=True)
class Stage:
    """Diagnostics of one least-squares stage."""

    name: str
    rows: int
    seconds: float
    segments: int
    condition_number: float
    residual_rms: tuple[float, ...]
    residual_units: tuple[str, ...]


@dataclass(frozen=True)
class FitResult:
    """What :func:`fit_logs` identified, with diagnostics; :attr:`params` is the boat to write."""

    params: BoatParams
    coefficients: dict[str, Coefficient]
    stages: tuple[Stage, ...]
    iterations: int
    logs: tuple[str, ...]
    duration: float
    wind_corrected: bool
    fit_seconds: float
    options: FitOptions = field(default_factory=FitOptions)


# -------------------------------------------------------------------------------------- preprocessing
@dataclass
class _Rows:
    """Filtered equation rows of all logs, one per usable sample."""

    phi: np.ndarray          # (N, 3, 14), filtered regressor
    tau: np.ndarray          # (N, 3), filtered tau_prop + tau_wind
    straight: np.ndarray     # (N,) bool: in a steady straight run
    turn: np.ndarray         # (N,) bool: in a steady turn
    transient: np.ndarray    # (N,) bool: not steady
    segment: np.ndarray      # (N,) int: steady segment id, -1 if none
    log: np.ndarray          # (N,) int: index of the log
    dt: float


def _filters(window: float, dt: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Derivative kernel d and the kernel k it applies to the true derivative (``d * nu = k * nu_dot``)."""
    half = max(2, int(round(0.5 * window / dt)))
    n = 2 * half + 1
    # polyorder 2: the least-squares slope over the window; its equivalent kernel on nu_dot is positive.
    d = savgol_coeffs(n, 2, deriv=1, delta=dt, use="dot")
    # Summation by parts: sum_k d_k nu(t_k) = sum_j w_j (nu(t_j+1) - nu(t_j)), w_j = sum_{k > j} d_k,
    # and nu(t_j+1) - nu(t_j) = integral of nu_dot, taken by the trapezoidal rule.
    w = np.cumsum(d[::-1])[::-1][1:]
    k = np.zeros(n)
    k[:-1] += 0.5 * dt * w
    k[1:] += 0.5 * dt * w
    return d, k, half


def _chunks(t: np.ndarray) -> list[tuple[int, int]]:
    """Split at dropouts (a step longer than 1.5 nominal steps) into uniformly sampled chunks."""
    dt = np.diff(t)
    nominal = float(np.median(dt))
    cuts = np.flatnonzero(dt > 1.5 * nominal) + 1
    edges = np.concatenate([[0], cuts, [t.size]])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Start/stop indices of the True runs of ``mask``."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    change = np.flatnonzero(np.diff(m))
    return [(int(a), int(b)) for a, b in zip(change[::2], change[1::2])]


def _rolling_range(x: np.ndarray, half: int) -> np.ndarray:
    """max - min of ``x`` over a centred window of 2*half+1 samples (edges: what is available)."""
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    size = 2 * half + 1
    return maximum_filter1d(x, size, mode="nearest") - minimum_filter1d(x, size, mode="nearest")


def _prepare(logs: Sequence[ManeuverLog], base: BoatParams, opt: FitOptions) -> tuple[_Rows, bool]:
    parts: list[dict[str, np.ndarray]] = []
    wind_used = any(log.has_wind for log in logs)
    segment_base = 0
    dts = []
    for li, log in enumerate(logs):
        for a, b in _chunks(log.t):
            t = log.t[a:b]
            if t.size < 3:
                continue
            dt = float(np.median(np.diff(t)))
            d, k, half = _filters(opt.window, dt)
            if t.size <= 2 * half + 1:
                continue
            dts.append(dt)
            grid = t[0] + dt * np.arange(int(round((t[-1] - t[0]) / dt)) + 1)

            def on_grid(x: np.ndarray) -> np.ndarray:
                # Jitter-free logs are already on the grid; otherwise linear interpolation onto it.
                return x if grid.size == t.size and np.allclose(grid, t, atol=0.05 * dt) else np.interp(grid, t, x)

            u, v, r = on_grid(log.u[a:b]), on_grid(log.v[a:b]), on_grid(log.r[a:b])
            psi = on_grid(np.unwrap(log.psi[a:b]))
            n_rpm, alpha = on_grid(log.n_rpm[a:b]), on_grid(log.alpha[a:b])
            tau = np.stack(propulsion_forces(n_rpm, alpha, base), axis=-1)
            if log.has_wind:
                # The wind load is modelled from the measured true wind and subtracted (the paper's model
                # includes tau_wind); the velocities over ground and the heading are the logged ones.
                ws = on_grid(log.wind_speed[a:b])
                wf = on_grid(np.unwrap(log.wind_from[a:b]))
                tau = tau + np.stack(wind_load(u, v, psi, ws, wf, base), axis=-1)
            second = tuple(_leave_one_out(x, LOO_HALF) for x in (u, v, r)) if LOO_HALF else None
            phi0 = regressor(u, v, r, 0.0, 0.0, 0.0, second=second)

            def smooth(x: np.ndarray) -> np.ndarray:
                return correlate1d(x, k, axis=0, mode="nearest")[half:-half]

            def deriv(x: np.ndarray) -> np.ndarray:
                return correlate1d(x, d, axis=0, mode="nearest")[half:-half]

            phi = smooth(phi0)
            du, dv, dr = deriv(u), deriv(v), deriv(r)
            phi += regressor(0.0, 0.0, 0.0, du, dv, dr)
            tau_f = smooth(tau)
            us, vs, rs = smooth(u), smooth(v), smooth(r)
            # Steady: helm constant over the window, accelerations small; then long enough.
            # (ranges of the smoothed helm signals, so that sensor noise does not break a steady hold)
            rpm_range = _rolling_range(correlate1d(n_rpm, k, mode="nearest"), half)[half:-half]
            az_range = _rolling_range(correlate1d(alpha, k, mode="nearest"), half)[half:-half]
            alpha_s = smooth(alpha)
            steady = ((rpm_range < opt.steady_rpm_band) & (az_range < opt.steady_azimuth_band)
                      & (np.abs(du) < opt.steady_accel) & (np.abs(dv) < opt.steady_accel)
                      & (np.abs(dr) < opt.steady_yaw_accel) & (np.abs(us) > opt.min_speed)
                      # in gear: steady means thrust balancing drag (a coast-down is a transient)
                      & (np.abs(smooth(n_rpm)) > base.neutral_rpm + opt.steady_rpm_band))
            segment = np.full(us.size, -1)
            straight = np.zeros(us.size, bool)
            turn = np.zeros(us.size, bool)
            for s0, s1 in _runs(steady):
                if (s1 - s0) * dt < opt.steady_min:
                    steady[s0:s1] = False
                    continue
                mean_alpha = abs(float(np.mean(alpha_s[s0:s1])))
                mean_r = abs(float(np.mean(rs[s0:s1])))
                if mean_alpha < opt.straight_azimuth and mean_r < opt.straight_azimuth:
                    straight[s0:s1] = True
                elif mean_alpha >= 2 * opt.straight_azimuth:
                    turn[s0:s1] = True
                else:
                    steady[s0:s1] = False  # neither clearly straight nor clearly turning
                    continue
                segment[s0:s1] = segment_base
                segment_base += 1
            moving = np.abs(us) > opt.min_speed
            parts.append(dict(phi=phi, tau=tau_f, straight=straight, turn=turn, transient=~steady & moving,
                              segment=segment, log=np.full(us.size, li)))
    if not parts:
        raise ValueError(f"too little data: every log is shorter than the {opt.window:g} s filter window "
                         f"plus a margin")
    cat = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    return _Rows(dt=float(np.median(dts)), **cat), wind_used


# --------------------------------------------------------------------------------------- least squares
def _lstsq(a: np.ndarray, y: np.ndarray, lags: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Least squares by the pseudo-inverse on unit-scaled columns: (theta, covariance, condition number).

    ``a`` is (N, m, p): N samples of m stacked equations; the covariance is the Newey-West sandwich over
    samples (Bartlett weights up to ``lags``), as residuals of filtered signals are serially correlated.
    """
    n, m, p = a.shape
    flat = a.reshape(n * m, p)
    scale = np.linalg.norm(flat, axis=0)
    scale[scale == 0] = 1.0
    flat_s = flat / scale
    pinv = np.linalg.pinv(flat_s)
    theta_s = pinv @ y.reshape(n * m)
    cond = float(np.linalg.cond(flat_s))
    e = (y.reshape(n * m) - flat_s @ theta_s).reshape(n, m)
    g = np.einsum("nmp,nm->np", a / scale, e)  # per-sample score
    s = g.T @ g
    for lag in range(1, min(lags, n - 1) + 1):
        c = g[lag:].T @ g[:-lag]
        s += (1.0 - lag / (lags + 1)) * (c + c.T)
    bread = pinv @ pinv.T  # (A'A)^-1 for full-rank A
    cov_s = bread @ s @ bread * n / max(n - p, 1)
    return theta_s / scale, cov_s / np.outer(scale, scale), cond


@dataclass
class _StageFit:
    theta: np.ndarray
    cov: np.ndarray
    cond: float
    rms: np.ndarray
    rows: int
    segments: int


def _fit_stage(rows: _Rows, mask: np.ndarray, equations: Sequence[int], free: Sequence[str],
               theta: np.ndarray, lags: int) -> _StageFit:
    """Fit ``free`` coefficients on rows ``mask`` of ``equations``; the others held at ``theta``."""
    cols = [_IDX[name] for name in free]
    fixed = [j for j in range(len(PARAM_NAMES)) if j not in cols]
    phi = rows.phi[mask][:, equations, :]
    y = rows.tau[mask][:, equations] - phi[:, :, fixed] @ theta[fixed]
    a = phi[:, :, cols]
    # Weight each equation by its residual level (N and N m rows in one fit): two passes.
    weights = np.ones(len(equations))
    for _ in range(2):
        est, cov, cond = _lstsq(a * weights[None, :, None], y * weights, lags)
        rms = np.sqrt(np.mean((y - a @ est) ** 2, axis=0))
        if len(equations) == 1:
            break
        weights = 1.0 / np.maximum(rms, 1e-12)
    segs = np.unique(rows.segment[mask])
    return _StageFit(est, cov, cond, rms, int(mask.sum()), int((segs >= 0).sum()))


def fit_logs(logs: Sequence[ManeuverLog], base: BoatParams = PREMIER_INTRIGUE,
             options: FitOptions = FitOptions(), name: str | None = None) -> FitResult:
    """Identify the 14 coefficients of Table I from ``logs`` (see the module docstring).

    ``base`` supplies everything the identification takes as known (propulsion, lever arms, windage)
    and the fields of the returned :attr:`FitResult.params` that are not identified. Raises
    ``ValueError`` when the data cannot determine a coefficient, naming the maneuver that is missing.
    """
    start = time.perf_counter()
    opt = options
    if not logs:
        raise ValueError("no logs given")
    rows, wind_used = _prepare(logs, base, opt)
    total = float(sum(log.duration for log in logs))
    _check_coverage(rows, opt, total)
    lags = int(round(opt.window / rows.dt))

    theta = np.zeros(len(PARAM_NAMES))
    straight_moving = rows.straight
    surge_transient = rows.transient & _straightish(rows)
    fits: dict[str, _StageFit] = {}
    iterations = 0
    for iterations in range(1, opt.iterations + 1):
        previous = theta.copy()
        fits["surge damping"] = f = _fit_stage(rows, straight_moving, [0], SURGE_DAMPING, theta, lags)
        theta[[_IDX[c] for c in SURGE_DAMPING]] = f.theta
        if iterations == 1:
            # m11 first from straight-run transients alone (v = r = 0, the surge equation is decoupled),
            # so that the first sway/yaw damping fit has the dominant Coriolis term m11 u r.
            f = _fit_stage(rows, surge_transient, [0], ("m11",), theta, lags)
            theta[_IDX["m11"]] = f.theta[0]
            theta[_IDX["m22"]] = f.theta[0]  # a start only; the transients then fit it
        fits["sway/yaw damping"] = f = _fit_stage(rows, rows.turn, [1, 2], SWAY_YAW_DAMPING, theta, lags)
        theta[[_IDX[c] for c in SWAY_YAW_DAMPING]] = f.theta
        fits["inertia"] = f = _fit_stage(rows, rows.transient, [0, 1, 2], INERTIA, theta, lags)
        theta[[_IDX[c] for c in INERTIA]] = f.theta
        change = np.abs(theta - previous) / np.maximum(np.abs(theta), 1e-9)
        if np.all(change < opt.tolerance):
            break

    coefficients: dict[str, Coefficient] = {}
    stages = []
    for stage_name, free in (("surge damping", SURGE_DAMPING), ("sway/yaw damping", SWAY_YAW_DAMPING),
                             ("inertia", INERTIA)):
        f = fits[stage_name]
        eqs = {"surge damping": [0], "sway/yaw damping": [1, 2], "inertia": [0, 1, 2]}[stage_name]
        for j, c in enumerate(free):
            unit = BoatParams.__dataclass_fields__[c].metadata["unit"]
            coefficients[c] = Coefficient(c, float(theta[_IDX[c]]), float(math.sqrt(max(f.cov[j, j], 0.0))),
                                          unit, stage_name)
        stages.append(Stage(stage_name, f.rows, f.rows * rows.dt, f.segments, f.cond,
                            tuple(float(x) for x in f.rms), tuple(_FORCE_UNITS[e] for e in eqs)))
    values = {c: float(theta[_IDX[c]]) for c in PARAM_NAMES}
    try:
        params = base.replace(name=name or f"{base.name} (identified)", **values)
    except ValueError as exc:
        raise ValueError(f"the identified coefficients are not a valid boat ({exc}); the logs probably do "
                         f"not excite the dynamics enough (see the stage condition numbers)") from None
    return FitResult(params=params, coefficients=coefficients, stages=tuple(stages), iterations=iterations,
                     logs=tuple(log.name for log in logs), duration=total, wind_corrected=wind_used,
                     fit_seconds=time.perf_counter() - start, options=opt)


def _straightish(rows: _Rows) -> np.ndarray:
    """Rows where the Coriolis terms of the surge equation vanish (no yaw, no sway): straight runs."""
    i = _IDX
    vr = rows.phi[:, 0, i["m22"]]  # filtered -v r
    return np.abs(vr) < 1e-3


def _check_coverage(rows: _Rows, opt: FitOptions, total: float) -> None:
    """Clear errors when a stage has no data, naming the maneuver that supplies it."""
    min_rows = int(round(opt.steady_min / rows.dt))
    if rows.phi.shape[0] < 3 * min_rows:
        raise ValueError(f"too little data: {total:.1f} s of logs; the fit needs at least a few minutes of "
                         f"straight runs, steady turns and zigzags")
    straight_speeds = _segment_speeds(rows, rows.straight)
    if len(straight_speeds) < 2:
        raise ValueError(f"no steady straight runs at two or more speeds found ({len(straight_speeds)} steady "
                         f"straight segment(s)): X_u and X_|u|u need straight runs at constant RPM and zero "
                         f"azimuth, held at least {opt.steady_min:g} s after the speed settles, at several RPM")
    turn_segments = np.unique(rows.segment[rows.turn])
    if turn_segments.size < 4:
        raise ValueError(f"only {turn_segments.size} steady turn segment(s) found: Y_v, Y_|v|v, Y_r, N_v, N_|v|v, "
                         f"N_r and N_|r|r need steady turns (constant RPM and azimuth, held at least "
                         f"{opt.steady_min:g} s after the turn settles) at several azimuths and speeds, "
                         f"ahead and astern")
    if rows.transient.sum() < 10 * min_rows:
        raise ValueError("too few transient rows: the inertia terms need zigzags, azimuth steps or RPM steps")


def _segment_speeds(rows: _Rows, mask: np.ndarray) -> list[float]:
    speeds = []
    for s in np.unique(rows.segment[mask]):
        if s >= 0:
            speeds.append(float(np.median(rows.phi[rows.segment == s, 0, _IDX["Xu"]])))
    return speeds


# ------------------------------------------------------------------------------------------- reporting
def format_report(result: FitResult, truth: BoatParams | None = None) -> str:
    """A table of the coefficients with standard errors (and errors against ``truth`` if given)."""
    head = f"{'coef':<6} {'value':>12} {'std err':>10} {'rel':>7}  {'unit':<9} stage"
    if truth is not None:
        head += f"{'':>10} {'truth':>12} {'error':>8}"
    lines = [f"identified from {len(result.logs)} log(s), {result.duration / 60:.1f} min"
             + (", wind load subtracted" if result.wind_corrected else ", no wind measured")
             + f"; {result.iterations} damping/inertia iteration(s); fit {result.fit_seconds:.2f} s", head]
    for c in PARAM_NAMES:
        k = result.coefficients[c]
        line = (f"{c:<6} {k.value:>12.6g} {k.std_error:>10.3g} {100 * k.relative_error:>6.2f}%  {k.unit:<9} "
                f"{k.stage:<18}")
        if truth is not None:
            t = getattr(truth, c)
            line += f" {t:>12.6g} {100 * (k.value - t) / abs(t):>+7.2f}%"
        lines.append(line)
    lines.append("")
    lines.append(f"{'stage':<18} {'rows':>6} {'s':>7} {'segments':>8} {'cond':>9}  residual rms")
    for s in result.stages:
        res = ", ".join(f"{e} {x:.3g} {u}" for e, x, u in
                        zip(_stage_equations(s.name), s.residual_rms, s.residual_units))
        lines.append(f"{s.name:<18} {s.rows:>6} {s.seconds:>7.1f} {s.segments:>8} {s.condition_number:>9.3g}  {res}")
    return "\n".join(lines)


def _stage_equations(stage: str) -> tuple[str, ...]:
    return {"surge damping": ("surge",), "sway/yaw damping": ("sway", "yaw")}.get(stage, _EQUATIONS)


def write_boat_toml(path: str | os.PathLike[str], result: FitResult) -> None:
    """Write the identified boat as TOML that :meth:`BoatParams.from_toml` loads, atomically.

    Identified fields carry their standard error in the comment; the rest are copied from the base boat.
    The file is read back and compared before it replaces ``path``.
    """
    from dataclasses import fields as dc_fields

    p = result.params
    lines = ["# ATLS-Gym boat parameters written by `atls sysid fit` (SI units, angles in rad, engine RPM)",
             f"# identified from: {', '.join(result.logs)} ({result.duration / 60:.1f} min)", "[boat]"]
    for f in dc_fields(p):
        value = getattr(p, f.name)
        unit = f.metadata.get("unit", "")
        if f.name == "name":
            lines.append(f"name = {_toml_string(value)}")
        elif f.name in result.coefficients:
            k = result.coefficients[f.name]
            lines.append(f"{f.name} = {value!r}  # [{unit}] identified ({k.stage}), std error {k.std_error:.3g}")
        else:
            lines.append(f"{f.name} = {value!r}  # [{unit}] {f.metadata.get('source', '')}".rstrip())
    text = "\n".join(lines) + "\n"
    path = os.fspath(path)
    atomic_write_text(path, text)
    loaded = BoatParams.from_toml(path)
    if loaded != p:  # pragma: no cover - a formatting bug; never leave a file that loads differently
        os.remove(path)
        raise ValueError(f"{path}: the written file does not load back to the identified parameters")


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
