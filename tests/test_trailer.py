"""Trailer checks: loaded, misaligned, too fast, collision, grounding, out of bounds, diverged, loading zone."""

import math

import numpy as np
import pytest

from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.trailer import (COLLISION, DIVERGED, FAILURE_REASONS, GROUNDED, LOADED, MISALIGNED, OUT_OF_BOUNDS,
                              RUNNING, TOO_FAST, Status, TrailerParams, docking_errors, guide_on_contact,
                              guide_on_outlines, in_loading_zone, trailer_status)

T = TrailerParams()
DOCKED_X = -P.bow_offset


def status(x, y, psi, u=1.0):
    return int(trailer_status(x, y, psi, u, P, T))


def test_lined_up_at_the_winch_at_loading_speed_loads():
    assert status(DOCKED_X, 0.0, 0.0, 1.0) == LOADED
    assert status(DOCKED_X - 0.4, 0.0, math.radians(3), 0.5) == LOADED


def test_default_thresholds_are_the_documented_ones():
    """Every success rate in the README is measured with these: the paper's 30 cm clearance (III-A) and
    650 RPM site rule (V-C), and the README's *Loaded* rule (bow within 0.5 m of the winch stop, heading
    within 5 deg, surge 0.3-2.0 m/s), its 0.5 m/s guide-on impact and its 20 m x 8 m loading zone."""
    t = TrailerParams()
    assert t.clearance == 0.30 and t.zone_rpm_limit == 650.0
    assert t.longitudinal_tolerance == 0.5 and t.heading_tolerance == pytest.approx(math.radians(5.0), rel=1e-12)
    assert (t.min_loading_speed, t.max_loading_speed) == (0.3, 2.0)
    assert t.guide_on_max_impact == 0.5 and t.flare_width == 0.0
    assert (t.zone_length, t.zone_half_width) == (20.0, 8.0)


# ------------------------------------------------------------------ every threshold, just inside and outside
# The edges below are computed from the TrailerParams / BoatParams fields, for the default trailer and for
# one with every threshold moved (so a check that ignores a field, or reads the wrong one, fails).
EPS = 1e-4   # [m], [m/s], [rad]: well above round-off (and the status check's 1e-6 m), well below a tolerance
TRAILERS = [T, TrailerParams(clearance=0.2, length=6.0, rail_width=0.15, shore_x=1.5, longitudinal_tolerance=0.8,
                             heading_tolerance=math.radians(3.0), min_loading_speed=0.5, max_loading_speed=1.5,
                             arena_radius=150.0, zone_length=15.0, zone_half_width=5.0, flare_width=0.2,
                             flare_length=1.0)]
boundary = pytest.mark.parametrize("t", TRAILERS, ids=["default", "moved"])
HB = 0.5 * P.beam


def at_bow(bx, by, psi, u, t):
    """Status of a boat whose bow is at (bx, by) [m] with heading psi [rad] and surge u [m/s]."""
    x, y = bx - P.bow_offset * math.cos(psi), by - P.bow_offset * math.sin(psi)
    return int(trailer_status(x, y, psi, u, P, t))


def loading(t):
    """A surge speed [m/s] well inside the loading range."""
    return 0.5 * (t.min_loading_speed + t.max_loading_speed)


def face(px, t):
    """|y| [m] of a guide-on's inner face at x = px: the clearance outside the beam, flared out linearly by
    flare_width over the rails' last flare_length."""
    into_flare = (-t.length + t.flare_length - px) / t.flare_length
    return HB + t.clearance + t.flare_width * min(max(into_flare, 0.0), 1.0)


@boundary
def test_longitudinal_tolerance_edge(t):
    assert at_bow(-t.longitudinal_tolerance + EPS, 0.0, 0.0, loading(t), t) == LOADED
    assert at_bow(-t.longitudinal_tolerance - EPS, 0.0, 0.0, loading(t), t) == RUNNING   # short of the stop


@boundary
def test_the_stop_ends_at_the_shore(t):
    assert at_bow(t.shore_x - EPS, 0.0, 0.0, loading(t), t) == LOADED
    assert at_bow(t.shore_x + EPS, 0.0, 0.0, loading(t), t) == GROUNDED


@boundary
@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("psi_fraction", [0.0, 0.6])
def test_lateral_clearance_edge(t, sign, psi_fraction):
    """Both bow corners between the guide-on faces: |y_bow| + beam/2 |cos psi| <= beam/2 + clearance."""
    psi = sign * psi_fraction * t.heading_tolerance
    limit = t.clearance + HB * (1.0 - math.cos(psi))
    for side in (1.0, -1.0):
        assert at_bow(0.0, side * (limit - EPS), psi, loading(t), t) == LOADED
        assert at_bow(0.0, side * (limit + EPS), psi, loading(t), t) == MISALIGNED


@boundary
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_heading_tolerance_edge(t, sign):
    for bx in (0.0, -t.longitudinal_tolerance + EPS):
        assert at_bow(bx, 0.0, sign * (t.heading_tolerance - EPS), loading(t), t) == LOADED
        assert at_bow(bx, 0.0, sign * (t.heading_tolerance + EPS), loading(t), t) == MISALIGNED
        # the heading is judged wrapped: a full turn more changes nothing
        assert at_bow(bx, 0.0, sign * (t.heading_tolerance - EPS) + 2 * math.pi, loading(t), t) == LOADED
        assert at_bow(bx, 0.0, sign * (t.heading_tolerance + EPS) - 2 * math.pi, loading(t), t) == MISALIGNED


@boundary
def test_loading_speed_edges(t):
    lo, hi = t.min_loading_speed, t.max_loading_speed
    assert at_bow(0.0, 0.0, 0.0, lo - EPS, t) == RUNNING       # creeping: not yet up on the bunks
    assert at_bow(0.0, 0.0, 0.0, lo, t) == LOADED
    assert at_bow(0.0, 0.0, 0.0, lo + EPS, t) == LOADED
    assert at_bow(0.0, 0.0, 0.0, hi - EPS, t) == LOADED
    assert at_bow(0.0, 0.0, 0.0, hi, t) == LOADED
    assert at_bow(0.0, 0.0, 0.0, hi + EPS, t) == TOO_FAST
    # misaligned wins over too fast: the hull hits the winch stand off the axis either way
    assert at_bow(0.0, 0.0, t.heading_tolerance + EPS, hi + EPS, t) == MISALIGNED
    assert at_bow(0.0, t.clearance + EPS, 0.0, hi + EPS, t) == MISALIGNED


@boundary
@pytest.mark.parametrize("side", [1.0, -1.0])
@pytest.mark.parametrize("where", ["straight", "flare"])
def test_guide_on_face_edge_rigid(t, side, where):
    """A bow corner at a guide-on's inner face (rigid check): clear just inside it, a collision just in it."""
    bx = -0.5 * t.length if where == "straight" else -t.length + 0.5 * t.flare_length
    edge = face(bx, t) - HB
    assert at_bow(bx, side * (edge - EPS), 0.0, loading(t), t) == RUNNING
    assert at_bow(bx, side * (edge + EPS), 0.0, loading(t), t) == COLLISION


@boundary
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_rail_outer_edge_between_collision_and_ramp(t, side):
    """A hull beside the trailer: its inner corners in the rail are a collision; clear of the rail's outer
    edge (rail_width beyond the face), on the ramp, it is aground. The hull (longer than the rails) also
    spans the rails' rear end posts, which a flare sets flare_width farther out: the nearer of the two
    decides."""
    bx = -0.5 * t.length
    edge = max(face(bx, t) + t.rail_width, face(-t.length, t) + 0.5 * t.rail_width) + HB
    assert at_bow(bx, side * (edge - EPS), 0.0, loading(t), t) == COLLISION
    assert at_bow(bx, side * (edge + EPS), 0.0, loading(t), t) == GROUNDED


@boundary
def test_ramp_begins_at_the_rails_rear_end(t):
    by = face(-t.length, t) + t.rail_width + HB + 1.0      # beside the trailer, clear of the rails
    assert at_bow(-t.length - EPS, by, 0.0, loading(t), t) == RUNNING
    assert at_bow(-t.length + EPS, by, 0.0, loading(t), t) == GROUNDED


@boundary
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_rail_rear_end_is_a_collision_from_its_first_centimetre(t, side):
    by = side * (face(-t.length, t) + 0.5 * t.rail_width - HB)   # a bow corner lined up on the rail's middle
    assert at_bow(-t.length - EPS, by, 0.0, loading(t), t) == RUNNING
    assert at_bow(-t.length + EPS, by, 0.0, loading(t), t) == COLLISION


@boundary
def test_arena_radius_edge(t):
    assert at_bow(-(t.arena_radius - EPS), 0.0, 0.0, 1.0, t) == RUNNING
    assert at_bow(-(t.arena_radius + EPS), 0.0, 0.0, 1.0, t) == OUT_OF_BOUNDS


@boundary
def test_loading_zone_edges(t):
    def zone(bx, by):
        return bool(in_loading_zone(bx - P.bow_offset, by, 0.0, P, t))
    assert zone(-t.zone_length + EPS, 0.0) and not zone(-t.zone_length - EPS, 0.0)
    for side in (1.0, -1.0):
        assert zone(-0.5 * t.zone_length, side * (t.zone_half_width - EPS))
        assert not zone(-0.5 * t.zone_length, side * (t.zone_half_width + EPS))


@boundary
@pytest.mark.parametrize("excess", [-EPS, EPS])
def test_guide_on_impact_is_the_normal_speed_around_the_limit(t, excess):
    """The contact reports the corner's normal speed into the rail, which the env compares with
    guide_on_max_impact (see test_env_collision_decision_at_the_impact_limit)."""
    speed = t.guide_on_max_impact + excess
    bx = -0.5 * t.length
    y = face(bx, t) - HB + 0.01      # CG y of a boat whose port bow corner is 1 cm into the port rail
    impact = guide_on_contact(bx - P.bow_offset, y, 0.0, 1.0, speed, 0.0, P, t)[5]
    assert impact == pytest.approx(speed, abs=1e-12)
    assert (impact > t.guide_on_max_impact) == (excess > 0)


@pytest.mark.parametrize("factor", [0.97, 1.03])
def test_env_collision_decision_at_the_impact_limit(factor):
    """The env's decision: a bow running into a straight rail's rear end post at 3 % under the padding's
    limit bounces off and keeps going; at 3 % over it, the episode ends in a collision."""
    import gymnasium as gym

    import atls_gym  # noqa: F401

    env = gym.make("TrailerLoading-v0", scenario="calm", localization="truth", trailer=T)
    speed = factor * T.guide_on_max_impact
    post_y = HALF_LANE + 0.5 * T.rail_width
    env.reset(seed=0, options={"initial_pose": (-T.length - 0.01 - P.bow_offset, post_y, 0.0),
                               "initial_speed": speed, "wind_speed": 0.0, "gusts": False, "current": None})
    for _ in range(10):   # engines in neutral: the boat coasts 1 cm into the post
        _, _, term, _, info = env.step(np.zeros(2, np.float32))
        if info["guide_on_impact"] > 0.0 or term:
            break
    env.close()
    assert info["guide_on_impact"] == pytest.approx(speed, rel=0.01)    # hit at the approach speed
    if factor > 1.0:
        assert term and info["failure_reason"] == "collision"
    else:
        assert not term and info.get("failure_reason") is None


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


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_state_is_diverged_before_anything_else(bad):
    with np.errstate(invalid="ignore"):   # (numpy's sin of inf; the kernel computes it silently)
        for state in ([bad, 0.0, 0.0, 1.0], [-300.0, bad, 0.0, 1.0], [DOCKED_X, 0.0, bad, 1.0],
                      [DOCKED_X, 0.0, 0.0, bad]):
            assert int(trailer_status(*state, P, T)) == DIVERGED, state
        assert int(trailer_status(DOCKED_X, 0.0, 0.0, 1.0, P, T, v=bad)) == DIVERGED
        assert int(trailer_status(DOCKED_X, 0.0, 0.0, 1.0, P, T, r=bad)) == DIVERGED
    assert int(trailer_status(DOCKED_X, 0.0, 0.0, 1.0, P, T, v=1e300, r=-1e300)) == LOADED   # huge, but finite
    assert FAILURE_REASONS[DIVERGED] == "diverged" and Status.DIVERGED == DIVERGED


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
