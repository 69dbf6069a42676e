"""Simulated identification maneuvers: determinism, helm realism, noise and wind as documented."""

from __future__ import annotations

import math

import numpy as np
import pytest

from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.sysid.log_format import read_logs
from atls_gym.sysid.maneuvers import (CALM, Maneuver, Segment, SensorNoise, WindConditions, paper_maneuvers,
                                      short_maneuvers, simulate_maneuver, simulate_maneuvers, write_maneuvers)
from atls_gym.wind import apparent_wind

QUIET = SensorNoise().scaled(0.0)
STEP = Maneuver("step", "straight", (Segment(6.0, 700.0), Segment(6.0, 1800.0)))
ZIGZAG = Maneuver("zz", "zigzag", (Segment(6.0, 1600.0), Segment(40.0, 1600.0, 20.0, 10.0)))
TURN = Maneuver("turn", "turn", (Segment(3.0, 1200.0), Segment(3.0, 1200.0, 20.0)))


def test_programmes_fit_the_budget_and_the_helm_limits():
    for programme, budget in ((paper_maneuvers(), 600.0), (short_maneuvers(), 300.0)):
        assert sum(m.duration for m in programme) <= budget
        kinds = {m.kind for m in programme}
        assert kinds == {"straight", "turn", "zigzag"}
        for m in programme:
            for s in m.segments:
                assert s.rpm == 0 or P.neutral_rpm < abs(s.rpm) <= P.rpm_max  # in gear, or neutral on purpose
                assert abs(s.azimuth) <= math.degrees(P.azimuth_max) + 1e-9
    # ahead and astern, as in the paper
    assert any(s.rpm < 0 for m in paper_maneuvers() for s in m.segments)
    assert any(s.rpm > 0 and s.azimuth for m in paper_maneuvers() for s in m.segments)
    # the straight runs end with a crash stop (in gear the other way, for m11) and a coast-down (neutral)
    for m in paper_maneuvers():
        if m.kind == "straight":
            rpms = [s.rpm for s in m.segments]
            assert rpms[-1] == 0 and any(a * b < 0 for a, b in zip(rpms[:-1], rpms[1:-1])), m.name


def test_same_seed_same_logs_and_maneuvers_are_independent():
    a = simulate_maneuvers([STEP, TURN], seed=5)
    b = simulate_maneuvers([STEP, TURN], seed=5)
    c = simulate_maneuvers([STEP, TURN], seed=6)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.u, y.u)
        np.testing.assert_array_equal(x.wind_speed, y.wind_speed)
    assert not np.allclose(a[0].u, c[0].u)
    # a maneuver's log does not depend on which others share the batch
    alone = simulate_maneuvers([STEP], seed=5)[0]
    np.testing.assert_array_equal(alone.u, a[0].u)
    single = simulate_maneuver(STEP, rng=np.random.default_rng(np.random.SeedSequence(5).spawn(1)[0]))
    np.testing.assert_array_equal(single.r, alone.r)


def test_helm_log_shows_the_engine_lag_not_the_command():
    log = simulate_maneuvers([STEP], noise=QUIET, wind=CALM, seed=0)[0]
    assert log.t[1] - log.t[0] == pytest.approx(0.1)
    i = int(round(6.3 / 0.1))  # 0.3 s after the step to 1800 RPM, with a 0.6 s time constant
    expected = 1800 - (1800 - 700) * math.exp(-0.3 / P.rpm_time_constant)
    assert log.n_rpm[i] == pytest.approx(expected, rel=0.02)
    assert np.all(np.diff(log.n_rpm[60:]) >= -1e-9)  # monotonic spool-up, no jump to the command
    # straight ahead in calm air: no sway, no yaw, and the speed keeps rising after the step
    assert np.max(np.abs(log.v)) < 1e-9 and np.max(np.abs(log.r)) < 1e-9
    assert log.u[-1] > log.u[60] > 0.5


def test_zigzag_flips_the_azimuth_at_the_heading_threshold():
    log = simulate_maneuvers([ZIGZAG], noise=QUIET, wind=CALM, seed=0)[0]
    alpha = np.degrees(log.alpha[60:])
    flips = np.flatnonzero(np.diff(np.sign(alpha[np.abs(alpha) > 19.0])))
    assert len(flips) >= 4
    assert np.max(np.abs(alpha)) <= 20.0 + 1e-9
    heading = np.degrees(np.unwrap(log.psi[60:]) - log.psi[60])
    assert 10.0 < np.max(np.abs(heading)) < 30.0  # overshoot past the 10 deg threshold, but bounded


def test_noise_levels_and_measured_wind():
    quiet = simulate_maneuvers([STEP], noise=QUIET, seed=2)[0]
    noisy = simulate_maneuvers([STEP], noise=SensorNoise(), seed=2)[0]
    noise = SensorNoise()
    # the same truth (the same draws come first), different measurement: residual std = the setting
    assert np.std(noisy.u - quiet.u) == pytest.approx(noise.velocity, rel=0.15)
    assert np.std(noisy.r - quiet.r) == pytest.approx(noise.yaw_rate, rel=0.15)
    assert np.std(noisy.n_rpm - quiet.n_rpm) == pytest.approx(noise.rpm, rel=0.15)
    # the wind is light, gusty, and what the log holds is the true wind (from the apparent wind)
    lo, hi = WindConditions().speed_range
    assert 0.5 * lo < np.mean(quiet.wind_speed) < 1.5 * hi
    assert np.std(quiet.wind_speed) > 0.02
    app_speed, app_angle = apparent_wind(quiet.u, quiet.v, quiet.psi, quiet.wind_speed, quiet.wind_from)
    assert np.all(app_speed >= 0)
    assert np.std(noisy.wind_speed - quiet.wind_speed) > 0.1  # anemometer noise reaches the log


def test_noise_settings_validate():
    with pytest.raises(ValueError, match="velocity"):
        SensorNoise(velocity=-0.1)
    with pytest.raises(ValueError, match="noise factor"):
        SensorNoise().scaled(float("nan"))
    assert SensorNoise().scaled(2.0).heading == pytest.approx(2 * SensorNoise().heading)
    with pytest.raises(ValueError, match="speed_range"):
        WindConditions(speed_range=(3.0, 1.0))
    with pytest.raises(ValueError, match="duration"):
        Segment(0.0, 1000.0)
    with pytest.raises(ValueError, match="kind"):
        Maneuver("m", "drift", (Segment(1.0, 700.0),))


def test_written_logs_read_back(tmp_path):
    logs = simulate_maneuvers([STEP, TURN], seed=1)
    paths = write_maneuvers(tmp_path / "out", logs)
    assert [p.rsplit("/", 1)[-1] for p in paths] == ["step.csv", "turn.csv"]
    back = read_logs([tmp_path / "out"])
    assert [b.name for b in back] == ["step", "turn"]
    np.testing.assert_array_equal(back[1].alpha, logs[1].alpha)
    assert back[0].meta["kind"] == "straight"


def test_helm_logged_late_by_the_delay_asked():
    aligned, late = (simulate_maneuvers([STEP, TURN], noise=QUIET, wind=CALM, seed=3, helm_delay=d)
                     for d in (0.0, 0.05))
    for a, b in zip(aligned, late):
        np.testing.assert_array_equal(a.u, b.u)   # the same motion: only the helm's time stamps move
        np.testing.assert_array_equal(a.psi, b.psi)
        for f in ("n_rpm", "alpha"):
            np.testing.assert_allclose(getattr(b, f), np.interp(a.t - 0.05, a.t, getattr(a, f)))
        assert "helm_delay_s" in b.meta and "helm_delay_s" not in a.meta
    i = int(round(6.0 / 0.1)) + 1   # just after the step to 1800 RPM the late log still shows less
    assert late[0].n_rpm[i] < aligned[0].n_rpm[i]
    with pytest.raises(ValueError, match="helm_delay"):
        simulate_maneuvers([STEP], helm_delay=float("nan"))
