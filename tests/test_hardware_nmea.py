"""NMEA 0183 parsing (pynmea2): GGA/RMC/HDT/MWV, bad checksums counted and dropped, over a real pty."""

from __future__ import annotations

import math
import os
import tty

import pynmea2
import pytest

from hardware.drive import SimpleEstimator, Site, bearing_to_psi, geodetic_to_trailer
from hardware.nmea import KNOT, GnssFix, GroundVelocity, Heading, NmeaParser, WindReading
from hardware.transport import SerialTransport

GGA = "$GPGGA,184353.07,1929.045,S,02410.506,E,1,04,2.6,100.00,M,-33.9,M,,0000*6D"


def sentence(talker: str, kind: str, fields: list[str]) -> str:
    """A sentence with a correct checksum (built by pynmea2)."""
    return str(getattr(pynmea2, kind)(talker, kind, tuple(fields)))


def corrupt(s: str) -> str:
    """Same sentence, wrong checksum (last hex digit changed)."""
    return s[:-1] + ("0" if s[-1] != "0" else "1")


def test_each_sentence_type() -> None:
    p = NmeaParser()
    out = p.feed((GGA + "\r\n").encode(), 1.0)
    assert out == [GnssFix(1.0, pytest.approx(-19.484083333), pytest.approx(24.1751), 1, "GGA")]
    rmc = sentence("GP", "RMC", ["123519", "A", "4807.038", "N", "01131.000", "E", "022.4", "084.4", "230394",
                                 "003.1", "W"])
    fix, vel = p.feed((rmc + "\r\n").encode(), 2.0)
    assert isinstance(fix, GnssFix) and fix.lat_deg == pytest.approx(48.1173)
    assert vel == GroundVelocity(2.0, pytest.approx(22.4 * KNOT), pytest.approx(math.radians(84.4)))
    (hdt,) = p.feed((sentence("HE", "HDT", ["274.07", "T"]) + "\r\n").encode(), 3.0)
    assert hdt == Heading(3.0, pytest.approx(math.radians(274.07 - 360.0)))
    # Anemometer: 45 deg clockwise from the bow = from the starboard bow = -45 deg CCW.
    (w,) = p.feed((sentence("WI", "MWV", ["45.0", "R", "10.0", "N", "A"]) + "\r\n").encode(), 4.0)
    assert w == WindReading(4.0, pytest.approx(10.0 * KNOT), pytest.approx(math.radians(-45.0)), True)
    (w,) = p.feed((sentence("WI", "MWV", ["270.0", "T", "36.0", "K", "A"]) + "\r\n").encode(), 5.0)
    assert w.speed == pytest.approx(10.0) and w.angle == pytest.approx(math.radians(90.0)) and not w.relative
    assert p.counters() == {"ok": 5, "bad_checksum": 0, "parse_error": 0, "invalid": 0, "ignored": 0,
                            "too_long": 0}


def test_bad_checksums_missing_checksums_and_junk_are_counted_and_dropped() -> None:
    p = NmeaParser()
    good_mwv = sentence("WI", "MWV", ["10.0", "R", "5.0", "M", "A"])
    stream = "\r\n".join([
        corrupt(GGA),                       # bad checksum
        GGA.split("*")[0],                  # no checksum at all: refused too (check=True)
        corrupt(good_mwv),
        "garbage line",
        "$GPGGA,,,,,,0,,,,,,,,*66",         # valid sentence, no fix
        sentence("WI", "MWV", ["10.0", "R", "5.0", "M", "V"]),   # anemometer says invalid
        sentence("GP", "GSA", ["A", "3", "", "", "", "", "", "", "", "", "", "", "", "", "1.0", "1.0", "1.0"]),
        "X" * 500,                          # far too long
        good_mwv,
    ]) + "\r\n"
    readings = []
    data = stream.encode()
    for i in range(0, len(data), 7):        # arrives in odd-sized chunks, as from a port
        readings += p.feed(data[i:i + 7], 1.0)
    assert [type(r).__name__ for r in readings] == ["WindReading"]
    c = p.counters()
    assert c["bad_checksum"] == 3 and c["ok"] == 1 and c["invalid"] == 2 and c["ignored"] == 1
    assert c["parse_error"] == 1 and c["too_long"] >= 1


def test_nmea_over_a_real_pty() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    port = SerialTransport(os.ttyname(slave), baudrate=4800)
    try:
        lines = [GGA, corrupt(GGA), sentence("HE", "HDT", ["90.0", "T"])]
        os.write(master, ("\r\n".join(lines) + "\r\n").encode())
        p = NmeaParser()
        readings = []
        for _ in range(100):
            readings += p.feed(port.read(0.05), 0.0)
            if len(readings) == 2:
                break
        assert [type(r) for r in readings] == [GnssFix, Heading] and p.bad_checksum == 1
    finally:
        port.close()
        os.close(master)
        os.close(slave)


def test_geodesy_and_estimate_in_the_trailer_frame() -> None:
    # Trailer axis pointing west (bearing 270): a boat 30 m east of the docking point, heading west,
    # is lined up behind the trailer: x = -30, y = 0, psi = 0.
    site = Site(lat_deg=42.0, lon_deg=-83.0, docking_bearing_deg=270.0, antenna=(1.0, 0.0))
    # A degree of longitude at 42 deg N is 82,851 m on WGS84 (geodesy tables); the antenna is 29 m east.
    lon = -83.0 + 29.0 / 82851.0
    x, y = geodetic_to_trailer(42.0, lon, site)
    assert x == pytest.approx(-29.0, abs=0.01) and y == pytest.approx(0.0, abs=1e-6)
    assert bearing_to_psi(math.radians(270.0), site) == pytest.approx(0.0)
    assert bearing_to_psi(math.radians(180.0), site) == pytest.approx(math.pi / 2)  # turned left: CCW +
    est = SimpleEstimator(site)
    est.update(GnssFix(10.0, 42.0, lon, 4, "GGA"))
    est.update(Heading(10.0, math.radians(270.0)))
    est.update(GroundVelocity(10.0, 1.5, math.radians(270.0)))
    state = est.estimate(10.2)
    assert state is not None
    assert state[0] == pytest.approx(-30.0, abs=0.05)    # CG 1 m behind the antenna
    assert state[3] == pytest.approx(1.5) and abs(state[4]) < 1e-9 and state[2] == pytest.approx(0.0)
    assert est.estimate(12.0) is None                    # stale readings: no estimate, not an old one
