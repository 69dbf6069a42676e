"""The localization Kalman filter (atls_gym.localization): accuracy against the paper, the env modes, and
the time-stamped filter of the live mode."""

import importlib.util
import math
import pathlib

import gymnasium as gym
import numpy as np
import pytest

import atls_gym  # noqa: F401  (registers the env)
from atls_gym.localization import (FILTER_DTYPE, LOCALIZATION_MODES, FilterParams, LocalizationFilter,
                                   kf3_predict, kf3_update)
from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.simulator import REPORT

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _benchmark():
    spec = importlib.util.spec_from_file_location("benchmark_localization", ROOT / "benchmarks" / "localization.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def approaches():
    """100 seeded approaches of the paper scenario, filter and raw measurements on the same trajectories."""
    bench = _benchmark()
    run = bench.run_approaches(100, 0, "paper", modes=("kf", "raw"))
    return bench, run


# ------------------------------------------------------------------------------------------ accuracy
def test_paper_accuracy_within_23_m_and_table_ii_everywhere(approaches):
    bench, run = approaches
    res = bench.binned_mae(bench.ego_errors(run["kf"], run["true"], run["params"]), run["alive"])
    for key, paper in bench.PAPER_0_23.items():
        # calibrated to the real boat: near the paper's measured offsets, not much better, not worse
        assert abs(res[key][0] - paper) <= 0.25 * paper, (key, res[key][0], paper)
        for value, bound in zip(res[key], bench.TABLE_II[key]):
            assert value <= bound, (key, res[key], bench.TABLE_II[key])


def test_filter_beats_the_raw_measurements(approaches):
    bench, run = approaches
    kf = bench.binned_mae(bench.ego_errors(run["kf"], run["true"], run["params"]), run["alive"])
    raw = bench.binned_mae(bench.ego_errors(run["raw"], run["true"], run["params"]), run["alive"])
    for key in kf:
        for i, name in enumerate(bench.BIN_NAMES):
            assert kf[key][i] < raw[key][i], (key, name, kf[key][i], raw[key][i])
    # and in the trailer frame, the position the env observes
    alive = run["alive"]
    for mode_err in ("kf", "raw"):
        run[mode_err + "_pos"] = np.hypot(*(run[mode_err][..., :2] - run["true"][..., :2]).transpose(2, 0, 1))[alive]
    assert run["kf_pos"].mean() < run["raw_pos"].mean()


def test_mouth_errors_are_the_heading_turning_the_estimate_about_the_tag():
    bench = _benchmark()
    run = bench.run_approaches(80, 0, "paper", modes=("kf",), options=bench.MOUTH_START, track_course=True)
    err = bench.mouth_errors(run)
    assert err["lateral_m"].size >= 30 and np.all(np.isfinite(err["lateral_m"]))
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
            assert np.allclose(obs[[0, 1, 4, 5, 6]], est[[0, 1, 3, 4, 5]], atol=1e-5)
            assert np.allclose(obs[2:4], [math.cos(est[2]), math.sin(est[2])], atol=1e-6)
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
    ahead, std_now = a.estimate(t + 0.7), a.std()
    assert a.time == t and np.array_equal(a.estimate(), b.estimate())
    a.predict(t + 0.3)
    a.predict(t + 0.7)
    b.predict(t + 0.7)
    assert np.allclose(a.estimate(), b.estimate(), rtol=0, atol=1e-12) and np.allclose(a.estimate(), ahead)
    assert a.time == t + 0.7 and np.all(a.std()[:2] > std_now[:2])   # uncertainty grows without fixes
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


def test_kf3_update_is_a_kalman_update_and_predict_composes(rng):
    # against the matrix form on random symmetric positive definite covariances
    for _ in range(20):
        a = rng.standard_normal((3, 3))
        cov = a @ a.T + 0.1 * np.eye(3)
        x = rng.standard_normal(3)
        h = rng.choice([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
        r, z = 0.3, 1.7
        up = kf3_update(*x, *cov[np.triu_indices(3)], *h, z - np.dot(h, x), r, 1.0)
        k = cov @ h / (h @ cov @ h + r)
        assert np.allclose(up[:3], x + k * (z - h @ x))
        assert np.allclose(up[3:], (cov - np.outer(k, h @ cov))[np.triu_indices(3)])
        assert kf3_update(*x, *cov[np.triu_indices(3)], *h, 1.0, r, 0.0) == (*x, *cov[np.triu_indices(3)])
        tri = cov[np.triu_indices(3)]
        once = kf3_predict(*x, *tri, 0.5, 0.2, math.exp(-0.5 / 30), 0.01 * (1 - math.exp(-1.0 / 30)))
        half = kf3_predict(*x, *tri, 0.25, 0.2, math.exp(-0.25 / 30), 0.01 * (1 - math.exp(-0.5 / 30)))
        twice = kf3_predict(*half, 0.25, 0.2, math.exp(-0.25 / 30), 0.01 * (1 - math.exp(-0.5 / 30)))
        assert np.allclose(once, twice)


def test_filter_covariance_stays_positive_definite_over_an_approach():
    rows, dt = env_measurements()
    filt = LocalizationFilter()
    feed(filt, rows, dt)
    k = filt._k[0]
    for axis in ("x", "y", "psi"):
        cov = np.array([[k[f"kf_{axis}{min(i, j)}{max(i, j)}"] for j in range(3)] for i in range(3)])
        assert np.all(np.linalg.eigvalsh(cov) > 0), axis
    assert FILTER_DTYPE.itemsize == 27 * 8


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
