"""Simulated sea trials for system identification: the paper's maneuver set, in open water.

The paper identified Table I from straight runs, steady turns and zigzags, forward and reverse, over a
diverse range of speeds (section II-C). :func:`paper_maneuvers` is that programme as helm commands;
:func:`simulate_maneuver` flies one maneuver with the boat model of :mod:`atls_gym.dynamics` (RK4,
0.02 s steps), the engine lag and steering rate of :func:`atls_gym.propulsion.actuator_step`, and light
gusty wind (:func:`atls_gym.wind.gauss_markov_step`), and records a :class:`~.log_format.ManeuverLog` at
10 Hz as a real boat would log it: INS values with sensor noise (:class:`SensorNoise`), the helm's actual
RPM and azimuth (not the commands), and the anemometer converted to true wind.

The pose is in a local level frame (x, y, psi CCW; the trailer-frame conventions of DESIGN.md section 2
with an arbitrary origin): maneuvers cover hundreds of metres of open water, far from any trailer.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields, replace
from typing import Sequence

import numpy as np

from ..dynamics import step
from ..params import PREMIER_INTRIGUE, BoatParams
from ..propulsion import actuator_step
from ..wind import GustModel, apparent_wind, gauss_markov_step, gusty_wind
from .log_format import ManeuverLog, true_wind_from_apparent, write_log

__all__ = ["SensorNoise", "WindConditions", "CALM", "Segment", "Maneuver", "paper_maneuvers", "short_maneuvers",
           "MANEUVER_SETS", "simulate_maneuver", "simulate_maneuvers", "write_maneuvers", "LOG_RATE_HZ"]

LOG_RATE_HZ = 10.0
"""Log rate [Hz] (the paper's system rate)."""
# Integration steps per log interval (0.02 s), for dynamics and actuators alike. A real boat is continuous
# and the fit reads the logged RPM/azimuth as continuous signals, so each step applies the mean of the
# actuator over the step and the wind at its midpoint. Holding the control (zero-order hold at 0.05 s)
# made the simulated world differ from its own logs by 20 N m rms of yaw moment at the true parameters,
# which the fit absorbed as inertia (m32 off by ~9 %); with the mean over 0.02 s steps it is ~1 N m.
_SUBSTEPS = 5


@dataclass(frozen=True)
class SensorNoise:
    """White Gaussian noise (standard deviations) on each logged value, all sensors in one place.

    Defaults are GNSS/INS grade, the order of magnitude that dual-antenna GNSS/INS datasheets quote
    (e.g. VectorNav VN-300, SBG Ellipse-D: heading 0.2-0.3 deg, velocity 0.03-0.05 m/s) and an
    ultrasonic anemometer (e.g. Gill WindSonic: ~2 % speed, 2-3 deg direction), matching the anemometer
    noise of the env's sensor model (:class:`atls_gym.sensors.SensorParams`). White noise is a
    simplification: an INS error is correlated in time. The localization issue may refine this.
    """

    position: float = 0.10
    """Position [m] per axis (between RTK, ~0.02 m, and SBAS GNSS, ~0.5 m). The fit uses the track
    for the low-frequency part of the velocities (long averages), the INS velocities for the rest."""
    heading: float = math.radians(0.2)
    """Heading [rad] (dual-antenna GNSS/INS)."""
    velocity: float = 0.03
    """Surge and sway velocity [m/s] (GNSS/INS)."""
    yaw_rate: float = math.radians(0.2)
    """Yaw rate [rad/s] (MEMS gyro, filtered)."""
    rpm: float = 5.0
    """Engine speed as the helm reports it [RPM]."""
    azimuth: float = math.radians(0.2)
    """Steering angle sensor [rad]."""
    wind_speed: float = 0.3
    """Apparent wind speed at the anemometer [m/s]."""
    wind_angle: float = math.radians(3.0)
    """Apparent wind angle at the anemometer [rad]."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0:
                raise ValueError(f"SensorNoise.{f.name} must be a finite number >= 0, got {value!r}")

    def scaled(self, factor: float) -> "SensorNoise":
        """Every standard deviation multiplied by ``factor`` (0 gives perfect sensors)."""
        if not (math.isfinite(factor) and factor >= 0):
            raise ValueError(f"noise factor must be a finite number >= 0, got {factor!r}")
        return replace(self, **{f.name: getattr(self, f.name) * factor for f in fields(self)})


@dataclass(frozen=True)
class WindConditions:
    """Light gusty wind for a trial: each maneuver draws a mean speed and a direction, then gusts.

    ``speed_range`` [m/s] bounds the uniform draw of the mean speed (``(0, 0)`` for calm); the direction
    is uniform on the circle; ``gusts`` the Gauss-Markov gust model of :mod:`atls_gym.wind`.
    """

    speed_range: tuple[float, float] = (1.0, 3.0)
    gusts: GustModel = field(default_factory=GustModel)

    def __post_init__(self) -> None:
        lo, hi = self.speed_range
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
            raise ValueError(f"WindConditions.speed_range must be 0 <= low <= high, got {self.speed_range!r}")


CALM = WindConditions(speed_range=(0.0, 0.0))


@dataclass(frozen=True)
class Segment:
    """One helm command held for ``duration`` [s]: engine speed ``rpm`` [RPM] and azimuth [deg].

    With ``zigzag`` [deg] set, the azimuth is ``+-azimuth`` and flips each time the heading has moved
    ``zigzag`` degrees from the segment's initial heading to the side the current azimuth drives it
    (a ``azimuth``/``zigzag`` zigzag test, e.g. 20/20).
    """

    duration: float
    rpm: float
    azimuth: float = 0.0
    zigzag: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"Segment.duration must be positive [s], got {self.duration!r}")
        if not (math.isfinite(self.rpm) and math.isfinite(self.azimuth)):
            raise ValueError(f"Segment rpm and azimuth must be finite, got {self.rpm!r}, {self.azimuth!r}")
        if self.zigzag is not None and not (math.isfinite(self.zigzag) and self.zigzag > 0):
            raise ValueError(f"Segment.zigzag must be a positive heading change [deg], got {self.zigzag!r}")


@dataclass(frozen=True)
class Maneuver:
    """A named sequence of :class:`Segment` flown from rest; ``kind`` is straight, turn or zigzag."""

    name: str
    kind: str
    segments: tuple[Segment, ...]

    def __post_init__(self) -> None:
        if self.kind not in ("straight", "turn", "zigzag"):
            raise ValueError(f"Maneuver.kind must be straight, turn or zigzag, got {self.kind!r}")
        if not self.segments:
            raise ValueError(f"maneuver {self.name!r} has no segments")

    @property
    def duration(self) -> float:
        """Total duration [s]."""
        return float(sum(s.duration for s in self.segments))


def _straight(name: str, rpms: Sequence[float], holds: Sequence[float]) -> Maneuver:
    return Maneuver(name, "straight", tuple(Segment(h, n) for n, h in zip(rpms, holds)))


def _turns(name: str, rpm: float, lead_in: float, azimuths: Sequence[float], hold: float) -> Maneuver:
    return Maneuver(name, "turn", (Segment(lead_in, rpm),) + tuple(Segment(hold, rpm, a) for a in azimuths))


def _zigzag(name: str, rpm: float, lead_in: float, azimuth: float, heading: float, duration: float) -> Maneuver:
    return Maneuver(name, "zigzag", (Segment(lead_in, rpm), Segment(duration, rpm, azimuth, heading)))


def paper_maneuvers() -> tuple[Maneuver, ...]:
    """The identification programme (9.9 min): straight runs with a crash stop, steady turns, zigzags;
    ahead and astern.

    Why this shape (measured with the Fisher information of the fit: the gain in 1/SE^2 per minute of
    each maneuver, adding it to or leaving it out of the programme, over six seeds):

    * straight runs hold the slowest speed in gear (680 RPM, just above the 630 RPM neutral threshold,
      ~1.3 m/s) for long, because X_u u is only a tenth of the drag there and less at speed, then a high
      RPM for X_|u|u (28 s: X_|u|u's error reaches X_u ninefold, X_u = (T - X_|u|u u^2) / u at low speed),
      then a crash stop (full RPM the other way for 12 s) and a coast-down in neutral; astern likewise.
      The crash stop carries m11: thrust and drag decelerate the boat together, |u_dot| ~ 1 m/s^2 for
      several seconds, and 48 s of reversals alone give m11 to ~0.1 % (X_u, X_|u|u known) where a whole
      2-minute straight run without one gives ~0.3 %, and an 8 s lead-in from rest ~0.4 %.
      m11 matters beyond surge: in a turn at speed m11 u r is ~20 times Y_r r, so the error of m11 reaches
      Y_r about tenfold (the slope measured over 30 seeds). The crash stop relies on the propulsion model
      (K_T, no dependence on the advance ratio) holding while the thrust opposes the motion, as the paper's
      model assumes; on a real boat, check the surge residuals of these rows;
    * steady turns carry most of the sway/yaw damping information, ahead and astern: astern the sway/yaw
      ratio v/r has the other sign, which decorrelates v from r, and u r from r (m23 and the Coriolis
      terms); several azimuths of both signs give the |v|v, |r|r terms. Y_r, the hardest of them, gains
      most per minute from turns at a low speed ahead (900 RPM: there m11 u r is a smaller multiple of
      Y_r r) and from long holds at full lock at speed astern;
    * the azimuth steps between turn holds and the zigzags are the transients for m22, m32 and m33, and
      they carry damping information too; 35/15 zigzags carried more per minute than 20/20 (m32, Y_r);
    * engine speeds stay above neutral and azimuths within the 35 deg lock.

    Against the earlier programme (turns at 2000, 1300 ahead and 1800, 1400, 1000 astern; zigzags at
    2000, 1400 ahead and 1800, 1300 astern; coast-downs without a crash stop), the turns at 1300 ahead and
    1400 astern and the zigzags at 2000 ahead and 1300 astern, the lowest information per minute for
    Y_r and m32, gave their time to the crash stops, the low-speed turns and zigzag ahead and the
    full-lock turns astern. Over the 30 seeds of ``benchmarks/sysid_accuracy.py`` (100-109) and its
    hold-out (200-219), the mean standard error of m11 fell from 0.15 to 0.11 %, of Y_r from 2.4 to
    1.8 % and of X_u from 3.4 to 3.1 % (m32 stays at 3.2 %), the rms error of Y_r from 2.8 to 1.6 %,
    and every damping coefficient is within 5 % in all 30 trials (before: 28).

    A turn hold of 12 s at speed leaves ~3 s of steady turn after the settling and the 4 s filter
    window (~5 s at 1000 RPM), one of 16 s ~8 s; each straight hold keeps its speed long enough to
    settle (the surge time constant m11/d11 is ~7 s at low speed).
    """
    return (
        _straight("straight_ahead", (680, 2000, -1800, 0), (65, 28, 12, 25)),
        _straight("straight_astern", (-680, -1800, 2000, 0), (65, 28, 12, 25)),
        _turns("turns_ahead_2000", 2000, 8, (15, -35, 30, -20), 12),
        _turns("turns_ahead_900", 900, 8, (35, -35, 25), 14),
        _turns("turns_astern_1800", -1800, 8, (-15, 35, -30, 20), 12),
        _turns("turns_astern_1800_lock", -1800, 8, (35, -35), 16),
        _turns("turns_astern_1000", -1000, 8, (25, -35), 12),
        _zigzag("zigzag_ahead_1400", 1400, 8, 35, 15, 26),
        _zigzag("zigzag_ahead_900", 900, 8, 35, 15, 26),
        _zigzag("zigzag_astern_1800", -1800, 8, 35, 15, 26),
    )


def short_maneuvers() -> tuple[Maneuver, ...]:
    """A 4-minute subset for quick checks and tests (fewer holds: larger standard errors)."""
    return (
        _straight("straight_ahead", (680, 2000, 0), (30, 24, 15)),
        _straight("straight_astern", (-680, -1800), (30, 24)),
        _turns("turns_ahead_2000", 2000, 8, (15, -35, 30), 12),
        _turns("turns_astern_1800", -1800, 8, (-15, 35, -30), 12),
        _zigzag("zigzag_ahead_1400", 1400, 8, 35, 15, 24),
    )


MANEUVER_SETS = {"paper": paper_maneuvers, "short": short_maneuvers}
"""Named maneuver programmes (``atls sysid maneuvers --set``)."""


def simulate_maneuver(maneuver: Maneuver, params: BoatParams = PREMIER_INTRIGUE,
                      noise: SensorNoise = SensorNoise(), wind: WindConditions = WindConditions(),
                      rng: np.random.Generator | None = None, helm_delay: float = 0.0) -> ManeuverLog:
    """Fly ``maneuver`` from rest in open water and return its 10 Hz log (noisy, as a boat logs it).

    The boat starts at the origin with a random heading, engines in neutral. Truth is integrated with
    :func:`atls_gym.dynamics.step` (RK4) and the engines follow the helm through
    :func:`atls_gym.propulsion.actuator_step`, both every 0.02 s; the wind gusts (a Gauss-Markov step,
    :func:`atls_gym.wind.gauss_markov_step`, every 0.1 s, interpolated in between) around a mean drawn
    from ``wind``, composed as the env's simulator composes them (:func:`atls_gym.wind.gusty_wind`).
    Everything random comes from ``rng``.

    ``helm_delay`` [s] logs the helm channels (``n_rpm``, ``alpha``) that much late against the motion,
    as when the helm and the INS are logged on different clocks: the value logged at time t is the
    helm's at t - helm_delay (interpolated between log samples; before the start the engines are at
    rest). The motion is the same whatever the delay.
    """
    rng = np.random.default_rng() if rng is None else rng
    return _simulate([maneuver], params, noise, wind, [rng], helm_delay)[0]


def _simulate(maneuvers: Sequence[Maneuver], params: BoatParams, noise: SensorNoise, wind: WindConditions,
              rngs: Sequence[np.random.Generator], helm_delay: float = 0.0) -> list[ManeuverLog]:
    """Fly all maneuvers at once (one batched state), each with its own random stream.

    Each maneuver draws from its ``rng`` in a fixed order (heading, wind, gusts, then sensor noise), so
    its log does not depend on which other maneuvers share the batch.
    """
    if isinstance(helm_delay, bool) or not isinstance(helm_delay, (int, float)) or not math.isfinite(helm_delay) \
            or abs(helm_delay) > 1.0:
        raise ValueError(f"helm_delay must be a number of seconds within +-1 s, got {helm_delay!r}")
    b = len(maneuvers)
    dt_log = 1.0 / LOG_RATE_HZ
    h = dt_log / _SUBSTEPS
    n_rows = np.array([int(round(m.duration * LOG_RATE_HZ)) + 1 for m in maneuvers])
    length = int(n_rows.max())
    state = np.zeros((b, 6))
    g = wind.gusts
    mean_speed, mean_from, gust_xi, gust = np.zeros(b), np.zeros(b), [], np.zeros((b, 2))
    for i, rng in enumerate(rngs):
        state[i, 2] = rng.uniform(-math.pi, math.pi)
        mean_speed[i] = rng.uniform(*wind.speed_range)
        mean_from[i] = rng.uniform(-math.pi, math.pi)
        # start the gusts in their stationary distribution; then one draw per log step
        gust[i] = (g.speed_sigma * rng.standard_normal(), g.direction_sigma * rng.standard_normal())
        gust_xi.append(rng.standard_normal((n_rows[i], 2)))
    rpm, alpha = np.zeros(b), np.zeros(b)
    truth = np.empty((length, b, 6))
    act = np.empty((length, b, 2))
    wind_true = np.empty((length, b, 2))
    seg_ends = [np.cumsum([s.duration for s in m.segments]) for m in maneuvers]
    seg_index = np.full(b, -1)
    zig_sign, zig_last_side, zig_psi0 = np.ones(b), np.zeros(b), np.zeros(b)
    rpm_cmd, alpha_cmd = np.zeros(b), np.zeros(b)
    for k in range(length):
        ws, wf = gusty_wind(mean_speed, mean_from, mean_speed * gust[:, 0], gust[:, 1], np.inf)
        truth[k], act[k, :, 0], act[k, :, 1] = state, rpm, alpha
        wind_true[k, :, 0], wind_true[k, :, 1] = ws, wf
        if k == length - 1:
            break
        t = k * dt_log
        for i, m in enumerate(maneuvers):  # the helm: hold each segment's command; zigzag on heading
            j = min(int(np.searchsorted(seg_ends[i], t + 1e-9, side="right")), len(m.segments) - 1)
            seg = m.segments[j]
            if j != seg_index[i]:
                seg_index[i], zig_sign[i], zig_last_side[i], zig_psi0[i] = j, 1.0, 0.0, state[i, 2]
            rpm_cmd[i] = np.clip(seg.rpm, -params.rpm_max, params.rpm_max)
            a_cmd = math.radians(seg.azimuth)
            if seg.zigzag is not None:
                dev = state[i, 2] - zig_psi0[i]
                side = math.copysign(1.0, dev)
                # Flip when the heading is far enough out on a side other than the one of the last flip.
                if abs(dev) >= math.radians(seg.zigzag) and side != zig_last_side[i]:
                    zig_sign[i], zig_last_side[i] = -zig_sign[i], side
                a_cmd = zig_sign[i] * math.radians(seg.azimuth)
            alpha_cmd[i] = np.clip(a_cmd, -params.azimuth_max, params.azimuth_max)
        xi = np.array([x[min(k, len(x) - 1)] for x in gust_xi])
        gust_next = np.column_stack([
            gauss_markov_step(gust[:, 0], xi[:, 0], dt_log, g.speed_time_constant, g.speed_sigma),
            gauss_markov_step(gust[:, 1], xi[:, 1], dt_log, g.direction_time_constant, g.direction_sigma)])
        for j in range(_SUBSTEPS):
            # A real boat's engines and wind change continuously, not in steps: apply the actuator mean
            # over the substep and the wind interpolated to its midpoint (a zero-order hold here would be
            # a lag of half a step that the fit, seeing a continuous world, would misread as inertia).
            rpm_new, alpha_new = actuator_step(rpm, alpha, rpm_cmd, alpha_cmd, h, params)
            f = (j + 0.5) / _SUBSTEPS
            gs = (1.0 - f) * gust + f * gust_next
            wind_now = gusty_wind(mean_speed, mean_from, mean_speed * gs[:, 0], gs[:, 1], np.inf)
            control = np.stack([0.5 * (rpm + rpm_new), 0.5 * (alpha + alpha_new)], axis=-1)
            state = step(state, control, params, wind=wind_now, dt=h)
            rpm, alpha = rpm_new, alpha_new
        gust = gust_next
    return [_measure(m, truth[:n, i], act[:n, i], wind_true[:n, i], noise, rngs[i], params, helm_delay)
            for i, (m, n) in enumerate(zip(maneuvers, n_rows))]


def _measure(maneuver: Maneuver, truth: np.ndarray, act: np.ndarray, wind_true: np.ndarray,
             noise: SensorNoise, rng: np.random.Generator, params: BoatParams,
             helm_delay: float = 0.0) -> ManeuverLog:
    n = truth.shape[0]
    t = np.arange(n) / LOG_RATE_HZ
    if helm_delay:
        # (the boat starts at rest in neutral, so before t = 0 the helm held its first value)
        act = np.column_stack([np.interp(t - helm_delay, t, act[:, j]) for j in range(act.shape[1])])

    def noisy(values: np.ndarray, sigma: float) -> np.ndarray:
        return values + sigma * rng.standard_normal(values.shape)

    x, y = noisy(truth[:, 0], noise.position), noisy(truth[:, 1], noise.position)
    psi = np.angle(np.exp(1j * noisy(truth[:, 2], noise.heading)))  # a compass wraps to (-pi, pi]
    u, v = noisy(truth[:, 3], noise.velocity), noisy(truth[:, 4], noise.velocity)
    r = noisy(truth[:, 5], noise.yaw_rate)
    n_rpm, alpha = noisy(act[:, 0], noise.rpm), noisy(act[:, 1], noise.azimuth)
    # The anemometer sees the apparent wind from the true motion; the log holds it converted to true
    # wind with the (noisy) INS values, as a boat's wind instrument does.
    app_speed, app_angle = apparent_wind(truth[:, 3], truth[:, 4], truth[:, 2], wind_true[:, 0], wind_true[:, 1])
    app_speed = np.maximum(noisy(app_speed, noise.wind_speed), 0.0)
    app_angle = noisy(app_angle, noise.wind_angle)
    wind_speed, wind_from = true_wind_from_apparent(app_speed, app_angle, u, v, psi)
    meta = {"kind": maneuver.kind, "source": "atls sysid maneuvers (simulated)", "boat": params.name,
            "segments": "; ".join(f"{s.duration:g} s @ {s.rpm:g} RPM, {s.azimuth:g} deg"
                                  + (f" zigzag {s.zigzag:g} deg" if s.zigzag else "") for s in maneuver.segments)}
    if helm_delay:
        meta["helm_delay_s"] = f"{helm_delay:g} (simulated: n_rpm and alpha_rad logged this late)"
    return ManeuverLog(name=maneuver.name, t=t, x=x, y=y, psi=psi, u=u, v=v, r=r, n_rpm=n_rpm, alpha=alpha,
                       wind_speed=wind_speed, wind_from=np.angle(np.exp(1j * wind_from)), meta=meta)


def simulate_maneuvers(maneuvers: Sequence[Maneuver] | None = None, params: BoatParams = PREMIER_INTRIGUE,
                       noise: SensorNoise = SensorNoise(), wind: WindConditions = WindConditions(),
                       seed: int | None = 0, helm_delay: float = 0.0) -> list[ManeuverLog]:
    """Fly every maneuver (default :func:`paper_maneuvers`); maneuver i uses an independent stream of
    ``seed``, so adding a maneuver does not change the others. ``helm_delay`` [s]: the helm channels
    logged that much late (see :func:`simulate_maneuver`)."""
    maneuvers = paper_maneuvers() if maneuvers is None else tuple(maneuvers)
    streams = np.random.SeedSequence(seed).spawn(len(maneuvers))
    return _simulate(maneuvers, params, noise, wind, [np.random.default_rng(s) for s in streams], helm_delay)


def write_maneuvers(out_dir: str | os.PathLike[str], logs: Sequence[ManeuverLog]) -> list[str]:
    """Write each log to ``out_dir/<name>.csv`` (directory created if needed); returns the paths."""
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for log in logs:
        path = os.path.join(out_dir, f"{log.name}.csv")
        write_log(path, log)
        paths.append(path)
    return paths
