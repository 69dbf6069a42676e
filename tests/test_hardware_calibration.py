"""Joystick calibration: the mapping never leaves the measured window; bad files name the bad key."""

from __future__ import annotations

import math
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.calibration import DEFAULT_CALIBRATION_PATH, Calibration, load_calibration

CAL = load_calibration()
PROPS = settings(derandomize=True, database=None, max_examples=300, deadline=None)


def _data() -> dict:
    with open(DEFAULT_CALIBRATION_PATH, "rb") as fh:
        return tomllib.load(fh)


@PROPS
@given(st.floats(-1e5, 1e5), st.floats(-10.0, 10.0))
def test_mapping_stays_in_the_window_and_agrees_with_the_mabx_check(rpm: float, azimuth: float) -> None:
    ax = CAL.to_axes(rpm, azimuth)
    lo, hi = CAL.throttle.window
    assert lo <= ax.throttle_mv <= hi
    lo, hi = CAL.steer.window
    assert lo <= ax.steer_mv <= hi
    assert CAL.check_command(ax.to_message()) is None       # what the laptop sends, the MABx accepts
    assert ax.gear == (0 if abs(rpm) < CAL.throttle.idle_rpm else (1 if rpm > 0 else -1))
    # Realised values: never more than asked (clamping only reduces), and what the voltages give.
    assert abs(ax.rpm) <= abs(rpm) + 1.0 and abs(ax.azimuth) <= abs(azimuth) + 1e-3
    assert CAL.from_axes(ax.throttle_mv, ax.steer_mv) == pytest.approx((ax.rpm, ax.azimuth))


def test_mapping_is_exact_inside_the_window_and_monotonic() -> None:
    for rpm in (630.0, 900.0, 1500.0, 2000.0, -630.0, -1200.0, -2000.0):
        assert CAL.to_axes(rpm, 0.0).rpm == pytest.approx(rpm, abs=2.0)  # 1 mV ~ 1 RPM here
    for az in (-0.6, -0.2, 0.1, 0.6):
        assert CAL.to_axes(1000.0, az).azimuth == pytest.approx(az, abs=1e-3)
    mvs = [CAL.to_axes(r, 0.0).throttle_mv for r in range(-3000, 3001, 50)]
    assert mvs == sorted(mvs)
    assert CAL.to_axes(0.0, 0.0) == CAL.neutral()


def test_inverted_steering_wiring() -> None:
    d = _data()
    d["steer"]["azimuth_at_min_deg"], d["steer"]["azimuth_at_max_deg"] = 37.0, -37.0
    cal = Calibration.from_dict(d)
    assert cal.to_axes(0.0, 0.3).steer_mv < cal.steer.centre_mv < cal.to_axes(0.0, -0.3).steer_mv
    assert cal.to_axes(0.0, 0.3).azimuth == pytest.approx(0.3, abs=1e-3)


@pytest.mark.parametrize("table, key, value, words", [
    ("throttle", "forward_engage_mv", 2400, "forward_engage_mv"),     # inside the neutral side
    ("throttle", "max_mv", 6000, "DAC maximum"),
    ("throttle", "neutral_mv", 2500.5, "whole number"),
    ("throttle", "idle_rpm", 3000, "idle_rpm"),
    ("steer", "azimuth_at_max_deg", -10.0, "opposite signs"),
    ("steer", "margin_mv", -5, "margin"),
    ("limits", "rpm_slew_rpm_per_s", 0, "rpm_slew"),
    ("limits", "gear_dwell_s", float("nan"), "gear_dwell_s"),
    ("limits", "colour", 1, "unknown key"),
])
def test_bad_calibration_names_the_key(table, key, value, words) -> None:
    d = _data()
    d[table][key] = value
    with pytest.raises(ValueError, match=words):
        Calibration.from_dict(d, source="boat.toml")


def test_bad_files(tmp_path) -> None:
    with pytest.raises(ValueError, match="cannot read"):
        Calibration.from_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[throttle\nmin_mv = 1\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        Calibration.from_toml(bad)
    partial = tmp_path / "partial.toml"
    partial.write_text("[throttle]\nmin_mv = 500\n")
    with pytest.raises(ValueError, match="missing"):
        Calibration.from_toml(partial)


def test_non_finite_commands_are_refused() -> None:
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError, match="rpm"):
            CAL.to_axes(bad, 0.0)
        with pytest.raises(ValueError, match="azimuth"):
            CAL.to_axes(0.0, bad)
