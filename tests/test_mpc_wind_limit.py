"""The steady-wind limit at the loading zone's RPM (mpc_agent.wind_limit) against the env's equations."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from atls_gym.dynamics import state_derivative
from atls_gym.trailer import TrailerParams
from mpc_agent.wind_limit import holdable_wind

T = TrailerParams()


@pytest.mark.parametrize("deg, crab", [(30, 4), (90, 4), (90, 30), (120, 10)])
def test_the_run_is_a_steady_run_up_the_axis_of_the_envs_equations(deg, crab):
    run = holdable_wind(math.radians(deg), max_crab=math.radians(crab))
    assert run.duty == pytest.approx(1.0, abs=1e-6)   # these limits use all the thrust there is: no duty cycle
    d = state_derivative(run.state, [run.rpm, run.alpha], wind=(run.wind_speed, math.radians(deg)))
    ground_speed = d[0]
    np.testing.assert_allclose(d[1:], 0.0, atol=1e-6)            # no drift across, no turn, no acceleration
    assert T.min_loading_speed - 1e-6 <= ground_speed <= T.max_loading_speed + 1e-6
    assert abs(run.psi) <= math.radians(crab) + 1e-6 and abs(run.alpha) <= math.radians(35.0) + 1e-6
    assert run.rpm == T.zone_rpm_limit


def test_a_headwind_limit_is_where_full_thrust_at_650_rpm_meets_the_drag_at_the_slowest_loading_speed():
    # Independently: straight into the wind the boat needs no crab nor azimuth, and the limit is the wind at
    # which the surge acceleration at min_loading_speed and 650 RPM is zero (a root of the env's equations).
    state = np.array([0.0, 0.0, 0.0, T.min_loading_speed, 0.0, 0.0])
    du = lambda w: state_derivative(state, [T.zone_rpm_limit, 0.0], wind=(w, 0.0))[3]   # noqa: E731
    expected = brentq(du, 0.0, 40.0)
    assert holdable_wind(0.0).wind_speed == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize("deg", [45, 90, 135])
def test_a_looser_crab_bound_holds_at_least_as_much_wind_and_a_beam_wind_needs_a_crab(deg):
    winds = [holdable_wind(math.radians(deg), max_crab=math.radians(c)).wind_speed for c in (4, 10, 30)]
    assert winds[0] < winds[1] <= winds[2] + 1e-6


def test_bad_arguments_name_the_value():
    with pytest.raises(ValueError, match="wind_from must be finite"):
        holdable_wind(float("nan"))
    with pytest.raises(ValueError, match=r"max_crab must lie in \(0, pi/2\).*got 0.0"):
        holdable_wind(0.0, max_crab=0.0)
