"""Bailing mechanism (paper V-E): the funnel-shaped feasible set and the Schmitt trigger."""

import math

import numpy as np
import pytest

from atls_gym.params import PREMIER_INTRIGUE
from mpc_agent.bail import (SchmittTrigger, crab_angle, funnel_margin, loading_capability, reverse_action,
                            stopping_distance, wind_drift)

R, U = 23.0, 1.3


def margin(x, y, psi=0.0, **kw):
    return funnel_margin(x, y, psi, radius=R, surge=U, entry_x=-7.0, lateral_tolerance=0.2, **kw)


def _env_run(rpm, azimuth, seconds):
    """The env's own boat (TrailerLoading-v0, true state, still air, no current) held at ``rpm`` and
    ``azimuth`` [rad] from rest far from the trailer, engine lag and steering rate included; the true
    states (T, 6) of the run."""
    import gymnasium as gym

    import atls_gym  # noqa: F401

    P = PREMIER_INTRIGUE
    env = gym.make("TrailerLoading-v0", scenario="calm", localization="truth", max_episode_steps=100000)
    env.reset(seed=0, options={"initial_pose": (-150.0, 0.0, 0.0), "initial_speed": 0.0, "wind_speed": 0.0,
                               "gusts": False, "current": None})
    action = np.array([rpm / P.rpm_max, azimuth / P.azimuth_max], np.float32)
    states = []
    for _ in range(int(round(seconds / env.unwrapped.dt))):
        _, _, term, trunc, info = env.step(action)
        assert not (term or trunc), info.get("failure_reason")
        states.append(info["true_state"])
    env.close()
    return np.array(states)


def _circle_radius(xy):
    """Radius [m] of the least-squares circle through the points xy (n, 2) (Kasa's algebraic fit)."""
    a = np.column_stack([2.0 * xy, np.ones(len(xy))])
    (cx, cy, c), *_ = np.linalg.lstsq(a, (xy ** 2).sum(axis=1), rcond=None)
    return math.sqrt(c + cx * cx + cy * cy)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_capability_matches_a_long_steady_turn_of_the_env(sign):
    """The bail's U and r_max at the loading RPM limit against the env's boat: a 120 s straight run and a
    240 s turn at full azimuth (the last 120 s measured, more than a full circle), within 2 %."""
    P = PREMIER_INTRIGUE
    rpm = 650.0   # the loading-zone limit (TrailerParams.zone_rpm_limit, MPCConfig.docking_rpm_limit)
    cap = loading_capability(P, rpm)
    straight = _env_run(rpm, 0.0, 120.0)
    turn = _env_run(rpm, sign * P.azimuth_max, 240.0)[-1200:]
    surge = float(np.mean(straight[-100:, 3]))
    yaw_rate = float(np.mean(turn[:, 5]))
    assert np.ptp(straight[-100:, 3]) < 1e-3 * surge and np.ptp(turn[:, 5]) < 1e-3 * abs(yaw_rate)   # steady
    assert cap.surge == pytest.approx(surge, rel=0.02)
    assert cap.yaw_rate == pytest.approx(abs(yaw_rate), rel=0.02)
    assert cap.radius == pytest.approx(surge / abs(yaw_rate), rel=0.02)
    # The funnel's radius (the straight-line speed turned at r_max) is conservative: the boat slows in the
    # turn, so its track is a tighter circle (speed in the turn / yaw rate).
    track = _circle_radius(turn[:, :2])
    assert track == pytest.approx(float(np.mean(np.hypot(turn[:, 3], turn[:, 4]))) / abs(yaw_rate), rel=0.01)
    assert track < cap.radius


def test_funnel_shape():
    # Aligned on the axis: the whole distance to the trailer's entry is spare.
    assert margin(-40.0, 0.0) == pytest.approx(33.0)
    # More lateral offset needs more distance, and the offset that is still feasible grows with distance.
    assert margin(-30.0, 2.0) < margin(-30.0, 1.0) < margin(-30.0, 0.0)

    def widest(x):
        ys = np.linspace(0.0, 20.0, 2001)
        ok = [y for y in ys if margin(x, y) >= 0]
        return max(ok)

    w = [widest(x) for x in (-12.0, -20.0, -35.0)]
    assert w[0] < w[1] < w[2]
    # Small offsets: two opposite arcs need ~2 sqrt(R y) of along-track distance (a parabolic funnel).
    y = 1.2
    need = 33.0 - margin(-40.0, y)
    assert need == pytest.approx(2 * math.sqrt(R * (y - 0.2)), rel=0.05)


def test_a_heading_just_past_the_tolerance_is_feasible_on_the_axis():
    # On the axis, 21 m before the entry, heading 0.01-0.5 deg past the 2 deg tolerance, no drift: turning
    # back (a shallow S) costs under 3 R th0 < 0.7 m of the distance. (A grid of straight headings 0.25 deg apart
    # found no S-manoeuvre here and returned -inf: a false bail of a lined-up boat.)
    for excess_deg in (0.01, 0.05, 0.2, 0.5):
        psi = math.radians(2.0 + excess_deg)
        m = margin(-28.0, 0.0, psi=psi)
        assert 21.0 - 3 * R * math.radians(excess_deg) <= m <= 21.0, (excess_deg, m)
        assert margin(-28.0, 0.0, psi=-psi) == pytest.approx(m)
    # ... and the margin stays continuous as the excess grows through the old grid's spacing.
    ms = [margin(-28.0, 0.1, psi=math.radians(2.0 + e)) for e in np.linspace(0.0, 1.0, 101)]
    assert np.all(np.isfinite(ms)) and np.max(np.abs(np.diff(ms))) < 0.1


def test_heading_toward_the_axis_helps_and_away_hurts():
    assert margin(-25.0, 2.0, psi=-0.2) > margin(-25.0, 2.0, psi=0.0) > margin(-25.0, 2.0, psi=0.2)


def test_drift_toward_the_axis_helps():
    # Boat 3 m left of the axis; a drift to the right (negative) carries it toward the axis.
    assert margin(-25.0, 3.0, drift=-0.2) > margin(-25.0, 3.0, drift=0.0) > margin(-25.0, 3.0, drift=0.2)


def test_wind_drift_direction():
    cap = loading_capability(PREMIER_INTRIGUE, 650.0)
    port = wind_drift(PREMIER_INTRIGUE, cap.surge, 0.0, 6.0, 0.5 * math.pi)   # wind from port
    assert port < 0                                                             # pushes to starboard
    assert wind_drift(PREMIER_INTRIGUE, cap.surge, 0.0, 6.0, -0.5 * math.pi) == pytest.approx(-port)
    assert wind_drift(PREMIER_INTRIGUE, cap.surge, 0.0, 0.0, 1.0) == 0.0


def test_schmitt_trigger_does_not_chatter_on_a_noisy_boundary():
    rng = np.random.default_rng(0)
    # A margin hovering around 0 with noise, then clearly feasible.
    values = np.concatenate([0.5 * np.sin(np.arange(200) / 7.0) + rng.normal(0, 1.0, 200),
                             8.0 + rng.normal(0, 1.0, 100)])
    naive = np.diff((values < 0).astype(int)) != 0
    assert naive.sum() > 20  # the test input does chatter across a single threshold
    trig = SchmittTrigger(enter_below=0.0, exit_above=6.0, enter_dwell=3, exit_dwell=5)
    states = np.array([trig.update(v) for v in values])
    switches = np.count_nonzero(np.diff(states.astype(int)))
    assert switches == 2           # on once in the noisy band, off once when clearly feasible
    assert states[150] and not states[-1]


def test_schmitt_trigger_dwell_and_validation():
    trig = SchmittTrigger(0.0, 5.0, enter_dwell=3, exit_dwell=2)
    assert [trig.update(v) for v in (-1, -1, 1, -1, -1, -1)] == [False, False, False, False, False, True]
    assert [trig.update(v) for v in (6, 4, 6, 6)] == [True, True, True, False]
    with pytest.raises(ValueError):
        SchmittTrigger(1.0, 0.0)


def test_reverse_action_holds_heading():
    P = PREMIER_INTRIGUE
    rpm, alpha = reverse_action(0.1, 0.0, 0.0, -650.0, P)
    assert rpm == -650.0
    # In reverse a positive azimuth yaws CCW, so a heading left of the hold (positive) needs alpha < 0.
    assert alpha < 0
    assert abs(reverse_action(0.0, 0.0, 0.0, -650.0, P)[1]) < 1e-12


def test_crab_angle_cancels_the_drift_up_to_its_cap():
    crab, rest = crab_angle(1.3, -0.05, math.radians(3.0))
    assert crab > 0                                   # drift to starboard: point the bow to port
    assert 1.3 * math.sin(crab) - 0.05 == pytest.approx(0.0, abs=1e-12) and rest == pytest.approx(0.0, abs=1e-12)
    crab, rest = crab_angle(1.3, -0.3, math.radians(3.0))
    assert crab == pytest.approx(math.radians(3.0))   # capped: the hull must clear the rails
    assert rest == pytest.approx(-0.3 + 1.3 * math.sin(math.radians(3.0))) and rest < 0


def test_funnel_counts_a_boat_crabbing_on_the_axis_as_aligned():
    # 6 m/s from port pushes the boat to starboard; on the axis 5 m before the rails, heading 2.5 deg into the
    # wind. Measured from the docking heading with the raw drift the funnel calls it infeasible (the old
    # false bail); measured from the crab angle with the drift the crab leaves, it has its 5 m to spare.
    P = PREMIER_INTRIGUE
    cap = loading_capability(P, 650.0)
    drift = wind_drift(P, cap.surge, 0.0, 6.0, 0.5 * math.pi)
    crab, rest = crab_angle(cap.surge, drift, math.radians(3.0))
    psi = math.radians(2.5)
    kw = dict(radius=cap.radius, surge=cap.surge, entry_x=-7.0, lateral_tolerance=0.2)
    assert funnel_margin(-12.0, 0.0, psi, drift=drift, **kw) < 0
    assert funnel_margin(-12.0, 0.0, psi - crab, drift=rest, **kw) == pytest.approx(5.0)
    # ... while a boat pointing 10 deg downwind of the crab that close is still infeasible.
    assert funnel_margin(-12.0, 0.0, psi - crab - math.radians(10.0), drift=rest, **kw) < 0


def test_stopping_distance_grows_with_speed():
    P = PREMIER_INTRIGUE
    d = [stopping_distance(P, u, 650.0) for u in (0.8, 1.3, 1.6)]
    assert 0 < d[0] < d[1] < d[2]
    assert 4.0 < d[1] < 12.0   # ~7 m from 1.3 m/s at 650 RPM: reverse thrust near neutral is weak
