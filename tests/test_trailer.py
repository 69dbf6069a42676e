"""Trailer checks: loaded, misaligned, too fast, collision, grounding, out of bounds, loading zone."""

import math

import numpy as np
import pytest

from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.trailer import (COLLISION, GROUNDED, LOADED, MISALIGNED, OUT_OF_BOUNDS, RUNNING, TOO_FAST,
                              TrailerParams, docking_errors, guide_on_contact, guide_on_outlines, in_loading_zone,
                              trailer_status)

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
    assert status(math.nan, 0.0, 0.0) == OUT_OF_BOUNDS   # a diverged (NaN) state ends the episode too


def test_a_boat_creeping_past_the_stop_runs_aground_on_the_shore():
    assert status(DOCKED_X + 0.5, 0.0, 0.0, 0.1) == RUNNING    # creeping over the bunks: keeps going
    assert status(DOCKED_X + T.shore_x + 0.5, 0.0, 0.0, 0.1) == GROUNDED
    assert status(DOCKED_X + 6.0, 0.0, 0.0, 0.0) == GROUNDED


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


# ------------------------------------------------------------------ guide-on contact
HALF_LANE = 0.5 * P.beam + T.clearance


def _kinetic_energy(u, v, r):
    M = np.array([[P.m11, 0, 0], [0, P.m22, P.m23], [0, P.m32, P.m33]])
    nu = np.array([u, v, r])
    return 0.5 * nu @ (0.5 * (M + M.T)) @ nu


def test_hull_in_a_rail_is_pushed_back_to_its_face_with_restitution():
    # Port bow corner 3 cm into the port rail, the boat sliding to port at 0.2 m/s, no friction.
    t = TrailerParams(guide_on_friction=0.0)
    y0 = HALF_LANE - 0.5 * P.beam + 0.03
    x, y, u, v, r, impact = guide_on_contact(-3.0 - P.bow_offset, y0, 0.0, 1.0, 0.2, 0.0, P, t)
    assert y == pytest.approx(y0 - 0.03, abs=1e-6)          # back at the face
    assert status(x, y, 0.0) == RUNNING                      # and no longer in the rail
    assert impact == pytest.approx(0.2)                      # the corner's normal speed into the rail
    # Newton's restitution on the corner's speed to port: +0.2 (into the rail) -> -e * 0.2 (away from it).
    assert v + r * P.bow_offset == pytest.approx(-t.guide_on_restitution * 0.2, rel=1e-9)
    assert u == 1.0                                          # a normal across the trailer: no surge impulse


def test_contact_never_adds_energy_and_friction_slows_the_slide():
    rng = np.random.default_rng(3)
    for _ in range(200):
        y0 = HALF_LANE - 0.5 * P.beam + rng.uniform(0, 0.08)
        u0, v0, r0 = rng.uniform(0.3, 2.0), rng.uniform(-0.1, 0.4), rng.uniform(-0.1, 0.1)
        psi = rng.uniform(-0.05, 0.05)
        _, _, u, v, r, _ = guide_on_contact(-3.0 - P.bow_offset, y0, psi, u0, v0, r0, P, T)
        assert _kinetic_energy(u, v, r) <= _kinetic_energy(u0, v0, r0) + 1e-9
    y0 = HALF_LANE - 0.5 * P.beam + 0.03
    slow = guide_on_contact(-3.0 - P.bow_offset, y0, 0.0, 1.0, 0.2, 0.0, P, T)[2]
    free = guide_on_contact(-3.0 - P.bow_offset, y0, 0.0, 1.0, 0.2, 0.0, P, TrailerParams(guide_on_friction=0.0))[2]
    assert slow < free == 1.0


def test_bow_into_a_rail_end_post_is_an_impact_at_the_approach_speed():
    # Bow face 2 cm past the port rail's rear end post, lined up on it, at 1.2 m/s.
    x0 = -T.length - P.bow_offset + 0.02
    x, y, u, v, r, impact = guide_on_contact(x0, HALF_LANE + 0.5 * T.rail_width, 0.0, 1.2, 0.0, 0.0, P, T)
    assert impact == pytest.approx(1.2) and impact > T.guide_on_max_impact   # a collision in the env
    assert x == pytest.approx(x0 - 0.02, abs=1e-6) and u == pytest.approx(-T.guide_on_restitution * 1.2)
    assert status(x, y, 0.0) != COLLISION


def test_no_contact_changes_nothing_and_batches_work():
    xs = np.array([-30.0, -3.0 - P.bow_offset])
    ys = np.array([0.0, HALF_LANE - 0.5 * P.beam + 0.03])
    out = guide_on_contact(xs, ys, np.zeros(2), np.ones(2), np.full(2, 0.2), np.zeros(2), P, T)
    assert out[1][0] == 0.0 and out[3][0] == 0.2 and out[5][0] == 0.0
    assert out[1][1] < ys[1] and out[5][1] == pytest.approx(0.2)


def test_guide_on_params_validation():
    assert TrailerParams(guide_on_max_impact=0.0).guide_on_max_impact == 0.0   # rigid guide-ons
    with pytest.raises(ValueError, match="guide_on_restitution"):
        TrailerParams(guide_on_restitution=1.5)
    with pytest.raises(ValueError, match="guide_on_friction"):
        TrailerParams(guide_on_friction=-0.1)
    with pytest.raises(ValueError, match="length"):
        TrailerParams(length=0.0)


def _straight_into_the_trailer(trailer, pose):
    """Drive at 650 RPM with the azimuth straight from ``pose`` at 1.2 m/s, calm, until the episode ends;
    returns (terminated, last info, guide-on impacts per step)."""
    import gymnasium as gym

    import atls_gym  # noqa: F401

    env = gym.make("TrailerLoading-v0", scenario="calm", localization="truth", trailer=trailer)
    env.reset(seed=0, options={"initial_pose": pose, "initial_speed": 1.2, "wind_speed": 0.0})
    impacts = []
    for _ in range(200):
        obs, r, term, trunc, info = env.step(np.array([0.33, 0.0], np.float32))  # 650 RPM, straight
        impacts.append(info["guide_on_impact"])
        if term:
            break
    return term, info, impacts


@pytest.mark.parametrize("degrees", [3.0, 6.0])
def test_guide_ons_straighten_a_crabbing_entry_and_rigid_ones_do_not(degrees):
    """A boat entering the trailer on the axis but 3 or 6 deg off its heading leans on the port guide-on,
    slides along it and loads aligned; with rigid guide-ons the same run is a collision."""
    psi = math.radians(degrees)
    pose = (-9.0 - P.bow_offset * math.cos(psi), -P.bow_offset * math.sin(psi), psi)
    for trailer, loads in ((TrailerParams(), True), (TrailerParams(guide_on_max_impact=0.0), False)):
        term, info, impacts = _straight_into_the_trailer(trailer, pose)
        assert term
        if loads:
            assert info["is_success"], info.get("failure_reason")
            assert 0.0 < max(impacts) < trailer.guide_on_max_impact             # it did lean on a guide-on
            assert abs(info["heading_error"]) < psi and abs(info["lateral_error"]) <= T.clearance + 0.01
        else:
            assert info["failure_reason"] == "collision" and max(impacts) == 0.0


def test_flared_guide_on_face_pushes_back_and_in_at_a_glancing_angle():
    # Port bow corner 2 cm into the flared part of the port guide-on (half way along the flare), boat
    # lined up and moving straight ahead at 1.2 m/s: the face's normal is tilted back by atan(w / l).
    t = TrailerParams(flare_width=0.3, flare_length=1.5, guide_on_friction=0.0)
    slope = t.flare_width / t.flare_length
    bow_x = -t.length + 0.5 * t.flare_length
    face = HALF_LANE + 0.5 * t.flare_width
    y0 = face - 0.5 * P.beam + 0.02
    x, y, u, v, r, impact = guide_on_contact(bow_x - P.bow_offset, y0, 0.0, 1.2, 0.0, 0.0, P, t)
    assert y == pytest.approx(y0 - 0.02, abs=1e-6)                         # back on the slanted face
    assert impact == pytest.approx(1.2 * slope / math.hypot(1.0, slope))    # glancing: 0.24 m/s, not 1.2
    assert impact < t.guide_on_max_impact
    assert u < 1.2 and v + r * P.bow_offset < 0.0                           # slowed and pushed to the axis
    # the same corner in a straight rail's end post would be head-on (see the test above)
    assert int(trailer_status(x, y, 0.0, u, P, t)) == RUNNING


def test_guide_on_outlines_follow_the_faces():
    t = TrailerParams(flare_width=0.3)
    port, starboard = guide_on_outlines(P.beam, t)
    assert np.allclose(starboard, port * [1.0, -1.0])
    inner = port[:3]                               # the inner face, rear end first
    assert np.allclose(inner[:, 0], [-t.length, -t.length + t.flare_length, 0.0])
    assert np.allclose(inner[:, 1], [HALF_LANE + 0.3, HALF_LANE, HALF_LANE])
    assert np.allclose(port[3:, 1] - port[:3][::-1, 1], t.rail_width)


def test_flare_validation_and_post_position():
    with pytest.raises(ValueError, match="flare_length"):
        TrailerParams(flare_length=7.0)
    with pytest.raises(ValueError, match="flare_width"):
        TrailerParams(flare_width=-0.1)
    # Straight (default) rails: a bow 0.45 m off the axis is in the port rail's end post; flared by 0.3 m
    # it is inside the mouth.
    x = -T.length - P.bow_offset + 0.05
    assert int(trailer_status(x, 0.45, 0.0, 1.0, P, T)) == COLLISION
    assert int(trailer_status(x, 0.45, 0.0, 1.0, P, TrailerParams(flare_width=0.3))) == RUNNING


@pytest.mark.parametrize("flare,loads", [(0.0, False), (0.3, True)])
def test_a_flared_mouth_takes_a_bow_beyond_the_clearance(flare, loads):
    """A lined-up boat 0.45 m off the axis (0.15 m beyond the 30 cm clearance) at 650 RPM: straight
    guide-ons stop it at a rail's end post (collision); flared ones steer it in and it loads."""
    trailer = TrailerParams(flare_width=flare)
    term, info, impacts = _straight_into_the_trailer(trailer, (-9.0 - P.bow_offset, 0.45, 0.0))
    assert term
    if loads:
        assert info["is_success"], info.get("failure_reason")
        assert 0.0 < max(impacts) < trailer.guide_on_max_impact
    else:
        assert info["failure_reason"] == "collision"
