"""The sensor models (atls_gym.sensors): survey, GNSS/INS, camera and anemometer, alone and in the env."""

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

import atls_gym  # noqa: F401  (registers the env)
from atls_gym.layout import OBS, REPORT
from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.sensors import (SENSOR_PRESETS, AnemometerParams, CameraParams, GnssInsParams, SensorParams, SurveyParams,
                              anemometer_measurement, camera_correlated_sigmas, camera_detects, camera_frame_due,
                              camera_frame_sigmas, camera_measurement, camera_sees_tag, camera_sigmas, focal_length_px,
                              gnss_ins_measurement, min_detection_range, miss_probability, normal_cdf, pose_in_frame,
                              resolve_sensors, tag_in_camera_frame, true_wind, velocity_in_frame, view_angle)
from atls_gym.wind import apparent_wind

_WIND = [OBS["wind_speed"], OBS["cos_wind"], OBS["sin_wind"]]

S = SensorParams().as_record().view(np.recarray)[0]   # attribute access, as the model functions read it
CAM = CameraParams()


def bow(state):
    x, y, psi = state[..., 0], state[..., 1], state[..., 2]
    return x + P.bow_offset * np.cos(psi), y + P.bow_offset * np.sin(psi)


def run_env(steps, seed=0, scenario="calm", action=(0.3, 0.0), **options):
    """True states and report rows of one env episode under a constant action."""
    env = gym.make("TrailerLoading-v0", scenario=scenario)
    env.reset(seed=seed, options=options or None)
    sim = env.unwrapped._sim
    rows = [sim.report[0].copy()]
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(np.array(action, np.float32))
        rows.append(sim.report[0].copy())
        if term or trunc:
            break
    return np.array(rows)


# ------------------------------------------------------------------------------------------ parameters
@pytest.mark.parametrize("cls,field,value,match", [
    (CameraParams, "fps", 0.0, "fps must be positive"),
    (CameraParams, "range", -1.0, "range"),
    (CameraParams, "miss_at_tag", 1.5, "probability"),
    (GnssInsParams, "position_noise_sigma", math.nan, "position_noise_sigma"),
    (SurveyParams, "heading_sigma", "big", "heading_sigma"),
    (AnemometerParams, "speed_sigma", True, "speed_sigma"),
])
def test_bad_parameters_name_the_field(cls, field, value, match):
    with pytest.raises(ValueError, match=match):
        cls(**{field: value})


def test_sensor_params_flatten_with_prefixes_and_check_their_blocks():
    rec = SensorParams(camera=CameraParams(fps=5.0)).as_record().view(np.recarray)[0]
    assert rec["camera_fps"] == 5.0 and rec["survey_heading_sigma"] == SurveyParams().heading_sigma
    assert rec["gnss_velocity_sigma"] == GnssInsParams().velocity_sigma
    with pytest.raises(ValueError, match="camera"):
        SensorParams(camera=GnssInsParams())


def test_paper_camera_specification():
    assert CAM.fps == 6.9 and math.isclose(math.degrees(CAM.fov), 58.4) and CAM.range == 60.0


# ------------------------------------------------------------------------------------------ survey
def test_pose_in_frame_inverts_a_rigid_motion(rng):
    x, y, psi, ox, oy, opsi = rng.uniform(-50, 50, (6, 1000))
    fx, fy, fpsi = pose_in_frame(x, y, psi, ox, oy, opsi)
    c, s = np.cos(opsi), np.sin(opsi)
    assert np.allclose(ox + c * fx - s * fy, x) and np.allclose(oy + s * fx + c * fy, y)
    assert np.allclose(np.cos(fpsi + opsi), np.cos(psi)) and np.allclose(np.sin(fpsi + opsi), np.sin(psi))
    vx, vy = velocity_in_frame(x, y, opsi)
    assert np.allclose(np.hypot(vx, vy), np.hypot(x, y))


def test_survey_heading_error_turns_gnss_fixes_about_the_docking_point():
    # Noise-free GNSS/INS on a boat 100 m out: a 2 deg survey error shifts the fix 3.5 m sideways.
    z = np.zeros(6)
    m = gnss_ins_measurement(-100.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, math.radians(2.0), 0.0, 0.0, 0.0, *z, S)
    assert m[1] == pytest.approx(100.0 * math.sin(math.radians(2.0)), rel=1e-9)
    assert m[2] == pytest.approx(-math.radians(2.0)) and m[4] == pytest.approx(-math.sin(math.radians(2.0)))


# ------------------------------------------------------------------------------------------ GNSS/INS
def test_gnss_ins_noise_levels(rng):
    n = 200_000
    noise = rng.standard_normal((6, n))
    m = np.array(gnss_ins_measurement(10.0, -5.0, 0.3, 1.0, 0.2, 0.05, 0.0, 0.0, 0.0, 0.5, -0.2, 0.01, *noise, S))
    g = GnssInsParams()
    assert m[0].mean() == pytest.approx(10.5, abs=0.01) and m[1].mean() == pytest.approx(-5.2, abs=0.01)
    assert m[0].std() == pytest.approx(g.position_noise_sigma, rel=0.02)
    assert m[2].mean() == pytest.approx(0.31, abs=1e-4) and m[2].std() == pytest.approx(g.heading_noise_sigma, rel=0.02)
    assert m[3].std() == pytest.approx(g.velocity_sigma, rel=0.02)
    assert m[5].std() == pytest.approx(g.yaw_rate_sigma, rel=0.02)


def test_env_gnss_error_is_a_slow_bias_plus_white_noise():
    rows = run_env(600, seed=3, action=(0.0, 0.0), wind_speed=0.0, initial_speed=0.0)
    ex = rows[:, REPORT["gnss_ins"]][:, 0] - rows[:, 0]   # the survey's part is tiny near the trailer
    steps = np.diff(ex)
    g = GnssInsParams()
    # step-to-step changes are the white noise (sqrt 2 times), the level wanders far less per step
    assert np.std(steps) == pytest.approx(math.sqrt(2) * g.position_noise_sigma, rel=0.15)
    assert abs(np.mean(ex)) < 4 * g.position_bias_sigma


# ------------------------------------------------------------------------------------------ camera
def test_camera_sees_only_inside_fov_and_range():
    half = 0.5 * CAM.fov
    for ang, dist, seen in [(0.0, 30.0, True), (half - 0.01, 59.0, True), (half + 0.01, 20.0, False),
                            (0.0, 60.5, False), (math.pi, 5.0, False), (-(half - 0.01), 10.0, True)]:
        # bow at the given range and bearing from the tag's line of sight, heading 0
        bx, by = -dist * math.cos(ang), dist * math.sin(ang)
        assert bool(camera_sees_tag(bx, by, 0.0, S)) == seen, (ang, dist)


def _pnp_errors(d: float, view: float, cam: CameraParams, n: int, rng) -> tuple[float, float, float]:
    """Std of the range [m], cross-range [m] and yaw [rad] of the maximum-likelihood planar pose (OpenCV's
    IPPE, refined by Levenberg-Marquardt, the mirror solution nearer the truth kept as a filter's prior
    would keep it) of the tag seen by the paper's camera at range ``d``, ``view`` off its normal, from
    corners with ``cam.pixel_sigma`` of noise."""
    cv2 = pytest.importorskip("cv2", reason="opencv-python-headless is a core dependency; the check needs it")
    f = float(focal_length_px(SensorParams(camera=cam).as_record().view(np.recarray)[0]))
    K = np.array([[f, 0.0, cam.image_width / 2], [0.0, f, cam.image_height / 2], [0.0, 0.0, 1.0]])
    h = cam.tag_size / 2
    corners = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])   # IPPE_SQUARE's order
    rvec, tvec = np.array([0.0, view, 0.0]), np.array([0.0, 0.0, d])
    image = cv2.projectPoints(corners, rvec, tvec, K, None)[0].reshape(4, 2)
    out = []
    for _ in range(n):
        noisy = image + rng.normal(0.0, cam.pixel_sigma, image.shape)
        _, rvecs, tvecs, _ = cv2.solvePnPGeneric(corners, noisy, K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        best = None
        for rv, tv in zip(rvecs, tvecs):
            rv, tv = cv2.solvePnPRefineLM(corners, noisy, K, None, rv.copy(), tv.copy())
            rot = cv2.Rodrigues(rv)[0]
            yaw = math.atan2(rot[0, 2], rot[2, 2])
            if best is None or abs(yaw - view) < abs(best[0] - view):
                best = (yaw, tv.ravel())
        yaw, tv = best
        out.append((np.linalg.norm(tv), d * math.atan2(tv[0], tv[2]), yaw))
    return tuple(np.array(out).std(axis=0))


@pytest.mark.parametrize("d,view_deg", [(1.5, 0), (3, 0), (5, 0), (8, 0), (15, 0), (15, 20), (30, 25), (45, 30)])
def test_camera_frame_errors_are_a_planar_tags(rng, d, view_deg):
    """camera_frame_sigmas against the real pose solver on projected corners (the tag's geometry, 2576 px
    focal length, 0.5 px of corner noise): within 20 % where it is a first-order formula, and no smaller
    than the solver's error head-on beyond a few metres, where the solver folds between its two mirror
    solutions."""
    cam = CameraParams(bearing_sigma=0.0)
    view = math.radians(view_deg)
    s_rng, s_lat, s_yaw = camera_frame_sigmas(d, view, SensorParams(camera=cam).as_record().view(np.recarray)[0])
    m_rng, m_lat, m_yaw = _pnp_errors(d, view, cam, 1500, rng)
    assert s_rng == pytest.approx(m_rng, rel=0.2)
    if d >= 8:   # (close in, the cross-range error is the yaw's, a few tenths of a millimetre)
        assert s_lat == pytest.approx(m_lat, rel=0.2)
    if d <= 5 or view_deg:
        assert s_yaw == pytest.approx(m_yaw, rel=0.2)
    else:
        assert s_yaw >= m_yaw


def test_camera_errors_vanish_toward_the_tag_and_grow_with_range():
    d = np.array([CAM.range, 36.0, 23.0, 10.0, 5.0, 2.0, 1.0])
    for view in (0.0, 0.4):
        for sig in camera_sigmas(d, view, S):
            assert np.all(np.diff(sig) < 0) and sig[-1] < 0.02 * sig[0]
    # the tag's geometry gives the relative heading a few metres out, head-on, to under a degree, and
    # nothing useful from 20 m head-on
    assert math.degrees(camera_frame_sigmas(3.0, 0.0, S)[2]) < 1.0 < math.degrees(camera_frame_sigmas(20.0, 0.0, S)[2]) / 20
    # the geometry: 2576 px focal length, a 0.5 m tag fits in the image from 0.69 m, 21 px across at 60 m
    assert float(focal_length_px(S)) == pytest.approx(2576, abs=1)
    assert float(min_detection_range(S)) == pytest.approx(0.69, abs=0.01)
    assert CAM.tag_size * float(focal_length_px(S)) / CAM.range == pytest.approx(21.5, abs=0.1)
    assert not camera_sees_tag(-0.6, 0.0, 0.0, S) and camera_sees_tag(-0.8, 0.0, 0.0, S)


def test_camera_measurement_adds_the_frame_and_the_correlated_errors_along_range_and_bearing():
    bx, by, psi = -20.0, 3.0, 0.1
    lon, lat, rel = tag_in_camera_frame(bx, by, psi)
    rng_, bearing = math.hypot(lon, lat), math.atan2(lat, lon)
    view = view_angle(lon, lat, rel)
    f_lon, f_lat, f_head = camera_frame_sigmas(rng_, view, S)
    o_lon, o_lat, o_head = camera_correlated_sigmas(rng_, S)
    w, e, tag = (0.5, -1.0, 2.0), (1.0, 0.3, -0.7), 0.01
    m_lon, m_lat, m_head = camera_measurement(bx, by, psi, *w, *e, tag, S)
    assert math.hypot(m_lon, m_lat) == pytest.approx(rng_ + f_lon * w[0] + o_lon * e[0])
    assert math.atan2(m_lat, m_lon) == pytest.approx(bearing + (f_lat * w[1] + o_lat * e[1]) / rng_)
    assert m_head == pytest.approx(rel + tag + f_head * w[2] + o_head * e[2])
    assert np.allclose(camera_measurement(bx, by, psi, 0, 0, 0, 0, 0, 0, 0.0, S), (lon, lat, rel))


# ------------------------------------------------------------------------------------------ presets
def test_sensor_presets():
    import dataclasses

    assert SENSOR_PRESETS["paper"] == SensorParams() and resolve_sensors(None) == SensorParams()
    d = SENSOR_PRESETS["degraded"]
    # the previous default: 3 deg survey, a tag 3 deg askew, 4 deg at the tag growing 0.3 deg/m, over 1.5 s
    assert d.survey.heading_sigma == pytest.approx(math.radians(3.0))
    assert d.camera.tag_yaw_sigma == pytest.approx(math.radians(3.0)) and d.camera.pixel_sigma == 0.0
    assert d.camera.heading_sigma_at_tag == pytest.approx(math.radians(4.0))
    assert (d.camera.long_sigma_at_tag, d.camera.long_sigma_per_m, d.camera.lat_sigma_at_tag,
            d.camera.lat_sigma_per_m, d.camera.error_time_constant) == (0.35, 0.07, 0.19, 0.023, 1.5)
    assert d.gnss_ins == dataclasses.replace(GnssInsParams(), position_bias_sigma=0.8)
    # the paper preset's tag is squared to the winch stand: well under a degree
    assert SensorParams().camera.tag_yaw_sigma < math.radians(0.5)
    for bad, match in (("best", "unknown sensors preset 'best'"), (3, "sensors must be a preset name")):
        with pytest.raises(ValueError, match=match):
            resolve_sensors(bad)
    for make in (lambda **k: gym.make("TrailerLoading-v0", **k),
                 lambda **k: gym.make_vec("TrailerLoading-v0", num_envs=2, vectorization_mode="vector_entry_point",
                                          **k)):
        assert make(sensors="degraded").unwrapped.sensors == d
        assert make().unwrapped.sensors == SENSOR_PRESETS["paper"]
        with pytest.raises(ValueError, match="'worst'"):
            make(sensors="worst")


def test_camera_frame_rate_is_6_9_fps_from_a_phase():
    phase, frames = 0.37, 0
    for _ in range(1000):
        due, phase = camera_frame_due(phase, 0.1, S)
        frames += bool(due)
        assert 0.0 <= phase < 1.0
    assert frames in (689, 690)


def test_normal_cdf_and_missed_detections(rng):
    z = np.linspace(-6, 6, 10001)
    assert np.max(np.abs(normal_cdf(z) - stats.norm.cdf(z))) < 3e-4
    draws = rng.standard_normal(200_000)
    for dist in (5.0, 40.0):
        detected = camera_detects(True, True, draws, dist, S)
        assert 1 - detected.mean() == pytest.approx(miss_probability(dist, S), abs=0.005)
    assert not camera_detects(False, True, draws, 5.0, S).any()
    assert not camera_detects(True, False, draws, 5.0, S).any()


def test_env_camera_rate_fov_range_and_errors():
    rows = run_env(800, seed=1, action=(0.33, 0.0), initial_pose=(-70.0, 0.5, 0.0), initial_speed=1.0,
                   wind_speed=0.0)
    frames = rows[1:, REPORT["camera_frame"]] > 0.5
    assert abs(frames.sum() - 6.9 * 0.1 * frames.size) <= 1.0
    detected = rows[:, REPORT["camera_detected"]] > 0.5
    assert np.all(rows[detected, REPORT["camera_frame"]] > 0.5)
    bx, by = bow(rows[:, :3])
    dist = np.hypot(bx, by)
    assert detected.any() and np.all(dist[detected] <= CAM.range)
    assert not detected[dist > CAM.range].any()
    assert np.all(camera_sees_tag(bx[detected], by[detected], rows[detected, 2], S))
    in_view = frames & (dist[1:] < 30) & camera_sees_tag(bx[1:], by[1:], rows[1:, 2], S)
    assert 0 < (in_view & ~detected[1:]).sum() < 0.3 * in_view.sum()   # occasional misses
    # the detections' lateral error is smaller near the tag than far from it, as the paper observed
    lon, lat, _ = tag_in_camera_frame(bx, by, rows[:, 2])
    err = np.abs(rows[:, REPORT["camera"]][:, 1] - lat)
    near, far = detected & (dist < 15), detected & (dist > 35)
    assert err[near].mean() < err[far].mean()


def test_no_camera_detection_when_pointing_away():
    rows = run_env(200, seed=2, action=(0.3, 0.0), initial_pose=(-30.0, 0.0, math.pi), wind_speed=0.0)
    assert not (rows[:, REPORT["camera_detected"]] > 0.5).any()
    assert (rows[1:, REPORT["camera_frame"]] > 0.5).sum() >= 130   # frames are taken, the tag is not in them


# ------------------------------------------------------------------------------------------ anemometer
def test_true_wind_inverts_apparent_wind(rng):
    u, v, psi = rng.uniform(-3, 3, 500), rng.uniform(-1, 1, 500), rng.uniform(-4, 4, 500)
    speed, frm = rng.uniform(0.5, 15, 500), rng.uniform(-math.pi, math.pi, 500)
    a_speed, a_angle = apparent_wind(u, v, psi, speed, frm)
    t_speed, t_from = true_wind(a_speed, a_angle, u, v, psi)
    assert np.allclose(t_speed, speed) and np.allclose(np.cos(t_from - frm), 1.0)
    assert true_wind(0.0, 0.3, 0.0, 0.0, 1.0) == (0.0, 0.0)


def test_anemometer_noise_and_non_negative_speed(rng):
    n = rng.standard_normal((2, 100_000))
    speed, angle = anemometer_measurement(5.0, 3.1, n[0], n[1], S)
    a = AnemometerParams()
    assert speed.std() == pytest.approx(a.speed_sigma, rel=0.02)
    assert np.angle(np.exp(1j * (angle - 3.1))).std() == pytest.approx(a.angle_sigma, rel=0.02)
    assert np.all(anemometer_measurement(0.1, 0.0, n[0], n[1], S)[0] >= 0.0)


def test_env_measured_wind_is_the_true_wind_or_zero_without_anemometer():
    env = gym.make("TrailerLoading-v0", scenario="calm")
    env.reset(seed=4, options={"wind_speed": 7.0, "wind_from": 0.8, "gusts": False, "initial_speed": 1.0})
    got = []
    for _ in range(100):
        *_, info = env.step(np.array([0.5, 0.1], np.float32))
        got.append(info["measured_wind"])
    got = np.array(got)
    assert np.median(np.abs(got[:, 0] - 7.0)) < 0.5
    assert np.median(np.abs(np.angle(np.exp(1j * (got[:, 1] - 0.8))))) < math.radians(6.0)
    obs, info = env.reset(seed=4, options={"anemometer": False, "wind_speed": 7.0})
    assert info["measured_wind"] == (0.0, 0.0) and np.all(obs[_WIND] == 0)
    obs, *_, info = env.step(np.zeros(2, np.float32))
    assert info["measured_wind"] == (0.0, 0.0) and np.all(obs[_WIND] == 0)
