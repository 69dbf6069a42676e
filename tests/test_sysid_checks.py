"""Unit and convention checks of sysid logs: consistent logs pass, each usual mistake is refused with a
one-line message naming the column and the unit or convention; ``checks=False`` lets a log through."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from atls_gym.params import PREMIER_INTRIGUE as TABLE_I
from atls_gym.sysid.checks import check_logs, find_problems
from atls_gym.sysid.fit import fit_logs
from atls_gym.sysid.log_format import true_wind_from_apparent
from atls_gym.sysid.maneuvers import SensorNoise, short_maneuvers, simulate_maneuvers
from atls_gym.wind import apparent_wind

KNOT = 0.514444  # m/s


@pytest.fixture(scope="module")
def logs():
    return simulate_maneuvers(short_maneuvers(), TABLE_I, SensorNoise(), seed=5)


def _each(logs, **change):
    """Every log with the given columns replaced by functions of the log."""
    return [dataclasses.replace(log, **{k: f(log) for k, f in change.items()}) for log in logs]


def _wrap(x):
    return np.angle(np.exp(1j * x))


def _refused(logs, *fragments):
    with pytest.raises(ValueError) as info:
        check_logs(logs)
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_simulated_logs_pass_at_default_and_triple_noise(logs):
    noisy = simulate_maneuvers(short_maneuvers(), TABLE_I, SensorNoise().scaled(3.0), seed=1)
    for trial in (logs, noisy):
        assert find_problems(trial) == []
        check_logs(trial)


def test_speeds_in_knots_are_refused(logs):
    message = _refused(_each(logs, u=lambda g: g.u / KNOT, v=lambda g: g.v / KNOT),
                       "u_mps looks like knots: 1.94x the track speed", "v_mps looks like knots")
    lines = message.splitlines()[1:]
    assert len(lines) == 2 and all(line.startswith("  ") for line in lines)   # one line per column
    assert "(and 4 other logs)" in lines[0]
    _refused(_each(logs, u=lambda g: g.u * 3.6), "u_mps looks like km/h: 3.60x")


def test_angles_in_degrees_are_refused(logs):
    _refused(_each(logs, psi=lambda g: np.degrees(g.psi)), "psi_rad looks like degrees")
    _refused(_each(logs, psi=lambda g: np.degrees(g.psi) % 360.0), "psi_rad looks like degrees")
    _refused(_each(logs, r=lambda g: np.degrees(g.r)), "r_radps looks like deg/s: 57.")
    _refused(_each(logs, alpha=lambda g: np.degrees(g.alpha)), "alpha_rad looks like degrees")
    _refused(_each(logs, wind_from=lambda g: np.degrees(g.wind_from)), "wind_from_rad looks like degrees")
    _refused(_each(logs, wind_from=lambda g: np.degrees(g.wind_from) % 360.0), "wind_from_rad looks like degrees")
    # heading and yaw rate both in degrees agree with each other: the track tells, and both are named
    _refused(_each(logs, psi=lambda g: np.degrees(g.psi), r=lambda g: np.degrees(g.r)),
             "psi_rad looks like degrees", "r_radps looks like deg/s")


def test_frame_conventions_are_refused(logs):
    _refused(_each(logs, v=lambda g: -g.v), "v_mps has the wrong sign", "NED")
    _refused(_each(logs, r=lambda g: -g.r), "r_radps has the wrong sign")
    _refused(_each(logs, psi=lambda g: _wrap(math.pi / 2 - g.psi)), "psi_rad looks like a compass heading")
    _refused(_each(logs, psi=lambda g: np.degrees(_wrap(math.pi / 2 - g.psi)) % 360.0),
             "psi_rad looks like a compass heading in degrees")
    _refused(_each(logs, psi=lambda g: _wrap(g.psi - math.pi / 2)), "psi_rad is -90 deg off the direction of the track")
    _refused(_each(logs, x=lambda g: g.x * 1e-5, y=lambda g: g.y * 1e-5), "x_m, y_m hardly move", "latitude")


def test_a_signed_rpm_against_the_gear_is_refused(logs):
    gear = [np.where(np.abs(g.n_rpm) >= TABLE_I.neutral_rpm, np.sign(g.n_rpm), 0.0) for g in logs]
    consistent = [dataclasses.replace(g, gear=k) for g, k in zip(logs, gear)]
    check_logs(consistent)
    astern = next(i for i, g in enumerate(logs) if g.name == "straight_astern")
    flipped = list(consistent)
    flipped[astern] = dataclasses.replace(consistent[astern], gear=-consistent[astern].gear)
    _refused(flipped, "n_rpm = -", "other sign than gear = 1")


# ------------------------------------------------------------------- wind conventions, from the fit
def _apparent(g):
    return apparent_wind(g.u, g.v, g.psi, g.wind_speed, g.wind_from)


def _converted_from_clockwise(g):   # an NMEA MWV angle (clockwise) given to the converter as it is
    speed, angle = _apparent(g)
    return true_wind_from_apparent(speed, -angle, g.u, g.v, g.psi)


WRONG_WIND = {
    "blows to": (lambda g: (g.wind_speed, _wrap(g.wind_from + math.pi)), "the direction the wind blows to"),
    "meteorological": (lambda g: (g.wind_speed, _wrap(math.pi / 2 - g.wind_from)), "clockwise from north"),
    "apparent": (_apparent, "look like the anemometer's apparent wind"),
    "MWV sign": (_converted_from_clockwise, "apparent angle clockwise from the bow"),
}


@pytest.mark.parametrize("case", sorted(WRONG_WIND))
def test_wrong_wind_angles_are_refused_by_the_fit(logs, case):
    convert, fragment = WRONG_WIND[case]
    wrong = [dataclasses.replace(g, wind_speed=w[0], wind_from=w[1]) for g, w in ((g, convert(g)) for g in logs)]
    check_logs(wrong)   # kinematically these are consistent: only the wind load against the motion tells
    with pytest.raises(ValueError, match="fail the unit checks") as info:
        fit_logs(wrong, helm_delay=0.0)
    assert fragment in str(info.value) and "wind as logged" in str(info.value)
    fit_logs(wrong, helm_delay=0.0, checks=False)   # the override fits them anyway


def test_right_wind_passes_the_fit_and_checks_false_skips_the_kinematic_ones(logs):
    fit_logs(logs, helm_delay=0.0)
    knots = _each(logs, u=lambda g: g.u / KNOT)
    with pytest.raises(ValueError, match="u_mps looks like knots"):
        fit_logs(knots)
    fit_logs(knots, helm_delay=0.0, checks=False)   # refused only by the checks: garbage in, but a result
