"""The localization Kalman filter (atls_gym.localization): accuracy against the paper, the env modes, and
the time-stamped filter of the live mode."""

import math

import gymnasium as gym
import numpy as np
import pytest

import atls_gym  # noqa: F401  (registers the env)
from atls_gym.localization import (FILTER_DTYPE, LOCALIZATION_MODES, N_STATES, FilterParams, LocalizationFilter,
                                   ekf_update, filter_predict)
from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.sensors import SensorParams
from atls_gym.layout import OBS, REPORT
from conftest import load_benchmark


@pytest.fixture(scope="module")
def approaches():
    """1000 seeded approaches of the paper scenario (the benchmark's default count: the far bins differ by
    a tenth of a degree, which fewer approaches would not resolve), filter only."""
    bench = load_benchmark("localization")
    return bench, bench.run_approaches(1000, 0, "paper", modes=("kf",))


# ------------------------------------------------------------------------------------------ accuracy
def test_errors_fall_toward_the_trailer_and_match_the_paper_within_23_m(approaches):
    bench, run = approaches
    kf = bench.binned_mae(bench.ego_errors(run["kf"], run["true"], run["params"]), run["alive"])
    checks = bench.check_targets(kf)
    assert all(checks.values()), {name: kf for name, ok in checks.items() if not ok}
    # the checks themselves: the 0-23 m figure is the mean over its three bins' samples
    assert len(kf["heading_deg"]) == len(bench.BINS) + 1
    assert min(kf["heading_deg"][:3]) <= kf["heading_deg"][-1] <= max(kf["heading_deg"][:3])


def test_the_estimate_converges_to_the_camera_near_the_trailer(approaches):
    bench, run = approaches
    # in the trailer frame the planner steers in: the bow across the axis and the heading, 0-5 m against
    # 23-36 m, at least a factor 2.5 better
    tr = bench.binned_mae(bench.trailer_errors(run["kf"], run["true"], run["params"]), run["alive"])
    for key in ("lateral_m", "heading_deg"):
        assert tr[key][0] * 2.5 <= tr[key][3], (key, tr[key])


def test_filter_beats_the_raw_measurements():
    bench = load_benchmark("localization")
    run = bench.run_approaches(150, 0, "paper", modes=("kf", "raw"))
    for frame in (bench.ego_errors, bench.trailer_errors):
        kf = bench.binned_mae(frame(run["kf"], run["true"], run["params"]), run["alive"])
        raw = bench.binned_mae(frame(run["raw"], run["true"], run["params"]), run["alive"])
        for key in kf:
            for i, name in enumerate(bench.BIN_NAMES):
                assert kf[key][i] < raw[key][i], (frame.__name__, key, name, kf[key][i], raw[key][i])


def test_mouth_errors_are_the_heading_turning_the_estimate_about_the_tag():
    bench = load_benchmark("localization")
    run = bench.run_approaches(200, 0, "paper", modes=("kf",), options=bench.MOUTH_START, track_course=True)
    err = bench.mouth_errors(run)
    assert err["lateral_m"].size >= 60 and np.all(np.isfinite(err["lateral_m"]))
    # one approach by hand: the first step its true bow is at or past the mouth (x = -7 m)
    p = run["params"]
    bow_x = run["true"][..., 0] + p.bow_offset * np.cos(run["true"][..., 2])
    reached = (bow_x >= -7.0) & run["alive"]
    i = int(np.flatnonzero(reached.any(axis=0))[0])
    k = int(np.argmax(reached[:, i]))
    t, e = run["true"][k, i], run["kf"][k, i]
    assert err["lateral_m"][0] == pytest.approx((e[1] + p.bow_offset * math.sin(e[2]))
                                                - (t[1] + p.bow_offset * math.sin(t[2])))
    # The estimate turned by d about the docking point (where the tag is) puts a bow 7 m out -7 sin(d)
    # across the axis, on top of the camera's own lateral error: the lateral error falls with the heading
    # error at about that slope, and taking the turn out leaves less of it.
    heading = np.radians(err["heading_deg"])
    slope = np.polyfit(heading, err["lateral_m"], 1)[0]
    assert -9.0 < slope < -5.0, slope
    rms = np.sqrt(np.mean(err["lateral_m"] ** 2))
    assert np.sqrt(np.mean((err["lateral_m"] + 7.0 * np.sin(heading)) ** 2)) < 0.9 * rms


def test_a_stop_before_the_mouth_holds_the_boats_at_rest_and_sharpens_their_estimate_there():
    """The mouth table's hold-off rows: boats brake once their bow passes 20 m out, stay at rest for 20 s,
    then go on; the same boats' estimates at the mouth are within the clearance more often than without
    the stop (README: 79 % against 63 % of 1000 approaches)."""
    bench = load_benchmark("localization")
    kwargs = dict(modes=("kf",), options=bench.MOUTH_START, track_course=True)
    free = bench.mouth_errors(bench.run_approaches(200, 0, "paper", **kwargs))
    run = bench.run_approaches(200, 0, "paper", hold=(-20.0, 20.0), **kwargs)
    stopped = bench.mouth_errors(run)
    p, true, alive = run["params"], run["true"], run["alive"]
    bow_x = true[..., 0] + p.bow_offset * np.cos(true[..., 2])
    for b in stopped["boats"]:               # every boat that reached the mouth stood still 20 s first
        passed = np.flatnonzero((bow_x[:, b] >= -20.0) & alive[:, b])
        at_rest = (np.abs(true[passed, b, 3]) < 0.15).sum()
        assert at_rest >= 200, (b, at_rest)
    same = dict(zip(free["boats"].tolist(), free["lateral_m"].tolist()))
    common = [b for b in stopped["boats"].tolist() if b in same]
    assert len(common) >= 40
    with_stop = np.mean([abs(x) <= 0.30 for b, x in zip(stopped["boats"].tolist(), stopped["lateral_m"]) if b in same])
    without = np.mean([abs(same[b]) <= 0.30 for b in common])
    assert with_stop > without + 0.05, (with_stop, without)


# ------------------------------------------------------------------------------------------ consistency
def filter_truth(boats: np.ndarray) -> np.ndarray:
    """The true value of every filter state (STATE_NAMES, surveyed trailer frame) from the kernel's boat
    records, as the sensor models define them (atls_gym.sensors)."""
    d = boats["survey_psi"]
    c, s = np.cos(d), np.sin(d)
    x, y, psi = boats["x"], boats["y"], boats["psi"]
    cp, sp = np.cos(psi), np.sin(psi)
    vx, vy = cp * boats["u"] - sp * boats["v"], sp * boats["u"] + cp * boats["v"]   # over ground: no current
    # the docking point seen in the surveyed frame, which the GNSS bias absorbs (2 cm)
    tx = -(c * boats["survey_x"] + s * boats["survey_y"])
    ty = -(-s * boats["survey_x"] + c * boats["survey_y"])
    return np.stack([c * x + s * y, -s * x + c * y, psi - d, c * vx + s * vy, -s * vx + c * vy, boats["r"], -d,
                     boats["gnss_bx"] + tx, boats["gnss_by"] + ty, boats["gnss_bpsi"], boats["tag_yaw"],
                     boats["cam_e_lon"], boats["cam_e_lat"], boats["cam_e_head"]], axis=1)


def test_filter_is_consistent_nees_within_chi_square_bounds():
    """The normalised estimation error squared of all 14 states, averaged over 200 seeded approaches at
    every 10 s of their approach, lies within the two-sided 99 % chi-square bounds (Bar-Shalom, Li and
    Kirubarajan, "Estimation with Applications to Tracking and Navigation", 5.4.2), as long as 100
    boats are still on their way; and so does the average over all steps within camera range."""
    from gymnasium.utils import seeding
    from scipy.stats import chi2

    from atls_gym.scenarios import get_scenario, sample_start
    from atls_gym.simulator import BoatSimulator
    from atls_gym.trailer import RUNNING, TrailerParams

    bench = load_benchmark("localization")
    n = 200
    sim = BoatSimulator(n, P, TrailerParams(), SensorParams())
    rngs = [seeding.np_random(i)[0] for i in range(n)]
    for i, rng in enumerate(rngs):
        sim.reset_boat(i, rng, sample_start(rng, get_scenario("paper"), None))
    live = np.ones(n, dtype=bool)
    checked, near = 0, []
    for k in range(2000):
        e = sim.boats["kf_x"] - filter_truth(sim.boats)
        for j in (2, 6, 9, 10, 13):   # angles
            e[:, j] = np.arctan2(np.sin(e[:, j]), np.cos(e[:, j]))
        nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(sim.boats["kf_P"]), e)
        near.append(nees[live & (sim.report[:, REPORT["distance"]] < 60.0)])
        if k % 100 == 0 and live.sum() >= 100:
            m = int(live.sum())
            lo, hi = chi2.ppf([0.005, 0.995], N_STATES * m) / m
            assert lo <= nees[live].mean() <= hi, (k, nees[live].mean(), lo, hi)
            checked += 1
        live &= sim.report[:, REPORT["status"]] == RUNNING
        if not live.any():
            break
        sim.boats["active"] = live
        sim.actions[:] = bench.line_of_sight_action(sim.report[:, REPORT["true_state"]], P)
        sim.step(rngs)
    assert checked >= 5
    near = np.concatenate(near)
    assert near.size > 20_000 and 0.9 * N_STATES < near.mean() < 1.1 * N_STATES, near.mean()


# ------------------------------------------------------------------------------------------ env modes
def make(**kwargs):
    return gym.make("TrailerLoading-v0", **kwargs)


def test_localization_kwarg_is_validated_in_both_envs():
    with pytest.raises(ValueError, match="'ekf'"):
        make(localization="ekf")
    with pytest.raises(ValueError, match="'perfect'"):
        gym.make_vec("TrailerLoading-v0", num_envs=2, vectorization_mode="vector_entry_point",
                     localization="perfect")
    assert LOCALIZATION_MODES == ("kf", "raw", "truth") and make().unwrapped.localization == "kf"


def episode(mode, steps=120, seed=5):
    env = make(scenario="paper", localization=mode)
    obs, info = env.reset(seed=seed, options={"initial_pose": (-45.0, 3.0, -0.05), "initial_speed": 1.0})
    out = [(obs, info)]
    for k in range(steps):
        obs, _, term, trunc, info = env.step(np.array([0.4, 0.05 * math.sin(0.05 * k)], np.float32))
        out.append((obs, info))
        if term or trunc:
            break
    return out


def test_modes_share_the_physics_and_differ_only_in_what_is_observed():
    runs = {m: episode(m) for m in LOCALIZATION_MODES}
    truth = {m: np.array([i["true_state"] for _, i in r]) for m, r in runs.items()}
    assert np.array_equal(truth["kf"], truth["raw"]) and np.array_equal(truth["kf"], truth["truth"])
    for m, r in runs.items():
        for obs, info in r:
            est = info["estimated_state"]
            # the observation is built from info["estimated_state"]
            assert np.allclose(obs[[OBS[n] for n in ("x", "y", "u", "v", "r")]], est[[0, 1, 3, 4, 5]], atol=1e-5)
            assert np.allclose(obs[[OBS["cos_psi"], OBS["sin_psi"]]], [math.cos(est[2]), math.sin(est[2])], atol=1e-6)
    for obs, info in runs["truth"]:
        assert np.array_equal(info["estimated_state"], info["true_state"])
    est = {m: np.array([i["estimated_state"] for _, i in r]) for m, r in runs.items()}
    err = {m: np.abs(est[m][:, :2] - truth[m][:, :2]).mean() for m in ("kf", "raw")}
    assert 0.0 < err["kf"] < err["raw"]
    # raw jumps between camera and GNSS/INS fixes; the filter is smooth
    assert np.abs(np.diff(est["kf"][:, 1])).max() < 0.5 * np.abs(np.diff(est["raw"][:, 1])).max()


@pytest.mark.parametrize("mode", ["raw", "truth"])
def test_vector_env_matches_single_envs_in_every_mode(mode):
    n = 3
    vec = gym.make_vec("TrailerLoading-v0", num_envs=n, vectorization_mode="vector_entry_point", localization=mode)
    singles = [make(localization=mode) for _ in range(n)]
    vobs, _ = vec.reset(seed=40)
    sobs = [env.reset(seed=40 + i)[0] for i, env in enumerate(singles)]
    assert np.array_equal(vobs, np.array(sobs))
    acts = np.random.default_rng(1).uniform(-1, 1, (60, n, 2)).astype(np.float32)
    for t in range(60):
        vobs, _, vterm, _, vinfo = vec.step(acts[t])
        for i, env in enumerate(singles):
            obs, _, term, _, info = env.step(acts[t, i])
            assert np.array_equal(vobs[i], obs)
            assert np.array_equal(vinfo["estimated_state"][i], info["estimated_state"])
            assert np.array_equal(vinfo["measured_wind"][i], np.array(info["measured_wind"]))
        if vterm.any():
            break


# ------------------------------------------------------------------------------------------ the filter
def env_measurements(steps=400, seed=11):
    """The kernel's raw measurements and estimates on an approach with camera detections."""
    env = make(scenario="calm")
    env.reset(seed=seed, options={"initial_pose": (-70.0, 4.0, -0.05), "initial_speed": 1.0})
    sim = env.unwrapped._sim
    rows = [sim.report[0].copy()]
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(np.array([0.45, 0.02], np.float32))
        rows.append(sim.report[0].copy())
        if term or trunc:
            break
    return np.array(rows), env.unwrapped.dt


def feed(filt, rows, dt, order=lambda events: events):
    """Give ``filt`` the env's measurements as time-stamped events (optionally re-ordered)."""
    events = []
    for k, row in enumerate(rows):
        t = k * dt
        g = row[REPORT["gnss_ins"]]
        events.append((t, "gnss", tuple(g[:3])))
        events.append((t, "ins", tuple(g[3:])))
        if k > 0 and row[REPORT["camera_detected"]] > 0.5:
            events.append((t, "camera", tuple(row[REPORT["camera"]])))
    for t, kind, values in order(events):
        getattr(filt, "update_" + kind)(t, *values)
    return events


def test_time_stamped_filter_reproduces_the_env_kernel():
    rows, dt = env_measurements()
    assert (rows[:, REPORT["camera_detected"]] > 0.5).sum() > 100
    filt = LocalizationFilter(params=P)
    for k, row in enumerate(rows):
        t = k * dt
        g = row[REPORT["gnss_ins"]]
        filt.update_gnss(t, *g[:3])
        filt.update_ins(t, *g[3:])
        if k > 0 and row[REPORT["camera_detected"]] > 0.5:
            filt.update_camera(t, *row[REPORT["camera"]])
        assert np.allclose(filt.estimate(), row[REPORT["estimated_state"]], rtol=0, atol=1e-8), k


def test_late_and_out_of_order_measurements_give_the_in_order_estimate():
    rows, dt = env_measurements(steps=200)
    ref = LocalizationFilter()
    feed(ref, rows, dt)
    rng = np.random.default_rng(3)

    def delayed(events):
        # each camera frame and every third INS reading arrives up to 0.6 s late (buffer 1 s)
        keyed = [(t + (rng.uniform(0, 0.6) if kind == "camera" or (kind == "ins" and i % 3 == 0) else 0.0), i,
                  (t, kind, v)) for i, (t, kind, v) in enumerate(events)]
        return [e for _, _, e in sorted(keyed)]

    late = LocalizationFilter()
    feed(late, rows, dt, delayed)
    assert late.dropped == 0 and late.time == ref.time
    assert np.allclose(late.estimate(), ref.estimate(), rtol=0, atol=1e-9)
    assert np.allclose(late.std(), ref.std(), rtol=0, atol=1e-12)


def test_measurements_older_than_the_buffer_are_dropped():
    rows, dt = env_measurements(steps=60)
    filt = LocalizationFilter(buffer_seconds=0.5)
    feed(filt, rows, dt)
    before, t_end = filt.estimate(), filt.time
    assert filt.update_camera(t_end - 2.0, 10.0, 0.0, 0.0) is False
    assert filt.update_gnss(t_end - 0.7, 0.0, 0.0, 0.0) is False
    assert filt.dropped == 2 and np.array_equal(filt.estimate(), before) and filt.time == t_end
    # inside the buffer a late measurement is fused, in order
    assert filt.update_gnss(t_end - 0.2, *rows[-3][REPORT["gnss_ins"]][:3]) is True
    assert not np.array_equal(filt.estimate(), before) and filt.time == t_end


def test_prediction_composes_and_estimate_does_not_change_the_filter():
    rows, dt = env_measurements(steps=30)
    a, b = LocalizationFilter(), LocalizationFilter()
    feed(a, rows, dt)
    feed(b, rows, dt)
    t = a.time
    ahead, cov_now = a.estimate(t + 0.7), a.covariance()
    assert a.time == t and np.array_equal(a.estimate(), b.estimate())
    a.predict(t + 0.3)
    a.predict(t + 0.7)
    b.predict(t + 0.7)
    assert np.allclose(a.estimate(), b.estimate(), rtol=0, atol=1e-12) and np.allclose(a.estimate(), ahead)
    # the position's uncertainty in the filter's frame grows without fixes (in the trailer frame it may
    # shrink: the part the trailer's heading contributes is proportional to the range to the tag)
    assert a.time == t + 0.7 and np.all(np.diag(a.covariance())[:2] > np.diag(cov_now)[:2])
    with pytest.raises(ValueError, match="before the newest"):
        a.estimate(t)


def test_bad_input_to_the_time_stamped_filter():
    filt = LocalizationFilter()
    with pytest.raises(RuntimeError, match="first GNSS/INS pose"):
        filt.estimate()
    assert filt.update_camera(0.0, 10.0, 0.0, 0.0) and not filt.initialized  # kept, nothing to fuse into yet
    with pytest.raises(ValueError, match="finite"):
        filt.update_gnss(math.nan, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        filt.update_ins(1.0, 0.0, math.inf, 0.0)
    with pytest.raises(ValueError, match="buffer_seconds"):
        LocalizationFilter(buffer_seconds=-1.0)
    with pytest.raises(ValueError, match="accel_psd"):
        FilterParams(accel_psd=0.0)
    filt.update_gnss(0.1, -40.0, 2.0, 0.1)
    assert filt.initialized and filt.estimate()[0] == pytest.approx(-40.0)


def test_ekf_update_is_a_kalman_update_and_predict_is_f_p_ft_plus_q(rng):
    """Against the matrix form on random symmetric positive definite covariances and sparse rows."""
    for _ in range(20):
        a = rng.standard_normal((N_STATES, N_STATES))
        cov = a @ a.T + 0.1 * np.eye(N_STATES)
        x = rng.standard_normal(N_STATES)
        k = np.zeros(1, FILTER_DTYPE).view(np.recarray)[0]
        k.kf_x[:], k.kf_P[:] = x, cov
        idx = rng.choice(N_STATES, 4, replace=False)
        h = np.zeros(N_STATES)
        h[idx] = rng.standard_normal(4)
        r, nu = 0.3, 1.7
        ekf_update(k, *[v for i in idx for v in (int(i), h[i])], nu, r)
        gain = cov @ h / (h @ cov @ h + r)
        assert np.allclose(k.kf_x, x + gain * nu)
        assert np.allclose(k.kf_P, cov - np.outer(gain, h @ cov)) and np.array_equal(k.kf_P, k.kf_P.T)
    # predict: F P F' + Q, with F the constant-rate kinematics and the Gauss-Markov decays
    dt = 0.1
    cfg = LocalizationFilter()._cfg
    k.kf_x[:], k.kf_P[:] = x, cov
    filter_predict(k, dt, cfg)
    f = np.eye(N_STATES)
    f[0, 3] = f[1, 4] = f[2, 5] = dt
    decay = {7: cfg.gnss_position_bias_time_constant, 8: cfg.gnss_position_bias_time_constant,
             9: cfg.gnss_heading_bias_time_constant, 11: cfg.camera_error_time_constant,
             12: cfg.camera_error_time_constant, 13: cfg.camera_error_time_constant}
    for i, tau in decay.items():
        f[i, i] = math.exp(-dt / tau)
    assert np.allclose(k.kf_x[[0, 1, 3, 7]], (f @ x)[[0, 1, 3, 7]])
    q = k.kf_P - f @ cov @ f.T
    assert np.allclose(q, q.T) and np.allclose(q[6, :], 0) and np.allclose(q[10, :], 0)   # constants: no noise
    assert q[0, 0] == pytest.approx(cfg.filter_accel_psd * dt ** 3 / 3)
    assert q[11, 11] == pytest.approx(1 - f[11, 11] ** 2)


def test_filter_covariance_stays_symmetric_positive_definite_over_an_approach():
    rows, dt = env_measurements()
    filt = LocalizationFilter()
    for k, row in enumerate(rows):
        g = row[REPORT["gnss_ins"]]
        filt.update_gnss(k * dt, *g[:3])
        filt.update_ins(k * dt, *g[3:])
        if k > 0 and row[REPORT["camera_detected"]] > 0.5:
            filt.update_camera(k * dt, *row[REPORT["camera"]])
        cov = filt.covariance()
        assert np.array_equal(cov, cov.T) and np.linalg.eigvalsh(cov).min() > 0, k


def test_info_carries_the_filters_std_and_it_matches_the_time_stamped_filter():
    rows, dt = env_measurements(steps=150)
    filt = LocalizationFilter(params=P)
    feed(filt, rows, dt)
    assert np.allclose(filt.std(), np.append(rows[-1][REPORT["estimate_std"]], rows[-1][REPORT["bow_lateral_std"]]),
                       rtol=1e-6, atol=1e-9)
    # truth is certain; the estimate's std in info is the filter's
    for mode, zero in (("truth", True), ("kf", False)):
        env = make(localization=mode)
        _, info = env.reset(seed=3)
        *_, info = env.step(np.array([0.3, 0.0], np.float32))
        assert info["estimate_std"].shape == (6,) and np.all(np.isfinite(info["estimate_std"]))
        assert (np.all(info["estimate_std"] == 0) and info["bow_lateral_std"] == 0) == zero


def test_noise_free_sensors_give_the_truth():
    import dataclasses

    from atls_gym.sensors import SensorParams

    def quiet(block):
        return dataclasses.replace(block, **{f.name: 0.0 for f in dataclasses.fields(block)
                                              if "sigma" in f.name or f.name.startswith("miss")})

    s = SensorParams()
    sensors = SensorParams(**{f.name: quiet(getattr(s, f.name)) for f in dataclasses.fields(s)})
    env = make(scenario="calm", sensors=sensors)
    env.reset(seed=0, options={"initial_pose": (-45.0, 1.0, 0.05), "initial_speed": 1.0, "wind_speed": 0.0})
    for _ in range(200):
        *_, info = env.step(np.array([0.33, 0.0], np.float32))
        assert np.allclose(info["estimated_state"], info["true_state"], atol=1e-3)   # no 0/0 either
