"""Blendermann wind loads, signs for wind from either side, gusts."""

import math

import numpy as np
import pytest

from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.wind import GustModel, apparent_wind, gauss_markov_step, wind_load


def blendermann_handbook(gamma, V, p=P):
    """Fossen's handbook form (y to starboard, z down), valid for 0 <= gamma <= pi."""
    assert 0 <= gamma <= math.pi
    cdl_af = p.cdl_af_bow if gamma <= math.pi / 2 else p.cdl_af_stern
    cdl = cdl_af * p.area_frontal / p.area_lateral
    den = 1 - 0.5 * p.delta * (1 - cdl / p.cdt) * math.sin(2 * gamma) ** 2
    cx, cy = -cdl_af * math.cos(gamma) / den, p.cdt * math.sin(gamma) / den
    cn = (p.windage_sL / p.loa - 0.18 * (gamma - math.pi / 2)) * cy
    q = 0.5 * p.rho_air * V ** 2
    return q * cx * p.area_frontal, q * cy * p.area_lateral, q * cn * p.area_lateral * p.loa


def load_at_rest(speed, gamma):
    """Wind load on a boat at rest, heading 0, for an apparent wind from ``gamma`` (bow 0, port +)."""
    return np.array(wind_load(0.0, 0.0, 0.0, speed, gamma, P), dtype=float)


def test_headwind_pushes_back_only():
    X, Y, N = load_at_rest(8.0, 0.0)
    assert X < 0 and abs(Y) < 1e-9 and abs(N) < 1e-9
    X, Y, N = load_at_rest(8.0, math.pi)
    assert X > 0 and abs(Y) < 1e-9


def test_wind_from_port_pushes_to_starboard_and_back():
    X, Y, N = load_at_rest(8.0, math.pi / 2)        # from port
    assert Y < 0                                     # y is to port: pushed to starboard
    X2, Y2, N2 = load_at_rest(8.0, -math.pi / 2)    # from starboard
    assert Y2 > 0 and Y2 == pytest.approx(-Y)


@pytest.mark.parametrize("gamma", np.linspace(0.05, math.pi - 0.05, 9))
def test_matches_handbook_at_abs_gamma_with_sign(gamma):
    for sign in (1.0, -1.0):
        X, Y, N = load_at_rest(7.0, sign * gamma)
        hx, hy, hn = blendermann_handbook(gamma, 7.0)
        # our frame has y to port, z up: Y and N are the handbook's negated, times sign(gamma)
        assert X == pytest.approx(hx, rel=1e-6)
        assert Y == pytest.approx(-sign * hy, rel=1e-6)
        assert N == pytest.approx(-sign * hn, rel=1e-6, abs=1e-6)


def test_bow_quarter_wind_turns_the_bow_downwind():
    # from 45 deg on the port bow: bow pushed to starboard (clockwise, N < 0); mirrored for starboard
    assert load_at_rest(8.0, math.pi / 4)[2] < 0
    assert load_at_rest(8.0, -math.pi / 4)[2] > 0


def test_apparent_wind_from_own_motion_and_heading():
    speed, angle = apparent_wind(2.0, 0.0, 0.3, 0.0, 0.0)
    assert speed == pytest.approx(2.0) and angle == pytest.approx(0.0)
    # true wind from +y (trailer frame) on a boat heading +x at rest: from port
    speed, angle = apparent_wind(0.0, 0.0, 0.0, 5.0, math.pi / 2)
    assert speed == pytest.approx(5.0) and angle == pytest.approx(math.pi / 2)
    # the same wind seen by a boat heading +y: from ahead
    speed, angle = apparent_wind(0.0, 0.0, math.pi / 2, 5.0, math.pi / 2)
    assert angle == pytest.approx(0.0, abs=1e-12)


def test_load_scales_with_dynamic_pressure():
    a, b = load_at_rest(4.0, 1.0), load_at_rest(8.0, 1.0)
    assert np.allclose(b, 4 * a)


def test_gauss_markov_statistics():
    rng = np.random.default_rng(3)
    g = GustModel()
    x, xs = 0.0, []
    for xi in rng.standard_normal(200_000):
        x = gauss_markov_step(x, xi, 0.1, g.speed_time_constant, 1.2)
        xs.append(x)
    xs = np.array(xs)
    assert xs.std() == pytest.approx(1.2, rel=0.05)
    lag = int(g.speed_time_constant / 0.1)
    rho = np.corrcoef(xs[:-lag], xs[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.03)


def test_gust_model_validation():
    with pytest.raises(ValueError, match="speed_time_constant"):
        GustModel(speed_time_constant=0.0)
    with pytest.raises(ValueError, match="direction_sigma"):
        GustModel(direction_sigma=float("nan"))


def _scenario_winds(scenario: str, boats: int = 300, steps: int = 1200) -> tuple[np.ndarray, np.ndarray]:
    """Mean winds (boats,) and the true wind speed of every step (steps, boats) of a scenario's episodes,
    boats idling in neutral (the wind does not depend on the boat)."""
    from gymnasium.utils import seeding

    from atls_gym.scenarios import get_scenario, sample_start
    from atls_gym.sensors import SensorParams
    from atls_gym.layout import REPORT
    from atls_gym.simulator import BoatSimulator
    from atls_gym.trailer import TrailerParams

    sim = BoatSimulator(boats, P, TrailerParams(), SensorParams(), localization="truth")
    rngs = [seeding.np_random(i)[0] for i in range(boats)]
    means = []
    for i, rng in enumerate(rngs):
        start = sample_start(rng, get_scenario(scenario), {"initial_pose": (-200.0, 0.0, math.pi)})
        means.append(start.wind_speed)
        sim.reset_boat(i, rng, start)
    speeds = []
    for _ in range(steps):
        sim.step(rngs)
        speeds.append(sim.report[:, REPORT["wind_speed"]].copy())
    return np.array(means), np.array(speeds)


def test_paper_wind_with_gusts_stays_within_11_m_s_around_6():
    """The paper's site: wind 'around 6 [m/s] or higher' that 'does not exceed 11 [m/s]' (section VI)."""
    means, speeds = _scenario_winds("paper")
    assert speeds.max() <= 11.0
    assert 5.5 < means.mean() < 6.5 and 5.5 < speeds.mean() < 6.5
    assert (speeds.max(axis=0) > 10.5).mean() > 0.1   # the limit is reached, gusts are not just small
    assert np.std(np.diff(speeds, axis=0)) > 0.1       # and the wind still gusts below it
    # beyond the paper: 'strong' has no limit and goes past it
    _, strong = _scenario_winds("strong", boats=60, steps=300)
    assert strong.max() > 15.0
