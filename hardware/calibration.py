"""Joystick calibration: (engine RPM, azimuth) <-> the two analog axis outputs the MABx drives [mV].

The MABx mimics the helm joystick (paper, section VI): a fore/aft axis that selects the gear and the
engine speed, and a steering axis for the azimuth of both outboards. The mapping is linear between
measured points and **never leaves the measured window** (shrunk by a margin): a command beyond what the
joystick can give is clamped, and the command frame then carries the RPM/azimuth actually realised.

Fore/aft axis (``[throttle]``)::

    min_mv ... reverse_engage_mv | neutral band (neutral_mv sent) | forward_engage_mv ... max_mv
    -rpm_at_min      -idle_rpm   |                                | idle_rpm          rpm_at_max

Steering axis (``[steer]``): piecewise linear through (min_mv, azimuth_at_min), (centre_mv, 0) and
(max_mv, azimuth_at_max). The file also holds the ``[limits]`` the command shaper applies
(:class:`Limits`). Loaded from TOML (:meth:`Calibration.from_toml`); ``calibration_default.toml`` beside
this module holds placeholder values to replace with measured ones.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass
from importlib import resources
from typing import Any

from .protocol import Command, Reason, azimuth_to_wire

__all__ = ["ThrottleAxis", "SteerAxis", "Limits", "Calibration", "AxisCommand", "CommandProblem",
           "CONSISTENCY_TOLERANCE_MV", "DEFAULT_CALIBRATION_PATH", "load_calibration"]

CONSISTENCY_TOLERANCE_MV = 10
"""How far [mV] each axis output may be from the voltage that the COMMAND's ``rpm``/``azimuth_e4`` map to
through the calibration (PROTOCOL.md section 8, rule 4). The laptop's own rounding (1 RPM, 1e-4 rad) is
under 1 mV with the default calibration; 10 mV (about 9 RPM, 0.2 deg) leaves room for single-precision
arithmetic on the MABx, while a sign error or a swapped calibration is off by hundreds of mV."""

DAC_RANGE_MV = (0, 5000)
"""Range of the MABx analog outputs assumed by the validation [mV] (wiring assumption, see README)."""

DEFAULT_CALIBRATION_PATH = str(resources.files("hardware").joinpath("calibration_default.toml"))


def _num(table: dict[str, Any], key: str, where: str, *, integer: bool = False) -> float:
    if key not in table:
        raise ValueError(f"{where}: missing key {key!r}")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where}.{key} must be a finite number, got {value!r}")
    if integer and value != int(value):
        raise ValueError(f"{where}.{key} must be a whole number of millivolts, got {value!r}")
    return int(value) if integer else float(value)


def _no_extra(table: dict[str, Any], keys: set[str], where: str) -> None:
    extra = sorted(set(table) - keys)
    if extra:
        raise ValueError(f"{where}: unknown key(s) {', '.join(extra)}; known: {', '.join(sorted(keys))}")


@dataclass(frozen=True)
class ThrottleAxis:
    """Fore/aft axis; every voltage in mV, engine speeds in RPM (see the module docstring)."""

    min_mv: int
    max_mv: int
    neutral_mv: int
    reverse_engage_mv: int
    forward_engage_mv: int
    idle_rpm: float
    rpm_at_max: float
    rpm_at_min: float
    margin_mv: int

    def __post_init__(self) -> None:
        lo, hi = DAC_RANGE_MV
        chain = [("the DAC minimum", lo), ("min_mv + margin_mv", self.min_mv + self.margin_mv),
                 ("reverse_engage_mv", self.reverse_engage_mv), ("neutral_mv", self.neutral_mv),
                 ("forward_engage_mv", self.forward_engage_mv), ("max_mv - margin_mv", self.max_mv - self.margin_mv),
                 ("the DAC maximum", hi)]
        for i, ((na, a), (nb, b)) in enumerate(zip(chain, chain[1:])):
            ends = i == 0 or i == len(chain) - 2  # the window may touch the DAC range, nothing else may touch
            if not (a <= b if ends else a < b):
                raise ValueError(f"[throttle]: need {na} ({a}) {'<=' if ends else '<'} {nb} ({b})")
        if self.margin_mv < 0:
            raise ValueError(f"[throttle].margin_mv must be >= 0, got {self.margin_mv}")
        if not 0 < self.idle_rpm < min(self.rpm_at_max, self.rpm_at_min):
            raise ValueError(f"[throttle]: need 0 < idle_rpm ({self.idle_rpm}) < rpm_at_max ({self.rpm_at_max}) "
                             f"and rpm_at_min ({self.rpm_at_min})")

    @property
    def window(self) -> tuple[int, int]:
        """The voltages a command may use: the measured end points moved in by the margin [mV]."""
        return self.min_mv + self.margin_mv, self.max_mv - self.margin_mv

    def gear_of(self, mv: int) -> int:
        """The gear the joystick selects at ``mv``: +1 at or beyond forward_engage, -1 at or beyond
        reverse_engage, else 0."""
        if mv >= self.forward_engage_mv:
            return 1
        if mv <= self.reverse_engage_mv:
            return -1
        return 0

    def to_mv(self, rpm: float) -> tuple[int, float]:
        """(axis mV, realised RPM) for an engine-speed command [RPM, negative = reverse].

        ``|rpm| < idle_rpm`` is neutral (``neutral_mv``, 0 RPM). Otherwise linear from the engage point
        (idle) to the measured end point, clamped to the window; the RPM returned is what the clamped
        voltage gives (so it may be smaller than asked for).
        """
        if abs(rpm) < self.idle_rpm:
            return self.neutral_mv, 0.0
        lo, hi = self.window
        mv = self.mv_of_rpm(rpm)
        if rpm > 0:
            mv_i = min(max(int(round(mv)), self.forward_engage_mv), hi)
        else:
            mv_i = max(min(int(round(mv)), self.reverse_engage_mv), lo)
        return mv_i, self.to_rpm(mv_i)

    def mv_of_rpm(self, rpm: float) -> float:
        """The voltage [mV, unrounded, not clamped] that gives ``rpm`` in gear (the sign picks the gear):
        the line of :meth:`to_mv` extended both ways. The MABx's consistency check (PROTOCOL.md section 8)."""
        if rpm > 0:
            return self.forward_engage_mv + (rpm - self.idle_rpm) / (self.rpm_at_max - self.idle_rpm) * (
                self.max_mv - self.forward_engage_mv)
        return self.reverse_engage_mv - (-rpm - self.idle_rpm) / (self.rpm_at_min - self.idle_rpm) * (
            self.reverse_engage_mv - self.min_mv)

    def to_rpm(self, mv: float) -> float:
        """Engine speed [RPM] the joystick gives at ``mv`` (inverse of :meth:`to_mv`)."""
        if mv >= self.forward_engage_mv:
            return self.idle_rpm + (mv - self.forward_engage_mv) / (self.max_mv - self.forward_engage_mv) * (
                self.rpm_at_max - self.idle_rpm)
        if mv <= self.reverse_engage_mv:
            return -(self.idle_rpm + (self.reverse_engage_mv - mv) / (self.reverse_engage_mv - self.min_mv) * (
                self.rpm_at_min - self.idle_rpm))
        return 0.0


@dataclass(frozen=True)
class SteerAxis:
    """Steering axis: voltages in mV, azimuths in rad (+ = thrust to port)."""

    min_mv: int
    max_mv: int
    centre_mv: int
    azimuth_at_min: float
    azimuth_at_max: float
    margin_mv: int

    def __post_init__(self) -> None:
        lo, hi = DAC_RANGE_MV
        if not lo <= self.min_mv + self.margin_mv < self.centre_mv < self.max_mv - self.margin_mv <= hi:
            raise ValueError(f"[steer]: need {lo} <= min_mv + margin_mv ({self.min_mv + self.margin_mv}) < centre_mv "
                             f"({self.centre_mv}) < max_mv - margin_mv ({self.max_mv - self.margin_mv}) <= {hi}")
        if self.margin_mv < 0:
            raise ValueError(f"[steer].margin_mv must be >= 0, got {self.margin_mv}")
        for name in ("azimuth_at_min", "azimuth_at_max"):
            if not abs(getattr(self, name)) <= math.pi:
                raise ValueError(f"[steer].{name}_deg = {math.degrees(getattr(self, name))} is beyond +-180 deg")
        if self.azimuth_at_min * self.azimuth_at_max >= 0:
            raise ValueError(f"[steer]: azimuth_at_min and azimuth_at_max must have opposite signs, got "
                             f"{math.degrees(self.azimuth_at_min)} and {math.degrees(self.azimuth_at_max)} deg")

    @property
    def window(self) -> tuple[int, int]:
        return self.min_mv + self.margin_mv, self.max_mv - self.margin_mv

    def to_mv(self, azimuth: float) -> tuple[int, float]:
        """(axis mV, realised azimuth rad) for an azimuth command [rad], clamped to the window."""
        # The side of the centre is chosen by the sign of the azimuth relative to each end's azimuth,
        # so an inverted wiring (azimuth_at_max < 0) works the same.
        if azimuth == 0.0:
            return self.centre_mv, 0.0
        mv = self.mv_of_azimuth(azimuth)
        lo, hi = self.window
        mv_i = min(max(int(round(mv)), lo), hi)
        return mv_i, self.to_azimuth(mv_i)

    def mv_of_azimuth(self, azimuth: float) -> float:
        """The voltage [mV, unrounded, not clamped] that gives ``azimuth`` [rad]: the lines of :meth:`to_mv`
        extended. The MABx's consistency check (PROTOCOL.md section 8)."""
        if azimuth == 0.0:
            return float(self.centre_mv)
        if (azimuth > 0) == (self.azimuth_at_max > 0):
            return self.centre_mv + azimuth / self.azimuth_at_max * (self.max_mv - self.centre_mv)
        return self.centre_mv - azimuth / self.azimuth_at_min * (self.centre_mv - self.min_mv)

    def to_azimuth(self, mv: float) -> float:
        """Azimuth [rad] at ``mv`` (inverse of :meth:`to_mv`)."""
        if mv >= self.centre_mv:
            return (mv - self.centre_mv) / (self.max_mv - self.centre_mv) * self.azimuth_at_max
        return (self.centre_mv - mv) / (self.centre_mv - self.min_mv) * self.azimuth_at_min


@dataclass(frozen=True)
class Limits:
    """What the laptop-side shaper allows (:class:`hardware.link.CommandShaper`).

    :ivar rpm_limit: largest engine-speed command [RPM]. :ivar azimuth_limit: largest azimuth [rad].
    :ivar rpm_slew: engine-speed command slew rate [RPM/s]. :ivar azimuth_slew: azimuth slew rate [rad/s].
    :ivar gear_dwell_s: minimum time in neutral between forward and reverse [s].
    """

    rpm_limit: float
    azimuth_limit: float
    rpm_slew: float
    azimuth_slew: float
    gear_dwell_s: float

    def __post_init__(self) -> None:
        for name in ("rpm_limit", "azimuth_limit", "rpm_slew", "azimuth_slew"):
            if not getattr(self, name) > 0:
                raise ValueError(f"[limits].{name} must be positive, got {getattr(self, name)!r}")
        if self.gear_dwell_s < 0:
            raise ValueError(f"[limits].gear_dwell_s must be >= 0, got {self.gear_dwell_s!r}")


@dataclass(frozen=True)
class AxisCommand:
    """A command as the MABx outputs it, with the physical values it realises.

    :ivar gear: -1/0/+1. :ivar rpm: realised engine speed [RPM] (0 in neutral). :ivar azimuth: realised
    azimuth [rad]. :ivar throttle_mv, steer_mv: axis outputs [mV].
    """

    gear: int
    rpm: float
    azimuth: float
    throttle_mv: int
    steer_mv: int

    def to_message(self) -> Command:
        """The COMMAND message carrying this (RPM rounded to 1 RPM, azimuth to 1e-4 rad)."""
        rpm = int(round(self.rpm))
        if self.gear != 0 and rpm == 0:  # cannot happen with idle_rpm > 0.5; kept so encoding never fails
            rpm = self.gear
        return Command(rpm=rpm, azimuth_e4=azimuth_to_wire(self.azimuth), gear=self.gear,
                       throttle_mv=self.throttle_mv, steer_mv=self.steer_mv)


@dataclass(frozen=True)
class CommandProblem:
    """Why a COMMAND is refused: the STATUS reason code and a sentence naming the bad field."""

    reason: Reason
    why: str


@dataclass(frozen=True)
class Calibration:
    """The boat's joystick calibration and command limits (one TOML file)."""

    throttle: ThrottleAxis
    steer: SteerAxis
    limits: Limits
    source: str = "<memory>"

    # ------------------------------------------------------------------ mapping
    def to_axes(self, rpm: float, azimuth: float) -> AxisCommand:
        """Map an engine-speed [RPM] and azimuth [rad] command to axis outputs (clamped to the windows).

        :raises ValueError: non-finite input (named).
        """
        for name, value in (("rpm", rpm), ("azimuth", azimuth)):
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        t_mv, rpm_real = self.throttle.to_mv(float(rpm))
        s_mv, az_real = self.steer.to_mv(float(azimuth))
        return AxisCommand(gear=self.throttle.gear_of(t_mv), rpm=rpm_real, azimuth=az_real,
                           throttle_mv=t_mv, steer_mv=s_mv)

    def neutral(self) -> AxisCommand:
        """Joystick released: neutral gear, engines straight."""
        return AxisCommand(gear=0, rpm=0.0, azimuth=0.0, throttle_mv=self.throttle.neutral_mv,
                           steer_mv=self.steer.centre_mv)

    def from_axes(self, throttle_mv: int, steer_mv: int) -> tuple[float, float]:
        """(engine RPM, azimuth rad) that the joystick electronics produce for these outputs."""
        return self.throttle.to_rpm(throttle_mv), self.steer.to_azimuth(steer_mv)

    def check_command(self, cmd: Command) -> CommandProblem | None:
        """The MABx-side check of a COMMAND (PROTOCOL.md section 8, rules 1-4 in that order; rule 5, the
        shift rule, needs the MABx's state and is in :class:`hardware.mabx_sim.MabxCore`): ``None`` if
        acceptable, else the first rule broken, with its STATUS reason code and a sentence naming the field.

        The laptop runs the same check before sending (:meth:`hardware.link.Link.send`), so a command the
        MABx would refuse never leaves the laptop.
        """
        lo, hi = self.throttle.window
        if not lo <= cmd.throttle_mv <= hi:
            return CommandProblem(Reason.COMMAND_REJECTED_WINDOW,
                                  f"throttle_mv {cmd.throttle_mv} outside the window [{lo}, {hi}]")
        lo, hi = self.steer.window
        if not lo <= cmd.steer_mv <= hi:
            return CommandProblem(Reason.COMMAND_REJECTED_WINDOW,
                                  f"steer_mv {cmd.steer_mv} outside the window [{lo}, {hi}]")
        if self.throttle.gear_of(cmd.throttle_mv) != cmd.gear:
            return CommandProblem(Reason.COMMAND_REJECTED_GEAR,
                                  f"gear {cmd.gear} disagrees with throttle_mv {cmd.throttle_mv}")
        if cmd.gear == 0 and cmd.throttle_mv != self.throttle.neutral_mv:
            return CommandProblem(Reason.COMMAND_REJECTED_GEAR, f"neutral command with throttle_mv {cmd.throttle_mv}"
                                                                f" != neutral_mv {self.throttle.neutral_mv}")
        rpm_max = round(self.throttle.rpm_at_max if cmd.gear > 0 else self.throttle.rpm_at_min)
        if abs(cmd.rpm) > rpm_max:
            return CommandProblem(Reason.COMMAND_REJECTED_RANGE, f"rpm {cmd.rpm} beyond the calibrated "
                                                                 f"{'rpm_at_max' if cmd.gear > 0 else 'rpm_at_min'} "
                                                                 f"{rpm_max}")
        az_lo, az_hi = sorted((azimuth_to_wire(self.steer.azimuth_at_min), azimuth_to_wire(self.steer.azimuth_at_max)))
        if not az_lo <= cmd.azimuth_e4 <= az_hi:
            return CommandProblem(Reason.COMMAND_REJECTED_RANGE, f"azimuth_e4 {cmd.azimuth_e4} outside the "
                                                                 f"calibrated [{az_lo}, {az_hi}]")
        tol = CONSISTENCY_TOLERANCE_MV
        if cmd.gear != 0:
            expect = self.throttle.mv_of_rpm(cmd.rpm)
            if abs(expect - cmd.throttle_mv) > tol:
                return CommandProblem(Reason.COMMAND_REJECTED_MISMATCH,
                                      f"throttle_mv {cmd.throttle_mv} but rpm {cmd.rpm} maps to {expect:.1f} mV "
                                      f"(tolerance {tol} mV)")
        expect = self.steer.mv_of_azimuth(cmd.azimuth_e4 / 10_000.0)
        if abs(expect - cmd.steer_mv) > tol:
            return CommandProblem(Reason.COMMAND_REJECTED_MISMATCH,
                                  f"steer_mv {cmd.steer_mv} but azimuth_e4 {cmd.azimuth_e4} maps to {expect:.1f} mV "
                                  f"(tolerance {tol} mV)")
        return None

    # ------------------------------------------------------------------ I/O
    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<memory>") -> "Calibration":
        _no_extra(data, {"throttle", "steer", "limits"}, source)
        t = data.get("throttle")
        s = data.get("steer")
        lim = data.get("limits")
        for name, table in (("throttle", t), ("steer", s), ("limits", lim)):
            if not isinstance(table, dict):
                raise ValueError(f"{source}: missing table [{name}]")
        assert isinstance(t, dict) and isinstance(s, dict) and isinstance(lim, dict)
        tk = {"min_mv", "max_mv", "neutral_mv", "reverse_engage_mv", "forward_engage_mv", "idle_rpm", "rpm_at_max",
              "rpm_at_min", "margin_mv"}
        sk = {"min_mv", "max_mv", "centre_mv", "azimuth_at_min_deg", "azimuth_at_max_deg", "margin_mv"}
        lk = {"rpm_limit", "azimuth_limit_deg", "rpm_slew_rpm_per_s", "azimuth_slew_deg_per_s", "gear_dwell_s"}
        _no_extra(t, tk, f"{source} [throttle]")
        _no_extra(s, sk, f"{source} [steer]")
        _no_extra(lim, lk, f"{source} [limits]")
        w = f"{source} [throttle]"
        mv = {k: int(_num(t, k, w, integer=True)) for k in tk if k.endswith("_mv")}
        try:
            throttle = ThrottleAxis(**mv, idle_rpm=_num(t, "idle_rpm", w), rpm_at_max=_num(t, "rpm_at_max", w),
                                    rpm_at_min=_num(t, "rpm_at_min", w))
            w = f"{source} [steer]"
            steer = SteerAxis(min_mv=int(_num(s, "min_mv", w, integer=True)),
                              max_mv=int(_num(s, "max_mv", w, integer=True)),
                              centre_mv=int(_num(s, "centre_mv", w, integer=True)),
                              azimuth_at_min=math.radians(_num(s, "azimuth_at_min_deg", w)),
                              azimuth_at_max=math.radians(_num(s, "azimuth_at_max_deg", w)),
                              margin_mv=int(_num(s, "margin_mv", w, integer=True)))
            w = f"{source} [limits]"
            limits = Limits(rpm_limit=_num(lim, "rpm_limit", w),
                            azimuth_limit=math.radians(_num(lim, "azimuth_limit_deg", w)),
                            rpm_slew=_num(lim, "rpm_slew_rpm_per_s", w),
                            azimuth_slew=math.radians(_num(lim, "azimuth_slew_deg_per_s", w)),
                            gear_dwell_s=_num(lim, "gear_dwell_s", w))
        except ValueError as exc:
            if str(exc).startswith(source):
                raise
            raise ValueError(f"{source}: {exc}") from None
        return cls(throttle=throttle, steer=steer, limits=limits, source=source)

    @classmethod
    def from_toml(cls, path: str | os.PathLike[str]) -> "Calibration":
        """Load and validate a calibration file; a bad file raises ``ValueError`` naming the key."""
        name = os.fspath(path)
        try:
            with open(name, "rb") as fh:
                data = tomllib.load(fh)
        except OSError as exc:
            raise ValueError(f"cannot read calibration file {name!r}: {exc}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"calibration file {name!r} is not valid TOML: {exc}") from exc
        return cls.from_dict(data, source=name)


def load_calibration(path: str | os.PathLike[str] | None = None) -> Calibration:
    """The calibration at ``path``, or the packaged placeholder one when ``path`` is None."""
    return Calibration.from_toml(DEFAULT_CALIBRATION_PATH if path is None else path)
