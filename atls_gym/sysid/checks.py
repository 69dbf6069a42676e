"""Unit and convention checks of maneuver logs against their own kinematics, run before a fit.

A log in the format's units and conventions (:mod:`.log_format`) obeys, whatever the boat:

* the track: the logged velocity rotated by the heading points along the position differences (this
  tells a heading in degrees, a compass heading or an offset axis, pooled over the logs), and the
  position differences rotated by the heading into the body frame are the logged body velocities over
  ground (``u_mps``, ``v_mps``: knots, km/h, a NED sway sign);
* the heading: its differences are the logged yaw rate (``r_radps``: deg/s, a clockwise gyro);
* angle ranges: steering angles within +-pi/2, headings and wind directions wrap by 2 pi (degrees),
  yaw rates below 3 rad/s; a signed ``n_rpm`` agrees with the ``gear``.

Each is compared on means over blocks of ~2 s (long enough that the position noise of a GNSS fix
averages down, short enough for the heading to change little within a block), and each mismatch
becomes one line naming the column and, where the ratio fits one, the likely unit: "u_mps looks like
knots: 1.94x the track speed". Blocks without motion (or a log without turns, for the yaw rate) leave
a check out rather than guess. The wind columns' convention cannot be seen in the kinematics (a true
wind reversed or mirrored is as steady as the right one); :func:`~.fit.fit_logs` checks it against the
motion instead. It runs :func:`check_logs` first unless told not to (``checks=False``,
``atls sysid fit --no-checks``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .log_format import ManeuverLog

__all__ = ["Finding", "find_problems", "check_logs"]

_BLOCK_S = 2.0            # block length [s]
_MIN_TRACK_SPEED = 0.5    # [m/s] blocks slower than this over ground carry no direction
_MIN_BLOCKS = 5           # moving blocks a log needs before its heading is judged
_DIRECTION_SCORE = 0.8    # mean cosine of the angle between INS velocity and track that passes
_CLEARLY_BETTER = 0.05    # ... unless another heading convention scores this much more (noise leaves ~0.99)
_RATIO_TOL = 0.15         # |ratio - 1| tolerated between a channel and its kinematic reference
_RATIO_SE = 0.05          # a ratio is judged only when its standard error is below this
_UNIT_MATCH = 0.08        # a ratio within 8 % of a unit's factor names that unit
_SPEED_UNITS = (("knots", 1.0 / 0.514444), ("km/h", 3.6), ("mph", 1.0 / 0.44704), ("ft/s", 1.0 / 0.3048),
                ("cm/s", 100.0))
_RATE_UNITS = (("deg/s", 180.0 / math.pi), ("rev/min", 60.0 / (2.0 * math.pi)))


@dataclass(frozen=True)
class Finding:
    """One mismatch: the logs showing it, the column, a short diagnosis (``"knots"``, ``"degrees"``,
    ``"sign"``...) and the one-line message (without the logs' names)."""

    logs: tuple[str, ...]
    column: str
    diagnosis: str
    message: str


@dataclass
class _Blocks:
    """Means over blocks of ~2 s without dropouts (per block, [m/s] and [rad/s])."""

    track: np.ndarray       # (B, 2) velocity over ground from the positions, level frame
    ins: np.ndarray         # (B, 2) logged (u, v) rotated by psi into the level frame
    track_body: np.ndarray  # (B, 2) track velocity rotated by psi into the body frame
    ins_body: np.ndarray    # (B, 2) logged (u, v)
    heading_rate: np.ndarray  # (B,) psi differences over the block
    yaw_rate: np.ndarray    # (B,) mean logged r


def _blocks(log: ManeuverLog, psi: np.ndarray) -> _Blocks | None:
    """Block means of the kinematic quantities with the heading ``psi`` [rad, unwrapped]."""
    t = log.t
    dt = np.diff(t)
    med = float(np.median(dt))
    n = max(2, int(round(_BLOCK_S / med)))
    starts = np.arange(0, t.size - n, n)
    if starts.size == 0:
        return None
    ends = starts + n
    gaps = np.concatenate([[0], np.cumsum(dt > 1.5 * med)])
    keep = gaps[ends] == gaps[starts]
    starts, ends = starts[keep], ends[keep]
    if starts.size == 0:
        return None
    span = t[ends] - t[starts]

    def mean(steps: np.ndarray) -> np.ndarray:   # block mean of per-step increments
        s = np.concatenate([[0.0], np.cumsum(steps)])
        return (s[ends] - s[starts]) / span

    def trapezoid(x: np.ndarray) -> np.ndarray:
        return mean(0.5 * (x[1:] + x[:-1]) * dt)

    mid = 0.5 * (psi[1:] + psi[:-1])
    c, s = np.cos(mid), np.sin(mid)
    dx, dy = np.diff(log.x), np.diff(log.y)
    cp, sp = np.cos(psi), np.sin(psi)
    return _Blocks(track=np.column_stack([mean(dx), mean(dy)]),
                   ins=np.column_stack([trapezoid(cp * log.u - sp * log.v), trapezoid(sp * log.u + cp * log.v)]),
                   track_body=np.column_stack([mean(c * dx + s * dy), mean(c * dy - s * dx)]),
                   ins_body=np.column_stack([trapezoid(log.u), trapezoid(log.v)]),
                   heading_rate=mean(np.diff(psi)), yaw_rate=trapezoid(log.r))


def _ratio(channel: np.ndarray, reference: np.ndarray) -> tuple[float, float] | None:
    """channel / reference as a gain, with its standard error; ``None`` if too imprecise to judge.

    The reference (track, heading differences) is the noisier signal, so it is regressed on the
    channel (the low-noise regressor keeps the slope unbiased) and the slope inverted.
    """
    sxx = float(np.sum(channel * channel))
    if channel.size < 3 or sxx <= 0.0:
        return None
    b = float(np.sum(channel * reference)) / sxx
    if b == 0.0:
        return None
    se_b = math.sqrt(float(np.sum((reference - b * channel) ** 2)) / (channel.size - 1) / sxx)
    gain, se = 1.0 / b, se_b / (b * b)
    return (gain, se) if se < _RATIO_SE * max(1.0, abs(gain)) else None


def _unit_of(gain: float, units: Sequence[tuple[str, float]]) -> str | None:
    for unit, factor in units:
        if abs(gain / factor - 1.0) < _UNIT_MATCH:
            return unit
    return None


def _circular_mean(angles: np.ndarray) -> tuple[float, float]:
    """(resultant length R in [0, 1], mean angle [rad])."""
    m = np.mean(np.exp(1j * angles))
    return float(abs(m)), float(np.angle(m))


# ------------------------------------------------------------------------------------------- the checks
def _ranges(log: ManeuverLog) -> list[Finding]:
    found = []
    a = float(np.max(np.abs(log.alpha)))
    if a > math.pi / 2:
        found.append(Finding((log.name,), "alpha_rad", "degrees",
                             f"alpha_rad looks like degrees: |alpha_rad| reaches {a:.4g} (a steering angle in "
                             f"radians stays within +-pi/2)"))
    for col, x in (("psi_rad", log.psi), ("wind_from_rad", log.wind_from)):
        if x is None:
            continue
        jump = float(np.max(np.abs(np.diff(x)))) if x.size > 1 else 0.0
        peak = float(np.max(np.abs(x)))
        if col == "wind_from_rad" and peak > 2 * math.pi + 0.1:
            # (a heading may be logged unwrapped; a direction from atan2 or a wind vane is not)
            found.append(Finding((log.name,), col, "degrees", f"{col} looks like degrees: it reaches {peak:.4g} "
                                                              f"(a direction in radians stays within +-2 pi)"))
        elif jump > 3 * math.pi:
            found.append(Finding((log.name,), col, "degrees", f"{col} looks like degrees: it jumps by {jump:.4g} "
                                                              f"between rows (an angle in radians wraps by 2 pi)"))
    r = float(np.max(np.abs(log.r)))
    if r > 3.0:
        found.append(Finding((log.name,), "r_radps", "deg/s",
                             f"r_radps looks like deg/s: it reaches {r:.4g} (a boat's yaw rate stays below ~3 rad/s)"))
    if log.has_gear and np.any(log.n_rpm < 0):
        # a signed n_rpm (it goes negative somewhere) must agree with the gear wherever both are clear
        clash = np.flatnonzero((log.gear != 0) & (np.abs(log.n_rpm) > 1.0) & (np.sign(log.n_rpm) != log.gear))
        if clash.size:
            i = int(clash[0])
            found.append(Finding((log.name,), "n_rpm", "gear",
                                 f"n_rpm = {log.n_rpm[i]:.6g} at row {i + 1} has the other sign than gear = "
                                 f"{log.gear[i]:.0f} ({clash.size} rows): a signed n_rpm must agree with the gear "
                                 f"(or log the tachometer's unsigned speed)"))
    return found


_HEADINGS = (("degrees", "psi_rad looks like degrees", lambda p: np.radians(p)),
             ("compass", "psi_rad looks like a compass heading (clockwise from north, rad): log psi = pi/2 - "
                         "heading (ENU)", lambda p: math.pi / 2 - p),
             ("compass degrees", "psi_rad looks like a compass heading in degrees: log psi = pi/2 - radians("
                                 "heading) (ENU)", lambda p: math.pi / 2 - np.radians(p)))


def _mismatch(log: ManeuverLog, psi: np.ndarray) -> tuple[_Blocks | None, np.ndarray]:
    """Angles [rad] between the logged velocity, rotated by ``psi``, and the track, over moving blocks."""
    b = _blocks(log, psi)
    if b is None:
        return None, np.zeros(0)
    moving = (np.hypot(*b.track.T) >= _MIN_TRACK_SPEED) & (np.hypot(*b.ins.T) > 0)
    z = (b.ins[moving, 0] + 1j * b.ins[moving, 1]) * (b.track[moving, 0] - 1j * b.track[moving, 1])
    return b, np.angle(z)


def _heading(logs: Sequence[ManeuverLog]) -> tuple[list[Finding], list[np.ndarray | None]]:
    """The heading against the direction of the track, pooled over the logs (the convention is the
    logger's: one straight run cannot tell a unit from an offset, the headings of a whole trial can).
    Returns the findings and, per log, the heading [rad, unwrapped] under the convention the track
    supports (``None``: none does, or too little motion in every log)."""
    as_logged = [np.unwrap(log.psi) for log in logs]
    found: list[Finding] = []
    judged = []
    pooled = []
    for log, psi in zip(logs, as_logged):
        b, mismatch = _mismatch(log, psi)
        if b is not None and mismatch.size == 0:
            found += _positions(log, b)
        if mismatch.size:
            judged.append(log)
            pooled.append(mismatch)
    if sum(m.size for m in pooled) < _MIN_BLOCKS:
        return found, [None if found else p for p in as_logged]
    mismatch = np.concatenate(pooled)
    s0 = float(np.mean(np.cos(mismatch)))
    name = tuple(log.name for log in judged)
    if s0 >= 1.0 - _CLEARLY_BETTER:   # (no other convention can beat it clearly)
        return found, as_logged
    scores = []
    for key, text, f in _HEADINGS:
        ms = np.concatenate([_mismatch(log, np.unwrap(f(log.psi)))[1] for log in judged])
        scores.append((float(np.mean(np.cos(ms))) if ms.size else -1.0, key, text, f))
    best = max(scores, key=lambda c: c[0])
    # A convention the track supports clearly better than the log's own (noise alone leaves ~0.99).
    if best[0] >= _DIRECTION_SCORE and best[0] > s0 + _CLEARLY_BETTER:
        found.append(Finding(name, "psi_rad", best[1], f"{best[2]}: the INS velocity then follows the track "
                                                       f"(mean cos of the angle between them {best[0]:.2f}, as "
                                                       f"logged {s0:.2f})"))
        return found, [np.unwrap(best[3](log.psi)) for log in logs]
    if s0 >= _DIRECTION_SCORE:
        return found, as_logged
    spread, _ = _circular_mean(np.concatenate(as_logged))
    r_off, offset = _circular_mean(mismatch)
    if r_off >= _DIRECTION_SCORE and spread < 0.9:   # a constant angle while the heading varied
        deg = math.degrees(offset)
        hint = (" (or u_mps is positive astern)" if abs(deg) > 150 else
                " (or u_mps and v_mps are swapped)" if 60 < abs(deg) < 120 else "")
        found.append(Finding(name, "psi_rad", "offset",
                             f"psi_rad is {deg:+.0f} deg off the direction of the track{hint}: psi is counter-"
                             f"clockwise from the x axis of x_m, y_m (ENU: psi = pi/2 - true heading)"))
    else:
        found.append(Finding(name, "psi_rad", "track",
                             f"psi_rad and u_mps, v_mps do not follow the track x_m, y_m (mean cos of the angle "
                             f"between the velocity and the track {s0:.2f}): check the heading's unit (rad) and "
                             f"convention (counter-clockwise from x), and that x_m, y_m are metres in a level frame"))
    return found, [None] * len(logs)


def _positions(log: ManeuverLog, b: _Blocks) -> list[Finding]:
    """A log whose velocities move but whose track does not: positions not in metres."""
    ins = float(np.sqrt(np.mean(np.sum(b.ins_body ** 2, axis=1))))
    track = float(np.sqrt(np.mean(np.sum(b.track ** 2, axis=1))))
    if ins > 1.0 and track < 0.05 * ins:
        return [Finding((log.name,), "x_m", "units",
                        f"x_m, y_m hardly move ({track:.3g} m/s rms) while u_mps, v_mps reach {ins:.3g} rms: positions "
                        f"must be metres in a local level frame (not latitude/longitude)")]
    return []


def _speeds(log: ManeuverLog, b: _Blocks) -> list[Finding]:
    found = []
    for k, col, what in ((0, "u_mps", "track speed"), (1, "v_mps", "track's sway")):
        ratio = _ratio(b.ins_body[:, k], b.track_body[:, k])
        if ratio is None:
            continue
        gain, se = ratio
        if abs(gain - 1.0) <= max(_RATIO_TOL, 4.0 * se):
            continue
        unit = _unit_of(gain, _SPEED_UNITS)
        ref = f"{gain:.2f}x the {what} (x_m, y_m differences rotated by psi_rad into the body frame)"
        if unit:
            found.append(Finding((log.name,), col, unit, f"{col} looks like {unit}: {ref}; log m/s"))
        elif abs(gain + 1.0) < _RATIO_TOL:
            side = "forward" if k == 0 else "to port (a NED body frame has v to starboard)"
            found.append(Finding((log.name,), col, "sign", f"{col} has the wrong sign: {ref}; positive is {side}"))
        else:
            found.append(Finding((log.name,), col, "scale", f"{col} is {ref}: check its unit (m/s) and that it is the "
                                                         f"velocity over ground in the body frame"))
    return found


def _yaw_rate(log: ManeuverLog, b: _Blocks) -> list[Finding]:
    ratio = _ratio(b.yaw_rate, b.heading_rate)
    if ratio is None:
        return []
    gain, se = ratio
    if abs(gain - 1.0) <= max(_RATIO_TOL, 4.0 * se):
        return []
    ref = f"{gain:.4g}x the rate of psi_rad"
    unit = _unit_of(gain, _RATE_UNITS)
    if unit:
        return [Finding((log.name,), "r_radps", unit, f"r_radps looks like {unit}: {ref}; log rad/s")]
    if abs(gain + 1.0) < _RATIO_TOL:
        return [Finding((log.name,), "r_radps", "sign", f"r_radps has the wrong sign: {ref}; positive is "
                                                     f"counter-clockwise (a NED gyro is clockwise)")]
    if abs(gain * 180.0 / math.pi - 1.0) < _UNIT_MATCH:
        return [Finding((log.name,), "psi_rad", "degrees", f"psi_rad looks like degrees: r_radps is {ref}")]
    return [Finding((log.name,), "r_radps", "scale", f"r_radps is {ref}: check the units of both (rad/s, rad)")]


def find_problems(logs: Sequence[ManeuverLog]) -> list[Finding]:
    """Every unit or convention mismatch of ``logs`` (see the module docstring), one per log, column and
    diagnosis (the heading's pooled over the logs); empty if none is found."""
    found, headings = _heading(logs)
    for log, psi in zip(logs, headings):
        b = _blocks(log, psi) if psi is not None else None
        if b is not None:
            found += _speeds(log, b) + _yaw_rate(log, b)
    for log in logs:   # (last: the range checks see some of the same units, less precisely)
        seen = {f.column for f in found if log.name in f.logs}
        found += [f for f in _ranges(log) if f.column not in seen]
    unique: dict[tuple[tuple[str, ...], str, str], Finding] = {}
    for f in found:
        unique.setdefault((f.logs, f.column, f.diagnosis), f)
    return list(unique.values())


def check_logs(logs: Sequence[ManeuverLog]) -> None:
    """Raise ``ValueError`` listing every mismatch of ``logs``, one line per column and diagnosis (with
    the first log showing it and how many others do); return quietly when the logs are consistent."""
    groups: dict[tuple[str, str], list[Finding]] = {}
    for f in find_problems(logs):
        groups.setdefault((f.column, f.diagnosis), []).append(f)
    if not groups:
        return
    lines = []
    for fs in groups.values():
        names = list(dict.fromkeys(name for f in fs for name in f.logs))
        more = len(names) - 1
        lines.append(f"{names[0]}: {fs[0].message}" + (f" (and {more} other log{'s' if more > 1 else ''})"
                                                       if more else ""))
    raise ValueError("the logs fail the unit checks (fix them, or skip the checks: --no-checks, "
                     "checks=False):\n  " + "\n  ".join(lines))
