"""Trailer checks: loaded, misaligned, too fast, collision, grounding, out of bounds, loading zone."""

import math

import numpy as np
import pytest

from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.trailer import (COLLISION, GROUNDED, LOADED, MISALIGNED, OUT_OF_BOUNDS, RUNNING, TOO_FAST,
                              TrailerParams, docking_errors, in_loading_zone, trailer_status)

T = TrailerParams()
DOCKED_X = -P.bow_offset


def status(x, y, psi, u=1.0):
    return int(trailer_status(x, y, psi, u, P, T))


def test_lined_up_at_the_winch_at_loading_speed_loads():
    assert status(DOCKED_X, 0.0, 0.0, 1.0) == LOADED
    assert status(DOCKED_X - 0.4, 0.0, math.radians(3), 0.5) == LOADED


def test_arrival_outside_tolerances():
    assert status(DOCKED_X, 0.0, 0.0, 2.5) == TOO_FAST
    assert status(DOCKED_X, 0.0, 0.0, 0.1) == RUNNING           # creeping: not yet on the bunks
    assert status(DOCKED_X, 0.0, math.radians(8), 1.0) == MISALIGNED


def test_rails_and_ramp():
    half = 0.5 * P.beam + T.clearance
    # bow corner inside a rail, halfway along the trailer
    assert status(-3.0 - P.bow_offset, half + 0.05 - 0.5 * P.beam, 0.0) == COLLISION
    # beside the trailer on the ramp
    assert status(-3.0 - P.bow_offset, 6.0, 0.0) == GROUNDED
    # on the shore
    assert status(10.0, 30.0, 0.0) == GROUNDED
    # in deep water behind the trailer
    assert status(-30.0, 4.0, 0.5) == RUNNING


def test_rail_post_inside_the_hull_is_a_collision():
    half = 0.5 * P.beam + T.clearance + 0.5 * T.rail_width
    # hull centred on the rear post of the port rail, sideways: no corner on the rail itself
    assert status(-T.length, half, math.pi / 2) == COLLISION


def test_out_of_bounds():
    assert status(-300.0, 0.0, 0.0) == OUT_OF_BOUNDS


def test_errors_and_zone():
    lon, lat, head, dist = docking_errors(-10.0 - P.bow_offset, 1.0, 2 * math.pi, P)
    assert (lon, lat) == pytest.approx((-10.0, 1.0)) and dist == pytest.approx(math.hypot(10, 1))
    lon, lat, head, dist = docking_errors(0.0, 0.0, 2 * math.pi + 0.1, P)
    assert head == pytest.approx(0.1) and (lon, lat) == pytest.approx((P.bow_offset * math.cos(0.1), P.bow_offset * math.sin(0.1)))
    assert in_loading_zone(-15.0, 0.0, 0.0, P, T)
    assert not in_loading_zone(-30.0, 0.0, 0.0, P, T)
    assert not in_loading_zone(-15.0, 9.0, 0.0, P, T)


def test_vectorised_over_boats():
    xs = np.array([DOCKED_X, -30.0, -300.0])
    got = trailer_status(xs, np.zeros(3), np.zeros(3), np.ones(3), P, T)
    assert list(got.astype(int)) == [LOADED, RUNNING, OUT_OF_BOUNDS]


def test_trailer_params_validation():
    with pytest.raises(ValueError, match="clearance"):
        TrailerParams(clearance=-0.3)
    with pytest.raises(ValueError, match="min_loading_speed"):
        TrailerParams(min_loading_speed=3.0)
