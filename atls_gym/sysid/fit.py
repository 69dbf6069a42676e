"""Identify the hydrodynamic coefficients of Table I from maneuver logs (paper, section II-C).

The model inverted is exactly :func:`atls_gym.dynamics.body_acceleration`,

    M nu_dot + C(nu) nu + D(nu) nu = tau_prop + tau_wind,

which is linear in the 14 coefficients theta = (m11, m22, m23, m32, m33, X_u, X_|u|u, Y_v, Y_|v|v, Y_r,
N_v, N_|v|v, N_r, N_|r|r): ``Phi(nu, nu_dot) theta = tau`` with :func:`regressor` (a test checks it
against the model). The propulsion forces (K_T from the paper's open-water test, lever arms, neutral
gear: :func:`atls_gym.propulsion.propulsion_forces`) and the wind load modelled from the measured true
wind (:func:`atls_gym.wind.wind_load`) are taken as known; they are the right-hand side.

As in the paper, surge is decoupled from sway and yaw, and the damping comes from steady-state data by
least squares with the pseudo-inverse:

1. **surge**, from the straight runs (azimuth held at zero, so v = r = 0 and the surge equation stands
   alone): X_u, X_|u|u from the steady straight segments, and m11 from the accelerations and
   coast-downs between them;
2. **sway/yaw**, from the turns and zigzags, with m11 from step 1: Y_v, Y_|v|v, Y_r, N_v, N_|v|v, N_r,
   N_|r|r from the steady turns, and m22, m23, m32, m33 from the transients (azimuth steps, zigzags).

Within each step the steady segments and the transients enter one least-squares problem rather than two
stages in turn, because they share coefficients: a steady turn balances damping against the Coriolis
terms m11 u r, (m11 - m22) u v and m23 u r, so the damping cannot be fitted without the inertia (measured
on an earlier version of the maneuver set: alternating "damping from steady, inertia from transients" to
its fixed point gave standard errors 2 to 25 times larger, worst for N_v, as m23's uncertainty leaked
into the yaw damping). Each steady segment is one row, its mean equation
(acceleration terms included, so a segment need not be perfectly settled); each transient sample is a
row. Groups of rows are weighted by their residual level (long-run variance for the serially correlated
transient rows), and m11's uncertainty is propagated into the sway/yaw standard errors.

Before filtering, the INS velocities and the gyro are corrected at low frequency by the logged positions
and heading (:func:`_fuse_kinematics`, a complementary filter on the kinematics p_dot = R(psi)(u, v),
psi_dot = r: no model, unbiased for any motion). Over the long steady holds that carry the damping, the
position track measures the mean speed better than the average of the INS velocities (the slope of a
T-second track has a noise ~ T^-1.5, the mean of T seconds of velocities ~ T^-0.5), and the heading
measures the mean yaw rate better than the gyro. With the default noise, over the ten seeds of
``benchmarks/sysid_accuracy.py``, the rms error of X_u falls from 2.9 to 1.9 %, of N_v from 2.1 to 0.9 %
and of N_|r|r from 1.2 to 0.8 %; Y_r (2.8 % rms) was then the limit, through the velocity noise and
m11 (m11 u r is twenty times Y_r r in a turn at speed; half of Y_r's error variance was m11's). Those
figures are for the earlier maneuver programme; the crash stops and the low-speed turns of
:func:`~.maneuvers.paper_maneuvers` bring m11 to ~0.1 % and Y_r to ~1.5 % rms.

Signals are filtered consistently, not differentiated naively: nu_dot is the Savitzky-Golay slope of the
logged velocities over ``window`` seconds, and every other term is smoothed with the kernel that this
slope applies to the true nu_dot (summation by parts), so the filtered equation holds exactly, without
lag, for transients as fast as the yaw response (~0.5 s). Squares of noisy signals are biased by the
noise variance; each square is therefore formed with one factor from the neighbouring samples only
(independent noise). Standard errors are the least-squares sandwich covariance, with a Newey-West middle
term for the transient rows.

**The helm's delay.** On a boat the helm channels (RPM and azimuth from the MABx) and the motion (the
INS) come from different clocks, and a helm logged late looks like inertia: on simulated trials, 20 ms
put m32 off by +13 %, 100 ms by +60 %. The delay is a fifteenth parameter: the helm is re-interpolated
at t + delay, and since the filtered propulsion force moves with a further shift e as
smooth(tau_prop) + e slope(tau_prop) (the slope kernel on a signal is the smoothing kernel on its rate),
-slope(tau_prop) is the regressor of e. Gauss-Newton steps, each fitting e with each step's
coefficients (it correlates with the inertia terms) and combining the two steps' estimates by inverse
variance, converge in two or three iterations; the sandwich standard error of the delay is then
propagated into the coefficients, which are fitted with the delay held. At the default noise its
standard error is 3-4 ms from ten minutes of maneuvers (the yaw rate's noise against the onset of each
azimuth step; the errors over 30 seeds of ``benchmarks/sysid_accuracy.py`` are 1.4 times that, rms),
~1 ms at a quarter of that noise; on exact logs it comes back within ~1 ms (the trapezoidal rule on a
10 Hz helm). It correlates with m23 (not identifiable): fitting it on aligned logs moves m32's rms error
over those seeds from 3.7 to 4.9 %, and with m23 held at 0 costs nothing (1.8 % either way). :attr:`FitResult.helm_delay_by_step` gives the straight runs' (RPM
steps) and the turns' (azimuth steps) estimates apart: two clocks for the two channels would show there.

Identifiability, stated plainly: m23 (13.29 kg m in Table I) contributes about 10 N m to yaw moments of
kN m; with GNSS/INS-grade noise its standard error from ten minutes of maneuvers is several times its
value, and the fit reports it so. X_u is the next hardest: X_u u is a tenth of the drag at the slowest
speed in gear (630 RPM neutral threshold, ~1.3 m/s), so it needs long steady runs at low speed.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass, field, fields
from typing import Any, Sequence

import numpy as np
from scipy.fft import next_fast_len
from scipy.ndimage import correlate1d, maximum_filter1d, minimum_filter1d
from scipy.signal import savgol_coeffs, savgol_filter

from ..files import toml_string
from ..params import PREMIER_INTRIGUE, BoatParams
from ..propulsion import propulsion_forces
from ..wind import apparent_wind, wind_load
from .checks import check_logs
from .log_format import ManeuverLog, true_wind_from_apparent

__all__ = ["PARAM_NAMES", "INERTIA", "DAMPING", "SURGE", "SWAY_YAW", "HELM_DELAY", "MAX_HELM_DELAY", "regressor",
           "FitOptions", "Coefficient",
           "RowGroup", "FitResult", "fit_logs", "write_boat_toml", "format_report"]

PARAM_NAMES = ("m11", "m22", "m23", "m32", "m33", "Xu", "Xuu", "Yv", "Yvv", "Yr", "Nv", "Nvv", "Nr", "Nrr")
"""The identified coefficients (``BoatParams`` field names), the column order of :func:`regressor`."""
INERTIA = PARAM_NAMES[:5]
DAMPING = PARAM_NAMES[5:]
SURGE = ("m11", "Xu", "Xuu")
"""Coefficients fitted to the straight runs (surge equation)."""
SWAY_YAW = ("m22", "m23", "m32", "m33", "Yv", "Yvv", "Yr", "Nv", "Nvv", "Nr", "Nrr")
"""Coefficients fitted to the turns and zigzags (sway and yaw equations), m11 given."""
HELM_DELAY = "helm_delay"
"""Name of the fitted time shift of the helm channels against the motion (see :func:`fit_logs`)."""
MAX_HELM_DELAY = 1.0
"""Largest helm delay [s] the fit accepts, fixed or fitted (a quarter of the filter window's half)."""
_COLUMNS = PARAM_NAMES + (HELM_DELAY,)  # columns of the filtered rows: the coefficients, then the delay's
_IDX = {name: i for i, name in enumerate(_COLUMNS)}
_UNITS = ("N", "N", "N m")
_EQ_NAMES = ("surge", "sway", "yaw")
# Conventions a logger may have followed for the wind columns instead of the format's (true wind, the
# direction it blows from, counter-clockwise from x, in radians): each the map from the logged
# (speed, angle) and (u, v, psi) to the true wind the format means, and the finding naming it. The fit
# is run under each; one that fits the motion much better names the convention (see _check_wind).
_WIND_CONVENTIONS = (
    ("blows to", lambda ws, wf, u, v, psi: (ws, wf + math.pi),
     "wind_from_rad looks like the direction the wind blows to: log the direction it blows from"),
    ("clockwise", lambda ws, wf, u, v, psi: (ws, 0.5 * math.pi - wf),
     "wind_from_rad looks clockwise from north (the meteorological convention): log pi/2 - direction (ENU: "
     "counter-clockwise from x, like psi_rad)"),
    ("clockwise, blows to", lambda ws, wf, u, v, psi: (ws, -0.5 * math.pi - wf),
     "wind_from_rad looks clockwise from north and the direction the wind blows to: log -pi/2 - direction"),
    ("apparent", lambda ws, wf, u, v, psi: true_wind_from_apparent(ws, wf, u, v, psi),
     "wind_speed_mps, wind_from_rad look like the anemometer's apparent wind (bow = 0, port positive): log "
     "the true wind (atls_gym.sysid.true_wind_from_apparent converts)"),
    ("converted clockwise", lambda ws, wf, u, v, psi: _reconverted(ws, wf, u, v, psi),
     "wind_from_rad looks converted from an apparent angle clockwise from the bow (as NMEA MWV gives it): "
     "true_wind_from_apparent takes it port positive (-radians(MWV angle))"),
)


def _reconverted(ws: np.ndarray, wf: np.ndarray, u: np.ndarray, v: np.ndarray,
                 psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The true wind had the apparent angle it was converted from been mirrored (port/starboard)."""
    speed, angle = apparent_wind(u, v, psi, ws, wf)   # (what true_wind_from_apparent was given)
    return true_wind_from_apparent(speed, -angle, u, v, psi)
_WIND_RESIDUAL_RATIO = 0.7   # residuals under another convention below this fraction of the logged: refused
_LOO_HALF = 5  # neighbours each side for the independent factor of a square (1 s at 10 Hz)
_STRAIGHT, _TURN, _STRAIGHT_TRANSIENT, _TURN_TRANSIENT, _UNUSED = range(5)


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


# ---------------------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class FitOptions:
    """Settings of the identification; the defaults suit a 10 Hz GNSS/INS log.

    :param window: length of the derivative/smoothing filter [s]: longer averages more noise (the
        consistent filtering keeps it unbiased) but needs longer maneuvers.
    :param steady_min: shortest steady segment used [s].
    :param steady_accel: a steady segment has |u_dot|, |v_dot| below this [m/s^2] ...
    :param steady_yaw_accel: ... and |r_dot| below this [rad/s^2] (the acceleration terms are in the
        equations, so "steady" need not mean fully settled) ...
    :param steady_rpm_band: ... with the engine speed within this band [RPM] and ...
    :param steady_azimuth_band: ... the azimuth within this band [rad] over the filter window.
    :param straight_azimuth: azimuth [rad] below which the helm counts as straight; a steady turn has
        at least twice this.
    :param min_speed: rows slower than this [m/s] are not used (they carry little information and
        suffer most from the neutral-gear step).
    :param position_window: window [s] of the low-pass through which the logged positions correct the
        INS surge and sway velocities (crossover of the complementary filter; 0: positions not used).
        Positions beat the INS velocities for averages over more than ~12 s at the default noise.
    :param heading_window: likewise [s] for the heading correcting the gyro (0: heading not used).
    """

    window: float = 4.0
    steady_min: float = 4.0
    steady_accel: float = 0.05
    steady_yaw_accel: float = 0.01
    steady_rpm_band: float = 40.0
    steady_azimuth_band: float = math.radians(1.0)
    straight_azimuth: float = math.radians(1.0)
    min_speed: float = 0.3
    position_window: float = 20.0
    heading_window: float = 8.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            if not ok or value < 0 or (value == 0 and f.name not in ("min_speed", "position_window",
                                                                      "heading_window")):
                raise ValueError(f"FitOptions.{f.name} must be a positive number, got {value!r}")


@dataclass(frozen=True)
class Coefficient:
    """One identified coefficient: value, standard error, unit, and the step that fitted it."""

    name: str
    value: float
    std_error: float
    unit: str
    step: str

    @property
    def relative_error(self) -> float:
        """Standard error relative to |value| (inf at 0)."""
        return self.std_error / abs(self.value) if self.value else math.inf


@dataclass(frozen=True)
class RowGroup:
    """Diagnostics of one group of least-squares rows."""

    step: str
    name: str
    rows: int
    seconds: float
    residual_rms: tuple[float, ...]
    equations: tuple[str, ...]


@dataclass(frozen=True)
class FitResult:
    """What :func:`fit_logs` identified, with diagnostics; :attr:`params` is the boat to write.

    ``params`` is None when the coefficients do not make a valid :class:`BoatParams` (a biased fit or
    logs that do not excite the dynamics); ``params_error`` then says why, and the coefficients are still
    reported, but :func:`write_boat_toml` refuses to write them.

    ``condition_numbers`` holds, per step, the condition number of the weighted, column-normalised
    regressor, and of the paper's steady-state damping regressions alone (identifiability checks).
    """

    params: BoatParams | None
    coefficients: dict[str, Coefficient]
    groups: tuple[RowGroup, ...]
    condition_numbers: dict[str, float]
    steady_segments: dict[str, int]
    logs: tuple[str, ...]
    duration: float
    wind_corrected: bool
    fit_seconds: float
    options: FitOptions = field(default_factory=FitOptions)
    helm_delay: Coefficient = Coefficient(HELM_DELAY, 0.0, 0.0, "s", "fixed")
    """How late the helm channels were logged against the motion [s], fitted or as given."""
    params_error: str | None = None
    """Why the coefficients are not a valid boat (``params`` is then None); None when they are."""
    helm_delay_by_step: dict[str, tuple[float, float]] = field(default_factory=dict)
    """The fitted delay from each step's rows alone: {"straight runs" | "turns": (delay [s], std error [s])};
    empty when the delay was given. Two clearly different values mean RPM and azimuth are on different
    clocks (RPM steps dominate the straight runs, azimuth steps the turns)."""


# ---------------------------------------------------------------------------------------- preprocessing
@dataclass
class _Rows:
    """Filtered equation rows of all logs, one per usable sample."""

    phi: np.ndarray          # (N, 3, 15) filtered regressor, the helm delay's column last
    tau: np.ndarray          # (N, 3) filtered tau_prop + tau_wind
    kind: np.ndarray         # (N,) one of _STRAIGHT, _TURN, _STRAIGHT_TRANSIENT, _TURN_TRANSIENT, _UNUSED
    segment: np.ndarray      # (N,) steady segment id, -1 if none
    seg_speed: list[float]   # per segment: mean surge speed [m/s]
    seg_alpha: list[float]   # per segment: mean azimuth [rad]
    dt: np.ndarray           # (N,) sample interval of the row's log [s] (logs may differ in rate)
    tau_alternatives: dict[str, np.ndarray] = field(default_factory=dict)  # tau under other wind conventions


def _filters(window: float, dt: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Derivative kernel d and the kernel k it applies to the true derivative (``d * nu = k * nu_dot``)."""
    half = max(2, int(round(0.5 * window / dt)))
    n = 2 * half + 1
    # polyorder 2 = the least-squares slope over the window; its kernel on nu_dot is positive (parabolic).
    d = savgol_coeffs(n, 2, deriv=1, delta=dt, use="dot")
    # Summation by parts: sum_k d_k nu(t_k) = sum_j w_j (nu(t_j+1) - nu(t_j)), w_j = sum_{k > j} d_k,
    # and nu(t_j+1) - nu(t_j) is the integral of nu_dot, taken by the trapezoidal rule.
    w = np.cumsum(d[::-1])[::-1][1:]
    k = np.zeros(n)
    k[:-1] += 0.5 * dt * w
    k[1:] += 0.5 * dt * w
    return d, k, half


def _leave_one_out(x: np.ndarray, half: int) -> np.ndarray:
    """x at each sample from its neighbours only (quadratic fit to +-half samples, centre left out), so
    that its noise is independent of the sample's own; edges: nearest value."""
    j = np.array([k for k in range(-half, half + 1) if k != 0], dtype=float)
    c = np.linalg.pinv(np.vander(j, 3, increasing=True))[0]
    return correlate1d(x, np.insert(c, half, 0.0), mode="nearest")


def _chunks(t: np.ndarray) -> list[tuple[int, int]]:
    """Split at dropouts (a step longer than 1.5 nominal steps) into uniformly sampled chunks."""
    dt = np.diff(t)
    cuts = np.flatnonzero(dt > 1.5 * float(np.median(dt))) + 1
    edges = np.concatenate([[0], cuts, [t.size]])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Start/stop indices of the True runs of ``mask``."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    change = np.flatnonzero(np.diff(m))
    return [(int(a), int(b)) for a, b in zip(change[::2], change[1::2])]


def _window_range(x: np.ndarray, half: int) -> np.ndarray:
    """max - min of ``x`` over the centred window of 2*half+1 samples."""
    size = 2 * half + 1
    return maximum_filter1d(x, size, mode="nearest") - minimum_filter1d(x, size, mode="nearest")


def _correction(increments: np.ndarray, dt: float, window: float) -> np.ndarray:
    """Low-pass of per-step kinematic ``increments`` (rates, one per interval, noise only), at the samples.

    The increments are cumulated to an error path and differentiated with a Savitzky-Golay slope over
    ``window`` [s] (polyorder 2: a smooth, parabolic weighting of the increments, so that the white
    noise of the positions or headings they contain telescopes away).
    """
    path = np.concatenate([np.zeros((1,) + increments.shape[1:]), np.cumsum(increments * dt, axis=0)], axis=0)
    n = min(int(round(window / dt)) | 1, path.shape[0] - 1 + path.shape[0] % 2)
    if window <= 0 or n < 5:
        return np.zeros_like(path)
    return savgol_filter(path, n, 2, deriv=1, delta=dt, axis=0, mode="interp")


def _fuse_kinematics(dt: float, x: np.ndarray, y: np.ndarray, psi: np.ndarray, u: np.ndarray, v: np.ndarray,
                     r: np.ndarray, opt: FitOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body velocities and yaw rate corrected, at low frequency, by the logged positions and heading.

    Kinematics, no model: psi_dot = r and p_dot = R(psi) (u, v). Per log step, the heading change minus
    the trapezoidal integral of the gyro, and the position change (rotated into the body frame at the
    step's mid heading) minus that of the INS velocities, are zero for the true signals (to O(dt^2)) and
    only noise for the logged ones. Their low-pass (:func:`_correction`) is the slowly varying part of the
    gyro/INS error, which is subtracted: a complementary filter, INS/gyro at high frequency, positions and
    heading at low frequency, unbiased for any motion. It matters for the long steady holds that carry
    the damping: the mean of u over a T-second hold from positions has a noise ~ sigma_p sqrt(12/n)/T,
    which beats the mean of n INS samples, sigma_u / sqrt(n), for T above sigma_p sqrt(12) / sigma_u
    (~12 s at the default noise); the heading beats the gyro above a few seconds.
    """
    r_f = r - _correction(0.5 * (r[1:] + r[:-1]) - np.diff(psi) / dt, dt, opt.heading_window)
    mid = 0.5 * (psi[1:] + psi[:-1])
    c, s = np.cos(mid), np.sin(mid)
    dx, dy = np.diff(x) / dt, np.diff(y) / dt
    inc = np.stack([0.5 * (u[1:] + u[:-1]) - (c * dx + s * dy), 0.5 * (v[1:] + v[:-1]) - (c * dy - s * dx)], axis=-1)
    corr = _correction(inc, dt, opt.position_window)
    return u - corr[:, 0], v - corr[:, 1], r_f


@dataclass
class _Chunk:
    """One uniformly sampled stretch of a log, filtered, with everything that does not depend on the helm
    (the helm delay's search re-reads only the helm); rows are the filter's valid samples."""

    t: np.ndarray             # the log's time stamps over the stretch [s]
    grid: np.ndarray          # the uniform sample times [s] (t itself unless resampled)
    dt: float                 # sample interval [s]
    helm: tuple[np.ndarray, np.ndarray]   # engine speed as the model reads it [RPM], azimuth [rad], at t
    phi: np.ndarray           # (n, 3, 14) filtered regressor
    tau_wind: dict[str, np.ndarray]  # (n, 3) filtered wind load, as logged ("") and under other conventions
    rates: tuple[np.ndarray, np.ndarray, np.ndarray]   # filtered u_dot, v_dot, r_dot
    us: np.ndarray            # smoothed u [m/s]
    rs: np.ndarray            # smoothed r [rad/s]


def _chunk_data(logs: Sequence[ManeuverLog], base: BoatParams, opt: FitOptions,
                wind_alternatives: bool = False) -> list[_Chunk]:
    """The helm-independent part of every log's rows; ``wind_alternatives``: the wind load also under the
    other conventions of :data:`_WIND_CONVENTIONS` (as logged where a log has no wind)."""
    chunks = []
    for log in logs:
        for a, b in _chunks(log.t):
            t = log.t[a:b]
            dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
            if t.size < 3:
                continue
            d, k, half = _filters(opt.window, dt)
            if t.size <= 2 * half + 1:
                continue
            grid = t[0] + dt * np.arange(int(round((t[-1] - t[0]) / dt)) + 1)
            uniform = grid.size == t.size and float(np.max(np.abs(grid - t))) <= 0.05 * dt   # (no rtol: epoch times)
            if uniform:
                grid = t

            def on_grid(x: np.ndarray) -> np.ndarray:
                return x if uniform else np.interp(grid, t, x)  # jittery time stamps: resample

            u, v, r = (on_grid(x[a:b]) for x in (log.u, log.v, log.r))
            psi = on_grid(np.unwrap(log.psi[a:b]))
            u, v, r = _fuse_kinematics(dt, on_grid(log.x[a:b]), on_grid(log.y[a:b]), psi, u, v, r, opt)
            second = tuple(_leave_one_out(x, _LOO_HALF) for x in (u, v, r))
            smooth, slope = _smoother(grid.size, opt.window, dt)
            du, dv, dr = slope(u), slope(v), slope(r)
            phi = smooth(regressor(u, v, r, 0.0, 0.0, 0.0, second=second)) + regressor(0.0, 0.0, 0.0, du, dv, dr)
            # The paper's model includes tau_wind: model it from the measured true wind and the logged
            # velocities over ground and heading, and move it to the known side. Without an anemometer the
            # air is taken as still: the boat's own motion through it still drags (as the env has it).
            ws = on_grid(log.wind_speed[a:b]) if log.has_wind else np.zeros_like(u)
            wf = on_grid(np.unwrap(log.wind_from[a:b])) if log.has_wind else np.zeros_like(u)
            winds = {"": (ws, wf)}
            if wind_alternatives:
                for key, convert, _ in _WIND_CONVENTIONS:
                    winds[key] = convert(ws, wf, u, v, psi) if log.has_wind else (ws, wf)
            tau_wind = {key: smooth(np.stack(wind_load(u, v, psi, *w, base), axis=-1)) for key, w in winds.items()}
            # (the engine speed as the model reads it: with a gear column, 0 in neutral whatever the tachometer)
            chunks.append(_Chunk(t=t, grid=grid, dt=dt, helm=(log.model_rpm[a:b], log.alpha[a:b]), phi=phi,
                                 tau_wind=tau_wind, rates=(du, dv, dr), us=smooth(u), rs=smooth(r)))
    if not chunks:
        raise ValueError(f"too little data: every log is shorter than the {opt.window:g} s filter window")
    return chunks


def _smoother(size: int, window: float, dt: float) -> tuple[Any, Any]:
    """(smooth, slope) over ``window`` [s] for signals of ``size`` samples, both cut to the valid rows."""
    d, k, half = _filters(window, dt)
    valid = slice(half, size - half)

    def smooth(x: np.ndarray) -> np.ndarray:
        return correlate1d(x, k, axis=0, mode="nearest")[valid]

    def slope(x: np.ndarray) -> np.ndarray:
        return correlate1d(x, d, axis=0, mode="nearest")[valid]

    return smooth, slope


def _helm_rows(c: _Chunk, helm_delay: float, base: BoatParams, opt: FitOptions, seg_speed: list[float],
               seg_alpha: list[float]) -> dict[str, Any]:
    """The rows of chunk ``c`` with its helm read ``helm_delay`` [s] later than logged: regressor with the
    delay's column, right-hand sides, classification; steady segments cut (their mean speed and azimuth
    appended to ``seg_speed``, ``seg_alpha``)."""
    # (linear interpolation of the helm: its noise, averaged over the 4 s filter window, hardly depends on
    # the fraction of a sample shifted, so the shift does not favour half samples)
    n_rpm, alpha = (x if helm_delay == 0.0 and c.grid is c.t else np.interp(c.grid + helm_delay, c.t, x)
                    for x in c.helm)
    tau_prop = np.stack(propulsion_forces(n_rpm, alpha, base), axis=-1)
    smooth, slope = _smoother(c.grid.size, opt.window, c.dt)
    _, k, half = _filters(opt.window, c.dt)
    valid = slice(half, c.grid.size - half)
    # The helm delay's column. The filtered propulsion force with the helm shifted by a further e [s] is
    # smooth(tau_prop(t + e)) = smooth(tau_prop) + e slope(tau_prop) + O(e^2) (the slope kernel applied to
    # a signal is the smoothing kernel applied to its rate), and the rows read Phi theta = tau: so
    # -slope(tau_prop) is the regressor of e, which a Gauss-Newton step of fit_logs estimates.
    phi = np.concatenate([c.phi, -slope(tau_prop)[..., None]], axis=-1)
    prop_f = smooth(tau_prop)
    taus = {key: prop_f + w for key, w in c.tau_wind.items()}
    du, dv, dr = c.rates
    us, rs = c.us, c.rs
    n_s, alpha_s = smooth(n_rpm), smooth(alpha)
    # (ranges of the smoothed helm signals, so that sensor noise does not break a steady hold)
    rpm_range = _window_range(correlate1d(n_rpm, k, mode="nearest"), half)[valid]
    az_range = _window_range(correlate1d(alpha, k, mode="nearest"), half)[valid]
    # A gear change inside the window is a thrust step the smoothing cannot represent exactly.
    gear_change = _window_range((np.abs(n_rpm) >= base.neutral_rpm).astype(float), half)[valid] > 0
    moving = (np.abs(us) > opt.min_speed) & ~gear_change
    straight_helm = (np.abs(alpha_s) < opt.straight_azimuth) & (az_range < opt.steady_azimuth_band)
    steady = (moving & (rpm_range < opt.steady_rpm_band) & (az_range < opt.steady_azimuth_band)
              & (np.abs(du) < opt.steady_accel) & (np.abs(dv) < opt.steady_accel)
              & (np.abs(dr) < opt.steady_yaw_accel)
              # in gear: steady means thrust balancing drag (a coast-down is a transient)
              & (np.abs(n_s) > base.neutral_rpm + opt.steady_rpm_band))
    kind = np.where(straight_helm, _STRAIGHT_TRANSIENT, _TURN_TRANSIENT)
    kind[~moving] = _UNUSED
    segment = np.full(us.size, -1)
    piece = int(round(max(opt.steady_min, 2.0 * opt.window) / c.dt))
    for r0, r1 in _runs(steady):
        if (r1 - r0) * c.dt < opt.steady_min:
            continue
        # A long hold becomes several segment rows (each longer than the noise correlation), so
        # that the scatter of the segment residuals, which sets their weight and standard
        # errors, has degrees of freedom even from a few holds.
        cuts = np.linspace(r0, r1, max(1, (r1 - r0) // piece) + 1).round().astype(int)
        mean_alpha = abs(float(np.mean(alpha_s[r0:r1])))
        if np.all(straight_helm[r0:r1]) and abs(float(np.mean(rs[r0:r1]))) < opt.straight_azimuth:
            seg_kind = _STRAIGHT
        elif mean_alpha >= 2 * opt.straight_azimuth:
            seg_kind = _TURN
        else:
            continue  # neither clearly straight nor clearly turning: left as transient
        for s0, s1 in zip(cuts[:-1], cuts[1:]):
            kind[s0:s1] = seg_kind
            segment[s0:s1] = len(seg_speed)
            seg_speed.append(float(np.mean(us[s0:s1])))
            seg_alpha.append(float(np.mean(alpha_s[s0:s1])))
    return dict(phi=phi, tau=taus.pop(""), kind=kind, segment=segment, dt=np.full(kind.shape, c.dt),
                tau_alternatives=taus)


def _prepare(chunks: Sequence[_Chunk], base: BoatParams, opt: FitOptions, helm_delay: float = 0.0) -> _Rows:
    """Filtered rows of every chunk, the helm channels read ``helm_delay`` [s] later than logged (the
    helm's value at time t is the one logged at t + helm_delay)."""
    seg_speed: list[float] = []
    seg_alpha: list[float] = []
    parts = [_helm_rows(c, helm_delay, base, opt, seg_speed, seg_alpha) for c in chunks]
    cat = {key: np.concatenate([p[key] for p in parts]) for key in parts[0] if key != "tau_alternatives"}
    alt = {key: np.concatenate([p["tau_alternatives"][key] for p in parts]) for key in parts[0]["tau_alternatives"]}
    return _Rows(seg_speed=seg_speed, seg_alpha=seg_alpha, tau_alternatives=alt, **cat)


# ---------------------------------------------------------------------------------------- least squares
@dataclass
class _Group:
    name: str
    a: np.ndarray        # (n, m, 15) regressor rows of the group's equations (the helm delay's last)
    y: np.ndarray        # (n, m)
    equations: tuple[int, ...]
    segments: bool       # rows are independent segment means (else serially correlated samples)
    seconds: float
    row_scale: np.ndarray | None = None  # segment rows are means scaled by sqrt(samples): this factor
    lags: int = 1        # Bartlett bandwidth [samples] of the serial correlation of sample rows


def _segment_group(name: str, rows: _Rows, kind: int, equations: tuple[int, ...]) -> _Group:
    """One row per steady segment: the mean equation, scaled by sqrt(samples) (its precision)."""
    ids = np.unique(rows.segment[rows.kind == kind])
    ids = ids[ids >= 0]
    a, y, scale = [], [], []
    for s in ids:
        m = rows.segment == s
        w = math.sqrt(int(m.sum()))
        a.append(rows.phi[m][:, equations].mean(axis=0) * w)
        y.append(rows.tau[m][:, equations].mean(axis=0) * w)
        scale.append(w)
    seconds = float(rows.dt[np.isin(rows.segment, ids)].sum())
    shape = (0, len(equations), len(_COLUMNS))
    return _Group(name, np.array(a).reshape(-1, *shape[1:]) if a else np.zeros(shape),
                  np.array(y).reshape(-1, len(equations)) if y else np.zeros((0, len(equations))),
                  equations, True, seconds, np.array(scale))


def _sample_group(name: str, rows: _Rows, kind: int, equations: tuple[int, ...], window: float) -> _Group:
    """Every row of ``kind``; filtered over ``window`` [s], their residuals are correlated over it: a
    Bartlett bandwidth of twice the window keeps the triangular weights from underestimating that."""
    m = rows.kind == kind
    dt = float(np.median(rows.dt[m])) if m.any() else 1.0   # (the lag window of the group's typical rate)
    return _Group(name, rows.phi[m][:, equations], rows.tau[m][:, equations], equations, False,
                  float(rows.dt[m].sum()), lags=max(1, int(round(2.0 * window / dt))))


def _long_run_variance(e: np.ndarray, lags: int) -> np.ndarray:
    """Per-column variance of the mean-adjusted series scaled for serial correlation (Bartlett)."""
    e = e - e.mean(axis=0)
    n = e.shape[0]
    top = min(lags, n - 1)
    # The lagged sums sum_k e[k + lag] e[k] for every lag at once, by FFT (the fit's hot loop otherwise).
    size = next_fast_len(n + top + 1)
    spectrum = np.fft.rfft(e, size, axis=0)
    sums = np.fft.irfft(spectrum * np.conj(spectrum), size, axis=0)[:top + 1]
    lag = np.arange(top + 1)
    means = sums / (n - lag)[:, None]
    weights = np.where(lag == 0, 1.0, 2.0 * (1.0 - lag / (lags + 1)))
    return np.maximum(weights @ means, 1e-300)


@dataclass
class _Solution:
    theta: np.ndarray
    cov: np.ndarray          # over the free coefficients
    cond: float
    rms: list[np.ndarray]    # per group, per equation [N, N m]: of segment means, or of samples
    d_theta_d: dict[str, np.ndarray]  # derivative of the free coefficients w.r.t. fixed ones


def _solve(groups: Sequence[_Group], free: Sequence[str], theta: np.ndarray,
           propagate: Sequence[str] = (), covariance: bool = True) -> _Solution:
    """Weighted least squares (pseudo-inverse) for ``free``; the other coefficients held at ``theta``.
    ``covariance=False`` leaves the sandwich covariance out (NaN), when only estimates and residuals count."""
    cols = [_IDX[c] for c in free]
    fixed = [j for j in range(len(_COLUMNS)) if j not in cols]
    groups = [g for g in groups if g.a.shape[0]]
    weights = [np.ones(len(g.equations)) for g in groups]
    for _ in range(3):  # weights from the residual level of each group and equation
        used = weights
        a = np.vstack([(g.a[:, :, cols] * w[None, :, None]).reshape(-1, len(cols)) for g, w in zip(groups, used)])
        y = np.concatenate([((g.y - g.a[:, :, fixed] @ theta[fixed]) * w).reshape(-1)
                            for g, w in zip(groups, used)])
        scale = np.linalg.norm(a, axis=0)
        scale[scale == 0] = 1.0
        a_s = a / scale
        # The pseudo-inverse A+ = V S^-2 V' A' from the eigen-decomposition of the (column-normalised,
        # well-conditioned) Gram matrix: the same as numpy.linalg.pinv here, without a tall SVD, and
        # reused below for the covariance, the propagation and the condition number.
        ev, vecs = np.linalg.eigh(a_s.T @ a_s)
        sv = np.sqrt(np.maximum(ev, 0.0))
        inv_sv2 = np.where(sv > 1e-10 * sv.max(), 1.0 / np.maximum(ev, 1e-300), 0.0)

        def pinv_apply(b: np.ndarray, a_s: np.ndarray = a_s) -> np.ndarray:
            return vecs @ ((vecs.T @ (a_s.T @ b)) * inv_sv2) / scale

        out = theta.copy()
        out[cols] = pinv_apply(y)
        residuals = [g.y - g.a @ out for g in groups]
        # Residual degrees of freedom of a group of segment rows: rows minus their leverage (the steady
        # straight runs largely determine X_u and X_|u|u, so they fit themselves closely).
        lev = np.sum(((a_s @ vecs) ** 2) * inv_sv2, axis=1)
        sizes = [g.a.shape[0] * len(g.equations) for g in groups]
        dofs = [max(g.a.shape[0] - float(h.sum()) / len(g.equations), 1.0)
                for g, h in zip(groups, np.split(lev, np.cumsum(sizes)[:-1]))]
        variances = [np.sum(e * e, axis=0) / dof if g.segments else _long_run_variance(e, g.lags)
                     for g, e, dof in zip(groups, residuals, dofs)]
        weights = [1.0 / np.sqrt(v) for v in variances]
    # Sandwich covariance (weights of the last solve): independent segment rows, correlated
    # sample rows. bread = (A'A)^-1 in unscaled coordinates.
    bread = (vecs * inv_sv2) @ vecs.T / np.outer(scale, scale)
    meat = np.zeros((len(cols), len(cols))) if covariance else np.full((len(cols), len(cols)), np.nan)
    for g, w, e, var in zip(groups, used, residuals, variances):
        if not covariance:
            break
        aw = g.a[:, :, cols] * w[None, :, None]
        ew = e * w
        if g.segments:
            # independent rows of known variance (per equation): A' diag(var w^2) A
            aw2 = aw * np.sqrt(var * w * w)[None, :, None]
            flat = aw2.reshape(-1, len(cols))
            meat += flat.T @ flat
        else:
            score = np.einsum("nmp,nm->np", aw, ew)
            sm = score.T @ score
            for lag in range(1, min(g.lags, score.shape[0] - 1) + 1):
                c = score[lag:].T @ score[:-lag]
                sm += (1.0 - lag / (g.lags + 1)) * (c + c.T)
            meat += sm
    cov = bread @ meat @ bread
    # The solution is linear in the fixed coefficients: d(est)/d(fixed) = -pinv A_fixed, for propagation.
    d_theta_d = {}
    for name in propagate:
        col = np.concatenate([(g.a[:, :, _IDX[name]] * w).reshape(-1) for g, w in zip(groups, used)])
        d_theta_d[name] = -pinv_apply(col)
    rms = [np.sqrt(np.mean((e if g.row_scale is None else e / g.row_scale[:, None]) ** 2, axis=0))
           for g, e in zip(groups, residuals)]  # in N, N m: per segment mean or per sample
    return _Solution(out, cov, float(sv.max() / sv.min()) if sv.min() > 0 else math.inf, rms, d_theta_d)


def _damping_condition(groups: Sequence[_Group], eq: int, names: Sequence[str]) -> float:
    """Condition number of the paper's steady-state damping regression alone (columns normalised)."""
    a = np.concatenate([g.a[:, g.equations.index(eq), [_IDX[c] for c in names]] for g in groups])
    if a.shape[0] < len(names):
        return math.inf
    norms = np.linalg.norm(a, axis=0)
    if np.any(norms == 0):
        return math.inf
    return float(np.linalg.cond(a / norms))


_DELAY_TOL = 1e-4         # [s] a Gauss-Newton step of the helm delay below this (or below this fraction
_DELAY_TOL_SE = 0.2       # of its standard error, if more) ends the search
_DELAY_ITERATIONS = 8


def _steps(rows: _Rows, opt: FitOptions, surge_free: tuple[str, ...], sway_yaw_free: tuple[str, ...],
           theta: np.ndarray, delay_propagated: bool = False, passes: int = 2, covariance: bool = True
           ) -> tuple[list[_Group], list[_Group], _Solution, _Solution, np.ndarray]:
    """The two steps (surge, then sway/yaw with m11 given), in ``passes`` passes: the surge rows of straight runs
    carry tiny Coriolis terms (m22 v r, m23 r^2) from the residual yaw of a straight run, taken from the
    sway/yaw fit of the first pass. Returns the groups, both solutions and the sway/yaw covariance with
    m11's uncertainty added (first-order propagation: m11 is held in that step)."""
    surge_groups = [_segment_group("steady straight", rows, _STRAIGHT, (0,)),
                    _sample_group("straight transients", rows, _STRAIGHT_TRANSIENT, (0,), opt.window)]
    sway_yaw_groups = [_segment_group("steady turns", rows, _TURN, (1, 2)),
                       _sample_group("turn transients", rows, _TURN_TRANSIENT, (1, 2), opt.window)]
    held = (HELM_DELAY,) if delay_propagated else ()
    for _ in range(passes):
        surge = _solve(surge_groups, surge_free, theta, propagate=held, covariance=covariance)
        theta = surge.theta
        sway_yaw = _solve(sway_yaw_groups, sway_yaw_free, theta, propagate=("m11",) + held, covariance=covariance)
        theta = sway_yaw.theta
    j = sway_yaw.d_theta_d["m11"]
    i = surge_free.index("m11")
    sway_yaw_cov = sway_yaw.cov + np.outer(j, j) * surge.cov[i, i]
    return surge_groups, sway_yaw_groups, surge, sway_yaw, sway_yaw_cov


def _delay_step(rows: _Rows, opt: FitOptions, surge_free: tuple[str, ...], sway_yaw_free: tuple[str, ...],
                theta: np.ndarray) -> dict[str, tuple[float, float]]:
    """Gauss-Newton step of the helm delay [s] from each step's rows, with its variance [s^2].

    The delay's column is fitted with each step's coefficients (it correlates with the inertia terms:
    a late helm looks like more inertia), so each step's estimate and sandwich variance already account
    for its coefficients; the two steps' rows are disjoint. One pass: the second pass of the fit only
    moves the tiny Coriolis terms of the straight runs.
    """
    _, _, surge, sway_yaw, sway_yaw_cov = _steps(rows, opt, surge_free + (HELM_DELAY,),
                                                 sway_yaw_free + (HELM_DELAY,), theta, passes=1)
    k = _IDX[HELM_DELAY]
    return {"straight runs": (float(surge.theta[k]), float(surge.cov[-1, -1])),
            "turns": (float(sway_yaw.theta[k]), float(sway_yaw_cov[-1, -1]))}


def _residual_levels(groups: Sequence[_Group], solution: _Solution) -> tuple[np.ndarray, np.ndarray]:
    """(residual rms per group and equation, rows of each) of a solution, flattened alike."""
    nonempty = [g for g in groups if g.a.shape[0]]
    rms = np.concatenate([np.ravel(x) for x in solution.rms])
    rows = np.concatenate([np.full(len(g.equations), float(g.a.shape[0])) for g in nonempty])
    return rms, rows


def _check_wind(rows: _Rows, opt: FitOptions, surge_free: tuple[str, ...], sway_yaw_free: tuple[str, ...],
                theta: np.ndarray, logged: tuple[Sequence[_Group], _Solution, Sequence[_Group], _Solution]) -> None:
    """Refuse the wind columns when another convention (:data:`_WIND_CONVENTIONS`) fits the motion much
    better: the residual levels, averaged geometrically over the groups and equations weighted by their
    rows (so the few steady-segment rows, which a fit can nearly match whatever the wind, weigh little),
    below :data:`_WIND_RESIDUAL_RATIO` of those of the wind as logged.

    The wind cannot be checked against the kinematics (a true wind reversed or mirrored is as steady as
    the right one), but its load can against the motion: on simulated trials in 1-3 m/s of wind, the
    reversed or mirrored wind leaves residuals 2 to 5 times larger than the right one, larger than no
    wind at all.
    """
    ref, n = np.concatenate([_residual_levels(*logged[:2]), _residual_levels(*logged[2:])], axis=1)
    best = (math.inf, "")
    for key, _, message in _WIND_CONVENTIONS:
        alt_rows = dataclasses.replace(rows, tau=rows.tau_alternatives[key])
        sg, yg, surge, sway_yaw, _ = _steps(alt_rows, opt, surge_free, sway_yaw_free, theta, passes=1,
                                            covariance=False)
        alt = np.concatenate([_residual_levels(sg, surge)[0], _residual_levels(yg, sway_yaw)[0]])
        ratio = float(np.exp(np.sum(n * np.log(np.maximum(alt, 1e-12) / np.maximum(ref, 1e-12))) / np.sum(n)))
        best = min(best, (ratio, message))
    if best[0] < _WIND_RESIDUAL_RATIO:
        raise ValueError(f"the logs fail the unit checks (fix them, or skip the checks: --no-checks, checks=False):"
                         f"\n  {best[1]}: the motion fits that with residuals {best[0]:.2f}x those of the wind as "
                         f"logged")


def fit_logs(logs: Sequence[ManeuverLog], base: BoatParams = PREMIER_INTRIGUE,
             options: FitOptions = FitOptions(), name: str | None = None,
             fixed: dict[str, float] | None = None, helm_delay: float | None = None,
             checks: bool = True) -> FitResult:
    """Identify the 14 coefficients of Table I, and the helm's delay, from ``logs`` (see the module docstring).

    ``base`` supplies what the identification takes as known (propulsion, lever arms, windage) and every
    field of the returned :attr:`FitResult.params` that is not identified. ``fixed`` holds coefficients
    at given values instead of fitting them (e.g. ``{"m23": 0.0}`` from a hull-form estimate, since m23
    is not identifiable from maneuvers; by default everything is fitted).

    ``helm_delay`` [s]: how late the helm channels (``n_rpm``, ``alpha``, ``gear``) are logged against the
    motion, i.e. the helm's value at time t is the one logged at t + helm_delay (negative: logged early).
    ``None`` (default) fits it: Gauss-Newton on the delay's column of the rows (the rate of the filtered
    propulsion force), the helm re-interpolated at each iterate, both steps' estimates combined by inverse
    variance; its standard error (sandwich, as the coefficients') is propagated into the coefficients'.
    A number holds it there (0: the channels are time-aligned).

    ``checks`` runs :func:`~.checks.check_logs` first (units and conventions against the track).
    Raises ``ValueError`` when a check fails or when the data cannot determine the coefficients, naming
    the columns or the maneuvers.
    """
    start = time.perf_counter()
    if not logs:
        raise ValueError("no logs given")
    fixed = dict(fixed or {})
    unknown = sorted(set(fixed) - set(PARAM_NAMES))
    if unknown:
        raise ValueError(f"cannot fix {', '.join(unknown)}: only {', '.join(PARAM_NAMES)} are identified"
                         + (" (the helm delay is given as helm_delay)" if HELM_DELAY in unknown else ""))
    bad = {k: v for k, v in fixed.items() if not math.isfinite(float(v))}
    if bad:
        raise ValueError(f"fixed coefficients must be finite, got {bad}")
    if "m11" in fixed:
        raise ValueError("m11 cannot be fixed: it is the surge step's own inertia (fit it from straight runs)")
    if helm_delay is not None and (isinstance(helm_delay, bool) or not isinstance(helm_delay, (int, float))
                                   or not math.isfinite(helm_delay) or abs(helm_delay) > MAX_HELM_DELAY):
        raise ValueError(f"helm_delay must be a number of seconds within +-{MAX_HELM_DELAY:g}, got {helm_delay!r}")
    if checks:
        check_logs(logs)
    surge_free = tuple(c for c in SURGE if c not in fixed)
    sway_yaw_free = tuple(c for c in SWAY_YAW if c not in fixed)
    opt = options
    total = float(sum(log.duration for log in logs))
    theta = np.zeros(len(_COLUMNS))   # the delay's entry stays 0: the helm is shifted to the current delay
    for c, value in fixed.items():
        theta[_IDX[c]] = float(value)

    alternatives = checks and any(log.has_wind for log in logs)
    fit_delay = helm_delay is None
    delay = 0.0 if fit_delay else float(helm_delay)
    delay_var = 0.0
    by_step: dict[str, tuple[float, float]] = {}
    chunks = _chunk_data(logs, base, opt, wind_alternatives=alternatives)
    wind_used = any(log.has_wind for log in logs)
    for iteration in range(_DELAY_ITERATIONS):
        rows = _prepare(chunks, base, opt, delay)
        if iteration == 0:
            _check_coverage(rows, opt, total)
        if not fit_delay:
            break
        estimates = {k: (e, var) for k, (e, var) in _delay_step(rows, opt, surge_free, sway_yaw_free, theta).items()
                     if math.isfinite(var) and var > 0.0}
        if not estimates:   # pragma: no cover - the coverage check requires helm transients
            raise ValueError("the helm delay cannot be fitted: no helm transients; give it (--helm-delay)")
        weight = sum(1.0 / var for _, var in estimates.values())
        step = sum(e / var for e, var in estimates.values()) / weight
        delay_var = 1.0 / weight
        by_step = {k: (delay + e, math.sqrt(var)) for k, (e, var) in estimates.items()}
        # (the rows' classification moves with the helm, which can leave a jitter of a few samples' worth)
        tol = max(_DELAY_TOL, _DELAY_TOL_SE * math.sqrt(delay_var))
        if abs(step) < tol or (iteration == _DELAY_ITERATIONS - 1 and abs(step) < 10 * tol):
            break
        if iteration == _DELAY_ITERATIONS - 1 or abs(delay + step) > MAX_HELM_DELAY:
            raise ValueError(f"the helm delay does not converge (last estimate {1e3 * (delay + step):+.1f} ms, "
                             f"limit +-{1e3 * MAX_HELM_DELAY:g} ms): check that t_s of the helm and of the "
                             f"motion are one clock, or give the delay (--helm-delay)")
        delay += step

    surge_groups, sway_yaw_groups, surge, sway_yaw, sway_yaw_cov = _steps(
        rows, opt, surge_free, sway_yaw_free, theta, delay_propagated=fit_delay)
    if alternatives:
        _check_wind(rows, opt, surge_free, sway_yaw_free, theta, (surge_groups, surge, sway_yaw_groups, sway_yaw))
    theta = sway_yaw.theta
    surge_cov = surge.cov
    if fit_delay:
        # The coefficients were fitted with the delay held at its estimate: add its uncertainty (first
        # order; in the sway/yaw step also through m11, which moves with the delay too).
        j_surge = surge.d_theta_d[HELM_DELAY]
        j_sway_yaw = sway_yaw.d_theta_d[HELM_DELAY] + sway_yaw.d_theta_d["m11"] * j_surge[surge_free.index("m11")]
        surge_cov = surge_cov + np.outer(j_surge, j_surge) * delay_var
        sway_yaw_cov = sway_yaw_cov + np.outer(j_sway_yaw, j_sway_yaw) * delay_var

    coefficients: dict[str, Coefficient] = {}
    for step_name, free, cov in (("surge", surge_free, surge_cov), ("sway/yaw", sway_yaw_free, sway_yaw_cov)):
        for i, c in enumerate(free):
            unit = BoatParams.__dataclass_fields__[c].metadata["unit"]
            coefficients[c] = Coefficient(c, float(theta[_IDX[c]]), math.sqrt(max(float(cov[i, i]), 0.0)),
                                          unit, step_name)
    for c, value in fixed.items():
        coefficients[c] = Coefficient(c, float(value), 0.0, BoatParams.__dataclass_fields__[c].metadata["unit"],
                                      "fixed")
    coefficients = {c: coefficients[c] for c in PARAM_NAMES}
    delay_coef = Coefficient(HELM_DELAY, delay, math.sqrt(delay_var), "s", "fitted" if fit_delay else "fixed")
    groups = []
    for step_name, gs, sol in (("surge", surge_groups, surge), ("sway/yaw", sway_yaw_groups, sway_yaw)):
        nonempty = [g for g in gs if g.a.shape[0]]
        for g, rms in zip(nonempty, sol.rms):
            groups.append(RowGroup(step_name, g.name, int(g.a.shape[0]), g.seconds, tuple(float(x) for x in rms),
                                   tuple(_EQ_NAMES[e] for e in g.equations)))
    conds = {"surge (weighted, all rows)": surge.cond, "sway/yaw (weighted, all rows)": sway_yaw.cond,
             "steady surge damping [u, |u|u]": _damping_condition(surge_groups[:1], 0, ("Xu", "Xuu")),
             "steady sway damping [v, |v|v, r]": _damping_condition(sway_yaw_groups[:1], 1, ("Yv", "Yvv", "Yr")),
             "steady yaw damping [v, |v|v, r, |r|r]": _damping_condition(sway_yaw_groups[:1], 2,
                                                                          ("Nv", "Nvv", "Nr", "Nrr"))}
    values = {c: float(theta[_IDX[c]]) for c in PARAM_NAMES}
    params, params_error = None, None
    try:
        params = base.replace(name=name or f"{base.name} (identified)", **values)
    except ValueError as exc:
        params_error = (f"the identified coefficients are not a valid boat ({exc}): the fit is biased (check "
                        f"the helm delay, the wind's convention and the units) or the logs do not excite the "
                        f"dynamics enough (condition numbers: "
                        + ", ".join(f"{k} {v:.3g}" for k, v in conds.items()) + ")")
    steady = {"straight": len({s for s in rows.segment[rows.kind == _STRAIGHT]}),
              "turn": len({s for s in rows.segment[rows.kind == _TURN]})}
    return FitResult(params=params, params_error=params_error, coefficients=coefficients, groups=tuple(groups), condition_numbers=conds,
                     steady_segments=steady, logs=tuple(log.name for log in logs), duration=total,
                     wind_corrected=wind_used, fit_seconds=time.perf_counter() - start, options=opt,
                     helm_delay=delay_coef, helm_delay_by_step=by_step)


def _check_coverage(rows: _Rows, opt: FitOptions, total: float) -> None:
    """Clear errors when a step has no data, naming the maneuvers that supply it."""
    usable = float(rows.dt[rows.kind != _UNUSED].sum())
    if usable < 60.0:
        raise ValueError(f"too little data: {usable:.0f} s of usable rows in {total:.0f} s of logs (moving "
                         f"faster than {opt.min_speed:g} m/s); the fit needs minutes of straight runs, steady "
                         f"turns and zigzags")
    straight = sorted({s for s in rows.segment[rows.kind == _STRAIGHT]})
    speeds = sorted(abs(rows.seg_speed[s]) for s in straight)
    distinct = [x for i, x in enumerate(speeds) if i == 0 or x > 1.15 * speeds[i - 1]]
    if len(distinct) < 2:
        raise ValueError(f"no steady straight runs at two or more speeds ({len(straight)} steady straight "
                         f"segment(s) found, at {', '.join(f'{x:.2f}' for x in speeds) or 'no'} m/s): X_u and "
                         f"X_|u|u need straight runs (azimuth 0) held at constant RPM for at least "
                         f"{opt.steady_min:g} s after the speed settles, at a low and a high RPM")
    turns = sorted({s for s in rows.segment[rows.kind == _TURN]})
    # distinct steady turns: direction of travel, and azimuth to the degree (a long hold gives several
    # segment rows of one condition)
    conditions = {(rows.seg_speed[s] > 0, round(math.degrees(rows.seg_alpha[s]))) for s in turns}
    if len(conditions) < 4:
        raise ValueError(f"only {len(conditions)} distinct steady turn(s) found: Y_v, Y_|v|v, Y_r, N_v, N_|v|v, "
                         f"N_r and N_|r|r need steady turns (constant RPM and azimuth held for at least "
                         f"{opt.steady_min:g} s after the turn settles) at several azimuths and speeds, ahead "
                         f"and astern")
    if float(rows.dt[rows.kind == _STRAIGHT_TRANSIENT].sum()) < 10.0:
        raise ValueError("no straight-run transients: m11 needs RPM steps or a coast-down (neutral) on a "
                         "straight course")
    if float(rows.dt[rows.kind == _TURN_TRANSIENT].sum()) < 30.0:
        raise ValueError("too few turning transients: m22, m23, m32 and m33 need zigzags or azimuth steps")


# ------------------------------------------------------------------------------------------- reporting
def format_report(result: FitResult, truth: BoatParams | None = None, helm_delay_truth: float | None = None) -> str:
    """The coefficient table with standard errors (and errors against ``truth``; for the helm delay
    against ``helm_delay_truth`` [s], in ms), the delay from each step, residuals, conditions."""
    head = f"{'coef':<10} {'value':>12} {'std err':>10} {'(rel)':>8}  {'unit':<9} {'step':<9}"
    if truth is not None:
        head += f" {'truth':>12} {'error':>8}"
    lines = [f"identified from {len(result.logs)} log(s), {result.duration / 60:.1f} min"
             + (", wind load from the measured wind where logged, still air elsewhere" if result.wind_corrected
                else ", no wind logged: still air assumed")
             + f"; {result.steady_segments['straight']} steady straight and {result.steady_segments['turn']}"
             f" steady turn segments; fit {result.fit_seconds:.2f} s", "", head]
    for c, k in result.coefficients.items():
        line = (f"{c:<10} {k.value:>12.6g} {k.std_error:>10.3g} {100 * k.relative_error:>7.2f}%  {k.unit:<9} "
                f"{k.step:<9}")
        if truth is not None:
            t = getattr(truth, c)
            line += f" {t:>12.6g} " + (f"{100 * (k.value - t) / abs(t):>+7.2f}%" if t != 0 else f"{'n/a':>8}")
        lines.append(line)
    d = result.helm_delay
    rel = f"{100 * d.relative_error:>7.2f}%" if d.value and d.std_error else f"{'-':>8}"
    line = f"{HELM_DELAY:<10} {d.value:>12.4g} {d.std_error:>10.3g} {rel}  {'s':<9} {d.step:<9}"
    if truth is not None and helm_delay_truth is not None:
        line += f" {helm_delay_truth:>12.4g} {1e3 * (d.value - helm_delay_truth):>+5.1f} ms"
    lines.append(line)
    if d.step == "fitted":
        parts = ", ".join(f"{k} {1e3 * v:+.1f} +- {1e3 * se:.1f} ms"
                          for k, (v, se) in result.helm_delay_by_step.items())
        lines += ["", f"helm delay {1e3 * d.value:+.1f} +- {1e3 * d.std_error:.1f} ms (1-sigma; from {parts}): the "
                      f"helm channels are read that much later than logged; --helm-delay S holds it"]
    else:
        lines += ["", f"helm delay held at {1e3 * d.value:+.1f} ms (not fitted)"]
    lines += ["", f"{'step':<9} {'rows of':<20} {'rows':>6} {'seconds':>8}  residual rms (of segment means or "
              f"of filtered samples)"]
    for g in result.groups:
        res = ", ".join(f"{e} {x:.3g} {_UNITS[_EQ_NAMES.index(e)]}" for e, x in zip(g.equations, g.residual_rms))
        lines.append(f"{g.step:<9} {g.name:<20} {g.rows:>6} {g.seconds:>8.1f}  {res}")
    lines += ["", "condition numbers (column-normalised regressors):"]
    lines += [f"  {k:<40} {v:9.3g}" for k, v in result.condition_numbers.items()]
    if result.params is None:
        lines += ["", f"NOT A BOAT: {result.params_error}"]
    return "\n".join(lines)


def write_boat_toml(path: str | os.PathLike[str], result: FitResult) -> None:
    """Write the identified boat as TOML that :meth:`BoatParams.from_toml` loads, atomically.

    Identified fields carry their standard error in the comment; the others are the base boat's. A
    ``[sysid]`` table after ``[boat]`` holds the helm delay and its standard error [s]. The file is
    written under a temporary name, read back and compared, and only then renamed to ``path``.
    """
    p = result.params
    if p is None:
        raise ValueError(f"{os.fspath(path)}: not written: {result.params_error}")
    lines = ["# ATLS-Gym boat parameters written by `atls sysid fit` (SI units, angles in rad, engine RPM)",
             f"# identified from {len(result.logs)} log(s), {result.duration / 60:.1f} min: {', '.join(result.logs)}",
             "[boat]"]
    for f in fields(p):
        value = getattr(p, f.name)
        unit = f.metadata.get("unit", "")
        if f.name == "name":
            lines.append(f"name = {toml_string(value)}")
        elif f.name in result.coefficients and result.coefficients[f.name].step == "fixed":
            lines.append(f"{f.name} = {value!r}  # [{unit}] held fixed by the user, not identified")
        elif f.name in result.coefficients:
            k = result.coefficients[f.name]
            lines.append(f"{f.name} = {value!r}  # [{unit}] identified ({k.step}), std error {k.std_error:.3g}")
        else:
            lines.append(f"{f.name} = {value!r}  # [{unit}] {f.metadata.get('source', '')}".rstrip())
    d = result.helm_delay
    lines += ["", "# How late the logs' helm channels (n_rpm, alpha_rad, gear) were against the motion: a property of",
              "# the logger, not of the boat (BoatParams does not read this table).",
              "[sysid]",
              f"helm_delay = {d.value!r}  # [s] " + (f"fitted, std error {d.std_error:.3g}" if d.step == "fitted"
                                                    else "given, not fitted"),
              f"helm_delay_std_error = {d.std_error!r}  # [s]"]
    path = os.fspath(path)
    tmp = f"{path}.tmp-{os.getpid()}"
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write("\n".join(lines) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        if BoatParams.from_toml(tmp) != p:  # pragma: no cover - a formatting bug must never reach the file
            raise ValueError(f"{path}: the file written does not load back to the identified parameters")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
