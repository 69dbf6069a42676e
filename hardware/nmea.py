"""NMEA 0183 sensors: GNSS/INS position and heading (GGA, RMC, HDT) and the anemometer (MWV).

Sentences are parsed and checksum-verified by ``pynmea2`` (``check=True``: a sentence without a
checksum is refused too). Bad checksums, unparsable lines, invalid fixes and over-long lines are counted
and dropped, never raised. Angles come out in radians in the conventions of DESIGN.md section 2:

- ``Heading.heading`` and ``GroundVelocity.course``: true bearing, **clockwise from north** (as the
  sensors give them; :mod:`hardware.drive` converts to the trailer frame).
- ``WindReading.angle``: where the wind comes **from**, relative to the bow, **counter-clockwise
  (port) positive**, like the env's observation. NMEA MWV gives it clockwise from the bow, so the sign
  flips here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Union

import pynmea2

__all__ = ["GnssFix", "GroundVelocity", "Heading", "WindReading", "Reading", "NmeaParser", "MAX_LINE"]

MAX_LINE = 120
"""Longest line kept [characters]; NMEA 0183 allows 82, longer is noise (and memory stays bounded)."""

KNOT = 1852.0 / 3600.0
_WIND_UNITS = {"M": 1.0, "K": 1000.0 / 3600.0, "N": KNOT, "S": 1609.344 / 3600.0}


@dataclass(frozen=True)
class GnssFix:
    """Position [deg WGS84] from GGA or RMC; ``quality`` the GGA fix quality (RMC valid fixes: 1)."""

    t: float
    lat_deg: float
    lon_deg: float
    quality: int
    source: str


@dataclass(frozen=True)
class GroundVelocity:
    """Speed over ground [m/s] and course over ground [rad, clockwise from true north] (RMC)."""

    t: float
    speed: float
    course: float


@dataclass(frozen=True)
class Heading:
    """True heading [rad, clockwise from north] (HDT)."""

    t: float
    heading: float


@dataclass(frozen=True)
class WindReading:
    """Wind from the anemometer (MWV): speed [m/s] and the angle it comes from [rad, CCW from the bow].

    ``relative`` is True for apparent wind (reference R), False for true wind (reference T).
    """

    t: float
    speed: float
    angle: float
    relative: bool


Reading = Union[GnssFix, GroundVelocity, Heading, WindReading]


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@dataclass
class NmeaParser:
    """Feed raw bytes from a port; get readings. Counters say what was dropped and why."""

    ok: int = 0
    bad_checksum: int = 0
    parse_error: int = 0
    invalid: int = 0      # parsed, but the sensor flags it invalid (no fix, status V...)
    ignored: int = 0      # valid sentences of other types
    too_long: int = 0
    _buf: bytearray = field(default_factory=bytearray, repr=False)

    def feed(self, data: bytes, t: float) -> list[Reading]:
        """Parse every complete line in ``data`` (plus what was buffered), received at ``t`` [s]."""
        out: list[Reading] = []
        self._buf += data
        while True:
            nl = self._buf.find(b"\n")
            if nl < 0:
                if len(self._buf) > MAX_LINE:
                    self.too_long += 1
                    self._buf.clear()
                return out
            raw = bytes(self._buf[:nl]).strip(b"\r\x00 ")
            del self._buf[:nl + 1]
            if not raw:
                continue
            if len(raw) > MAX_LINE:
                self.too_long += 1
                continue
            out += self.parse_line(raw.decode("ascii", errors="replace"), t)

    def parse_line(self, line: str, t: float) -> list[Reading]:
        """One sentence (``$...*hh``) -> its readings (RMC gives a fix and a velocity); [] if dropped."""
        try:
            msg = pynmea2.parse(line, check=True)
        except pynmea2.ChecksumError:
            self.bad_checksum += 1
            return []
        except (pynmea2.ParseError, ValueError, TypeError, AttributeError):
            self.parse_error += 1
            return []
        try:
            readings = self._convert(msg, t)
        except (ValueError, TypeError, AttributeError):
            self.parse_error += 1  # e.g. an empty numeric field where a number belongs
            return []
        if readings:
            self.ok += 1
        return readings

    def _convert(self, msg: pynmea2.NMEASentence, t: float) -> list[Reading]:
        kind = type(msg).__name__
        if kind == "GGA":
            quality = int(msg.gps_qual or 0)
            if quality == 0 or not msg.lat or not msg.lon:
                self.invalid += 1
                return []
            return [GnssFix(t, float(msg.latitude), float(msg.longitude), quality, "GGA")]
        if kind == "RMC":
            if msg.status != "A" or not msg.lat:
                self.invalid += 1
                return []
            fix = GnssFix(t, float(msg.latitude), float(msg.longitude), 1, "RMC")
            if msg.spd_over_grnd in (None, "") or msg.true_course in (None, ""):
                return [fix]  # no velocity while (nearly) stopped on some receivers
            return [fix, GroundVelocity(t, float(msg.spd_over_grnd) * KNOT,
                                        _wrap(math.radians(float(msg.true_course))))]
        if kind == "HDT":
            if msg.heading in (None, ""):
                self.invalid += 1
                return []
            return [Heading(t, _wrap(math.radians(float(msg.heading))))]
        if kind == "MWV":
            if msg.status != "A" or msg.wind_speed_units not in _WIND_UNITS or msg.reference not in ("R", "T"):
                self.invalid += 1
                return []
            speed = float(msg.wind_speed) * _WIND_UNITS[msg.wind_speed_units]
            if speed < 0:
                self.invalid += 1
                return []
            return [WindReading(t, speed, _wrap(-math.radians(float(msg.wind_angle))), msg.reference == "R")]
        self.ignored += 1
        return []

    def counters(self) -> dict[str, int]:
        return {"ok": self.ok, "bad_checksum": self.bad_checksum, "parse_error": self.parse_error,
                "invalid": self.invalid, "ignored": self.ignored, "too_long": self.too_long}
