"""Buffer point rules (paper V-B): look-ahead on the path, 50 m threshold, upwind shift, reaching it."""

import math

import numpy as np
import pytest

from mpc_agent.buffer_point import buffer_point, clamp_arclength, projected_distance
from mpc_agent.reference import reference_path

BOW = 4.18


@pytest.fixture
def path():
    # Far out and off to the side: the straight run (60 m) covers the 50 m threshold (the paper's case).
    return reference_path((-160.0, 40.0, -0.3), BOW, 60.0, 25.0)


def _bow_distance(pose):
    return projected_distance(pose[0] + BOW * math.cos(pose[2]), pose[1] + BOW * math.sin(pose[2]))


def test_lookahead_point_on_path_without_wind(path):
    bp = buffer_point(path, 10.0, lookahead=25.0, threshold=50.0, bow_offset=BOW, wind_speed=0.0, wind_from=0.0,
                      gain=0.5)
    assert not bp.loading
    assert bp.s_target == pytest.approx(35.0)
    assert bp.pose == pytest.approx(tuple(path.sample(35.0)))
    assert bp.shift == (0.0, 0.0)


def test_never_closer_than_threshold(path):
    s_clamp = clamp_arclength(path, 50.0, BOW)
    # The clamp is where the bow-equivalent reaches 50 m on the final straight.
    assert _bow_distance(path.sample(s_clamp)) == pytest.approx(50.0, abs=0.05)
    for s in np.linspace(0.0, s_clamp - 5.0, 40):
        bp = buffer_point(path, float(s), lookahead=30.0, threshold=50.0, bow_offset=BOW, wind_speed=0.0,
                          wind_from=0.0, gain=0.5, s_clamp=s_clamp)
        assert not bp.loading
        assert _bow_distance(bp.pose) >= 50.0 - 1e-6
    # A wind blowing from the trailer would shift the point upwind, toward the trailer: it is cut back.
    bp = buffer_point(path, s_clamp - 10.0, lookahead=30.0, threshold=50.0, bow_offset=BOW, wind_speed=8.0,
                      wind_from=0.0, gain=1.0, s_clamp=s_clamp)
    assert _bow_distance(bp.pose) == pytest.approx(50.0, abs=1e-6)


@pytest.mark.parametrize("wind_from", [0.5 * math.pi, -0.5 * math.pi, math.pi, 2.5])
def test_shift_is_upwind_and_proportional_to_speed(path, wind_from):
    kw = dict(lookahead=20.0, threshold=50.0, bow_offset=BOW, wind_from=wind_from, gain=0.7)
    calm = buffer_point(path, 0.0, wind_speed=0.0, **kw)
    windy = buffer_point(path, 0.0, wind_speed=6.0, **kw)
    dx, dy = windy.pose[0] - calm.pose[0], windy.pose[1] - calm.pose[1]
    # Toward where the wind comes from (against the wind), by gain x speed.
    assert dx * math.cos(wind_from) + dy * math.sin(wind_from) == pytest.approx(0.7 * 6.0, rel=1e-6)
    assert abs(-dx * math.sin(wind_from) + dy * math.cos(wind_from)) < 1e-9
    stronger = buffer_point(path, 0.0, wind_speed=12.0, **kw)
    assert math.hypot(*stronger.shift) == pytest.approx(2 * math.hypot(*windy.shift))


def test_inside_threshold_the_docking_point_is_the_reference(path):
    s_clamp = clamp_arclength(path, 50.0, BOW)
    before = buffer_point(path, s_clamp - 5.0, lookahead=25.0, threshold=50.0, bow_offset=BOW, wind_speed=5.0,
                          wind_from=1.0, gain=0.5, reached_tolerance=3.0)
    assert not before.loading
    reached = buffer_point(path, s_clamp - 2.0, lookahead=25.0, threshold=50.0, bow_offset=BOW, wind_speed=5.0,
                           wind_from=1.0, gain=0.5, reached_tolerance=3.0)
    assert reached.loading
    assert reached.pose == pytest.approx((-BOW, 0.0, 0.0))
    assert reached.shift == (0.0, 0.0)  # the docking point itself, not shifted
    forced = buffer_point(path, 0.0, lookahead=25.0, threshold=50.0, bow_offset=BOW, wind_speed=0.0,
                          wind_from=0.0, gain=0.5, force_loading=True)
    assert forced.loading


def test_bad_arguments_raise(path):
    with pytest.raises(ValueError, match="lookahead"):
        buffer_point(path, 0.0, lookahead=0.0, threshold=50.0, bow_offset=BOW, wind_speed=0.0, wind_from=0.0,
                     gain=0.5)
