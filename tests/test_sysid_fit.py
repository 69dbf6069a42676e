"""System identification: the regressor is the model, and simulated maneuvers give back the boat.

Accuracy is checked against the true parameters the logs were simulated with (never against stored
numbers), with tolerances from the issue (damping 5 %, inertia 10 %) or from the fit's own standard errors.
m23 is the exception everywhere: it is not identifiable to 10 % (its whole effect is ~10 N m, see
``atls_gym/sysid/fit.py``), so it is checked against its standard error and against m23 << m32.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import atls_gym  # noqa: F401  (registers the env)
from atls_gym.dynamics import body_acceleration
from atls_gym.params import PREMIER_INTRIGUE as TABLE_I
from atls_gym.params import BoatParams
from atls_gym.sysid.fit import (DAMPING, INERTIA, PARAM_NAMES, FitOptions, _fuse_kinematics, _long_run_variance,
                                fit_logs, format_report, regressor, write_boat_toml)
from atls_gym.sysid.maneuvers import CALM, SensorNoise, paper_maneuvers, short_maneuvers, simulate_maneuvers

QUIET = SensorNoise().scaled(0.0)
IDENTIFIABLE_INERTIA = tuple(c for c in INERTIA if c != "m23")
# A different boat: every coefficient of Table I scaled by a known factor.
FACTORS = dict(m11=1.15, m22=0.9, m23=3.0, m32=0.8, m33=1.1, Xu=1.5, Xuu=0.85, Yv=1.2, Yvv=0.8, Yr=1.3,
               Nv=0.75, Nvv=1.25, Nr=0.9, Nrr=1.2)
PERTURBED = TABLE_I.replace(name="perturbed", **{c: f * getattr(TABLE_I, c) for c, f in FACTORS.items()})


def _rel(result, truth: BoatParams, c: str) -> float:
    return abs(result.coefficients[c].value - getattr(truth, c)) / abs(getattr(truth, c))


def _z(result, truth: BoatParams, c: str) -> float:
    k = result.coefficients[c]
    return abs(k.value - getattr(truth, c)) / k.std_error


@pytest.fixture(scope="module")
def clean_short():
    return simulate_maneuvers(short_maneuvers(), TABLE_I, QUIET, CALM, seed=1)


@pytest.fixture(scope="module")
def noisy_paper():
    """The benchmark's setting: <= 10 min, default sensor noise, light gusty wind."""
    return simulate_maneuvers(paper_maneuvers(), TABLE_I, SensorNoise(), seed=11)


# ------------------------------------------------------------------------------------------- regressor
@pytest.mark.parametrize("boat", [TABLE_I, PERTURBED])
def test_regressor_times_parameters_is_the_models_force(boat):
    """Phi(nu, nu_dot) theta must equal tau for the nu_dot that body_acceleration gives for tau."""
    rng = np.random.default_rng(0)
    u, v, r = rng.uniform(-4, 4, 500), rng.uniform(-1.5, 1.5, 500), rng.uniform(-0.5, 0.5, 500)
    tau = rng.normal(0, [3000.0, 1500.0, 8000.0], (500, 3))
    du, dv, dr = body_acceleration(u, v, r, tau[:, 0], tau[:, 1], tau[:, 2], boat)
    theta = np.array([getattr(boat, c) for c in PARAM_NAMES])
    np.testing.assert_allclose(regressor(u, v, r, du, dv, dr) @ theta, tau, rtol=1e-9, atol=1e-7)
    # the bias-free form (independent factor in the squares) is the same function on exact data
    np.testing.assert_allclose(regressor(u, v, r, du, dv, dr, second=(u, v, r)), regressor(u, v, r, du, dv, dr))


# ------------------------------------------------------------------------------------------ round trips
def test_noise_free_round_trip_recovers_table_i(clean_short):
    result = fit_logs(clean_short, helm_delay=0.0)   # the channels are aligned: the delay given, not fitted
    for c in DAMPING + IDENTIFIABLE_INERTIA:
        assert _rel(result, TABLE_I, c) < 0.005, (c, result.coefficients[c])
    # signs are fitted, not assumed: Table I has N_|v|v > 0 and m23 << m32
    assert result.coefficients["Nvv"].value > 0
    assert abs(result.coefficients["m23"].value - TABLE_I.m23) < 10.0
    assert abs(result.coefficients["m23"].value) < 0.05 * result.coefficients["m32"].value
    assert result.fit_seconds < 1.0


def test_noise_free_round_trip_with_the_delay_fitted(clean_short):
    """Fitting the delay costs little on exact logs: it comes back within ~1 ms (the trapezoidal rule on a
    10 Hz helm leaves that much), the coefficients within 1 % (m32 moves ~0.6 % per ms of delay)."""
    result = fit_logs(clean_short)
    assert result.helm_delay.step == "fitted" and abs(result.helm_delay.value) < 0.002, result.helm_delay
    for c in DAMPING + IDENTIFIABLE_INERTIA:
        assert _rel(result, TABLE_I, c) < 0.01, (c, result.coefficients[c])


def test_perturbed_boat_is_recovered_not_table_i():
    logs = simulate_maneuvers(short_maneuvers(), PERTURBED, QUIET, CALM, seed=2)
    result = fit_logs(logs)
    for c in DAMPING + IDENTIFIABLE_INERTIA:
        assert _rel(result, PERTURBED, c) < 0.01, (c, result.coefficients[c], getattr(PERTURBED, c))
        assert _rel(result, TABLE_I, c) > 0.05  # really a different boat
    assert abs(result.coefficients["m23"].value - PERTURBED.m23) < 10.0


def test_ten_minutes_with_default_noise_meet_the_targets(noisy_paper):
    """One seeded trial of the benchmark setting (benchmarks/sysid_accuracy.py gives the rate over seeds:
    X_u and Y_r, with ~3 % and ~1.8 % standard errors, have the least margin); the check that holds for
    every seed is the one on the standard errors below."""
    assert sum(log.duration for log in noisy_paper) <= 600.0
    result = fit_logs(noisy_paper)
    report = format_report(result, TABLE_I)
    for c in DAMPING:
        assert _rel(result, TABLE_I, c) < 0.05, report
    for c in IDENTIFIABLE_INERTIA:
        assert _rel(result, TABLE_I, c) < 0.10, report
    # the standard errors are honest: every estimate within 4 of them, m23 included
    for c in PARAM_NAMES:
        assert _z(result, TABLE_I, c) < 4.0, report
    assert result.coefficients["Nvv"].value > 0
    assert result.fit_seconds < 1.0
    for k, cond in result.condition_numbers.items():
        assert cond < 100.0, (k, cond)


def test_noise_robustness(clean_short):
    """More noise: larger standard errors, estimates still within them and nothing breaks."""
    ses = []
    for scale in (1.0, 3.0):
        logs = simulate_maneuvers(short_maneuvers(), TABLE_I, SensorNoise().scaled(scale), seed=4)
        result = fit_logs(logs)
        for c in PARAM_NAMES:
            assert _z(result, TABLE_I, c) < 4.0, (scale, format_report(result, TABLE_I))
        ses.append(np.array([result.coefficients[c].std_error for c in PARAM_NAMES]))
    assert np.all(ses[1] > 1.5 * ses[0])


def test_the_wind_load_is_subtracted(noisy_paper):
    """Without the measured wind the light wind is unmodelled: larger errors and standard errors."""
    with_wind = fit_logs(noisy_paper)
    blind = fit_logs([dataclasses.replace(log, wind_speed=None, wind_from=None) for log in noisy_paper])
    assert with_wind.wind_corrected and not blind.wind_corrected
    names = DAMPING + IDENTIFIABLE_INERTIA
    errors = [sum(_rel(r, TABLE_I, c) ** 2 for c in names) for r in (with_wind, blind)]
    assert errors[1] > 2.0 * errors[0]
    ratio = [blind.coefficients[c].std_error / with_wind.coefficients[c].std_error for c in names]
    assert np.median(ratio) > 1.3


def test_logs_without_wind_columns_are_fitted_in_still_air(clean_short):
    """The calm logs' wind is exactly 0: leaving the wind columns out must change nothing (the boat's own
    drag through still air is modelled either way, as the env has it)."""
    with_columns = fit_logs(clean_short)
    without = fit_logs([dataclasses.replace(log, wind_speed=None, wind_from=None) for log in clean_short])
    for c in PARAM_NAMES:
        assert without.coefficients[c].value == pytest.approx(with_columns.coefficients[c].value, rel=1e-9), c


def test_neutral_is_read_from_the_gear_column():
    """A tachometer shows idle RPM in neutral. With a gear column that is harmless: the fit is the one of
    the same logs with 0 RPM logged in neutral and no gear column. Without one, idle logged as engine
    speed is thrust the boat never had (the issue measured a surge residual of 256 N instead of 1.7 N)."""
    logs = simulate_maneuvers(short_maneuvers(), TABLE_I, SensorNoise(), seed=6)
    rng = np.random.default_rng(0)
    zeroed, geared, idle = [], [], []
    for log in logs:
        neutral = np.abs(log.n_rpm) < TABLE_I.neutral_rpm
        tach = np.where(neutral, 700.0 + 5.0 * rng.standard_normal(len(log)), np.abs(log.n_rpm))
        zeroed.append(dataclasses.replace(log, n_rpm=np.where(neutral, 0.0, log.n_rpm)))
        geared.append(dataclasses.replace(log, n_rpm=tach, gear=np.where(neutral, 0.0, np.sign(log.n_rpm))))
        idle.append(dataclasses.replace(log, n_rpm=np.where(neutral, tach, log.n_rpm)))
    assert sum(int(np.sum(g.gear == 0)) for g in geared) > 100   # the coast-down and the starts
    a, b = fit_logs(zeroed), fit_logs(geared)
    for c in PARAM_NAMES:
        assert b.coefficients[c] == a.coefficients[c], c
    assert b.helm_delay == a.helm_delay
    wrong = fit_logs(idle)
    right_surge, wrong_surge = ([g.residual_rms[0] for g in r.groups if g.step == "surge"] for r in (b, wrong))
    assert max(wrong_surge) > 3.0 * max(right_surge), (wrong_surge, right_surge)


def _resampled(log, rate_hz):
    t = np.arange(0.0, log.t[-1], 1.0 / rate_hz)
    cols = {f: np.interp(t, log.t, getattr(log, f)) for f in ("x", "y", "u", "v", "r", "n_rpm", "alpha")}
    cols["psi"] = np.angle(np.exp(1j * np.interp(t, log.t, np.unwrap(log.psi))))
    wind = {}
    if log.has_wind:
        wind = dict(wind_speed=np.interp(t, log.t, log.wind_speed), wind_from=np.interp(t, log.t, log.wind_from))
    return dataclasses.replace(log, t=t, **cols, **wind)


def test_logs_at_different_rates_count_their_own_seconds(clean_short):
    mixed = [_resampled(log, 50.0) if log.name.startswith("straight") else log for log in clean_short]
    ref, res = fit_logs(clean_short), fit_logs(mixed)
    seconds = {g.name: g.seconds for g in ref.groups}
    for g in res.groups:
        assert g.seconds == pytest.approx(seconds[g.name], abs=1.5), g.name
    for c in DAMPING + IDENTIFIABLE_INERTIA:
        assert _rel(res, TABLE_I, c) < 0.02, c


def test_a_zero_truth_value_is_reported_not_divided_by(clean_short):
    report = format_report(fit_logs(clean_short), TABLE_I.replace(m23=0.0))
    assert "n/a" in next(line for line in report.splitlines() if line.startswith("m23"))


# ----------------------------------------------------------------------------------------- output file
def test_boat_file_loads_in_params_and_in_the_env(clean_short, tmp_path):
    result = fit_logs(clean_short, name="identified boat")
    path = tmp_path / "boat.toml"
    write_boat_toml(path, result)
    loaded = BoatParams.from_toml(path)
    assert loaded == result.params and loaded.name == "identified boat"
    assert "std error" in path.read_text()
    env = gym.make("TrailerLoading-v0", params=str(path))
    try:
        assert env.unwrapped.params == loaded
    finally:
        env.close()


def test_boat_file_write_is_atomic(clean_short, tmp_path, monkeypatch):
    result = fit_logs(clean_short)
    path = tmp_path / "boat.toml"
    path.write_text("# the previous boat\n")

    def broken(_path):
        raise ValueError("simulated failure")

    monkeypatch.setattr(BoatParams, "from_toml", staticmethod(broken))
    with pytest.raises(ValueError, match="simulated failure"):
        write_boat_toml(path, result)
    assert path.read_text() == "# the previous boat\n"
    assert [p.name for p in tmp_path.iterdir()] == ["boat.toml"]


# ------------------------------------------------------------------------------------------ bad data
def test_too_little_data(clean_short):
    short = [log.slice(0, 200) for log in clean_short[:2]]
    with pytest.raises(ValueError, match="too little data"):
        fit_logs(short)


def test_missing_straight_runs_are_named(clean_short):
    with pytest.raises(ValueError, match="no steady straight runs.*X_u"):
        fit_logs([log for log in clean_short if not log.name.startswith("straight")])


def test_missing_turns_are_named(clean_short):
    with pytest.raises(ValueError, match="steady turn.*Y_v.*ahead and astern"):
        fit_logs([log for log in clean_short if not log.name.startswith("turns")])


def test_one_speed_only_is_named(clean_short):
    # only the low-speed hold of each straight run: X_u and X_|u|u cannot be separated
    low = [log.slice(0, 300) if log.name.startswith("straight") else log for log in clean_short]
    with pytest.raises(ValueError, match="two or more speeds"):
        fit_logs(low)


def test_a_coefficient_can_be_held_fixed(clean_short, tmp_path):
    result = fit_logs(clean_short, fixed={"m23": 0.0})
    k = result.coefficients["m23"]
    assert k.value == 0.0 and k.step == "fixed" and k.std_error == 0.0
    assert result.params.m23 == 0.0
    for c in DAMPING + IDENTIFIABLE_INERTIA:
        assert _rel(result, TABLE_I, c) < 0.02, c  # m23 held at 0 instead of 13.29: m32 moves ~1 %
    write_boat_toml(tmp_path / "b.toml", result)
    assert "held fixed" in (tmp_path / "b.toml").read_text()
    with pytest.raises(ValueError, match="cannot fix rho"):
        fit_logs(clean_short, fixed={"rho": 1000.0})
    with pytest.raises(ValueError, match="finite"):
        fit_logs(clean_short, fixed={"m23": float("nan")})


# ------------------------------------------------------------------------------------ kinematic fusion
def _fused(log, options=FitOptions()):
    return _fuse_kinematics(0.1, log.x, log.y, np.unwrap(log.psi), log.u, log.v, log.r, options)


def test_kinematic_fusion_leaves_true_signals_alone(clean_short):
    """On exact logs the position and heading corrections are zero: the fusion does not distort motion
    (turns, zigzags, accelerations) at any frequency."""
    for log in clean_short:
        for fused, raw in zip(_fused(log), (log.u, log.v, log.r)):
            np.testing.assert_allclose(fused, raw, atol=2e-4)


def test_kinematic_fusion_sharpens_long_averages():
    """At the default noise, the 30 s means of u (straight runs) and r (all maneuvers) are nearer the
    truth with the positions and the heading than from the INS velocities and the gyro alone."""
    noisy = simulate_maneuvers(paper_maneuvers(), TABLE_I, SensorNoise(), seed=21)
    clean = simulate_maneuvers(paper_maneuvers(), TABLE_I, QUIET, seed=21)  # the same truth
    off = FitOptions(position_window=0.0, heading_window=0.0)
    err = {"on": {"u": [], "r": []}, "off": {"u": [], "r": []}}
    for a, b in zip(noisy, clean):
        for key, opt in (("on", FitOptions()), ("off", off)):
            u, _, r = _fused(a, opt)
            for c, x in (("u", u), ("r", r)):
                if c == "u" and not a.name.startswith("straight"):
                    continue
                n = x.size // 300 * 300
                err[key][c].append(((x - getattr(b, c))[:n]).reshape(-1, 300).mean(axis=1))
    for c in ("u", "r"):
        rms = {k: float(np.sqrt(np.mean(np.concatenate(err[k][c]) ** 2))) for k in err}
        assert rms["on"] < 0.5 * rms["off"], (c, rms)  # ~0.3 at this seed
    np.testing.assert_array_equal(_fused(noisy[0], off)[0], noisy[0].u)  # 0 switches the correction off


def test_options_validate():
    with pytest.raises(ValueError, match="window"):
        FitOptions(window=0.0)
    with pytest.raises(ValueError, match="position_window"):
        FitOptions(position_window=-1.0)
    with pytest.raises(ValueError, match="min_speed"):
        FitOptions(min_speed=float("nan"))


# ------------------------------------------------------------------------------------------ helm delay
DELAYS = (0.0, 0.02, 0.05, 0.1)
QUIET_INS = SensorNoise().scaled(0.25)   # RTK-grade: the delay's standard error ~1 ms on the short programme


def _helm_late(logs, delay: float, noise: SensorNoise, seed: int = 0):
    """``logs`` (simulated with exact helm channels) with n_rpm and alpha logged ``delay`` [s] late, then
    the helm sensors' noise: what simulate_maneuvers(helm_delay=...) logs, from one flight for all delays."""
    rng = np.random.default_rng(seed)
    out = []
    for log in logs:
        late = {f: np.interp(log.t - delay, log.t, getattr(log, f)) for f in ("n_rpm", "alpha")}
        out.append(dataclasses.replace(log, n_rpm=late["n_rpm"] + noise.rpm * rng.standard_normal(len(log)),
                                       alpha=late["alpha"] + noise.azimuth * rng.standard_normal(len(log))))
    return out


def _exact_helm(noise: SensorNoise) -> SensorNoise:
    return dataclasses.replace(noise, rpm=0.0, azimuth=0.0)


@pytest.fixture(scope="module")
def delayed_short():
    """The short programme, the helm channels logged late by each of DELAYS (same flight, same noise)."""
    logs = simulate_maneuvers(short_maneuvers(), TABLE_I, _exact_helm(QUIET_INS), seed=3)
    return {d: _helm_late(logs, d, QUIET_INS) for d in DELAYS}


@pytest.mark.parametrize("delay", DELAYS)
def test_helm_delay_is_recovered_and_the_fit_corrected(delayed_short, delay):
    result = fit_logs(delayed_short[delay])
    d = result.helm_delay
    report = format_report(result, TABLE_I, delay)
    assert d.step == "fitted" and abs(d.value - delay) < 0.005, report
    assert abs(d.value - delay) < 4.0 * d.std_error, report
    assert set(result.helm_delay_by_step) == {"straight runs", "turns"}
    for c in DAMPING:
        assert _rel(result, TABLE_I, c) < 0.05, report
    for c in IDENTIFIABLE_INERTIA:
        assert _rel(result, TABLE_I, c) < 0.10, report


def test_a_late_helm_not_corrected_biases_the_inertia(delayed_short, tmp_path):
    """What the issue measured: a helm 100 ms late, taken as aligned, puts m32 off by tens of percent."""
    logs = delayed_short[0.1]
    aligned = fit_logs(logs, helm_delay=0.0)
    given = fit_logs(logs, helm_delay=0.1)
    fitted = fit_logs(logs)
    assert _rel(aligned, TABLE_I, "m32") > 0.3 and _rel(given, TABLE_I, "m32") < 0.1
    # so biased that the coefficients are no boat the simulator integrates: reported, never written
    assert aligned.params is None and "not a valid boat" in aligned.params_error and "helm delay" in aligned.params_error
    assert "NOT A BOAT" in format_report(aligned) and given.params is not None and given.params_error is None
    with pytest.raises(ValueError, match="not written: the identified coefficients are not a valid boat"):
        write_boat_toml(tmp_path / "boat.toml", aligned)
    assert not list(tmp_path.iterdir())
    assert given.helm_delay.step == "fixed" and given.helm_delay.value == 0.1 and not given.helm_delay_by_step
    # the estimate and its uncertainty reach the coefficients' standard errors
    assert fitted.coefficients["m32"].std_error > given.coefficients["m32"].std_error
    assert abs(fitted.coefficients["m32"].value - given.coefficients["m32"].value) \
        < 3.0 * fitted.coefficients["m32"].std_error


def test_fitted_delay_follows_the_true_one_at_default_noise():
    """At the default INS noise the delay's standard error is several ms (a limit of the data: the yaw
    rate's noise against the onset of each azimuth step); the estimate still moves with the true delay
    sample for sample, since the truth and the noise are the same."""
    flight = simulate_maneuvers(short_maneuvers(), TABLE_I, _exact_helm(SensorNoise()), seed=2)
    logs = {d: _helm_late(flight, d, SensorNoise()) for d in (0.0, 0.05)}
    fits = {d: fit_logs(v) for d, v in logs.items()}
    for d, r in fits.items():
        assert abs(r.helm_delay.value - d) < 4.0 * r.helm_delay.std_error, format_report(r, TABLE_I, d)
        assert 0.002 < r.helm_delay.std_error < 0.01
    assert fits[0.05].helm_delay.value - fits[0.0].helm_delay.value == pytest.approx(0.05, abs=0.0015)


def test_helm_delay_argument_validates(clean_short):
    for bad in (float("nan"), 1.5, "0.1", True):
        with pytest.raises(ValueError, match="helm_delay"):
            fit_logs(clean_short, helm_delay=bad)
    with pytest.raises(ValueError, match="helm_delay"):
        fit_logs(clean_short, fixed={"helm_delay": 0.0})


def test_long_run_variance_matches_the_direct_sums():
    """The FFT form is the Bartlett-weighted sum of lagged products it replaced."""
    rng = np.random.default_rng(5)
    for n, lags in ((3000, 80), (40, 80), (200, 1)):
        e = np.cumsum(rng.normal(size=(n, 2)), axis=0)
        c = e - e.mean(axis=0)
        direct = np.mean(c * c, axis=0)
        for lag in range(1, min(lags, n - 1) + 1):
            direct = direct + 2.0 * (1.0 - lag / (lags + 1)) * np.mean(c[lag:] * c[:-lag], axis=0)
        np.testing.assert_allclose(_long_run_variance(e, lags), np.maximum(direct, 1e-300), rtol=1e-9)


def test_report_and_boat_file_carry_the_helm_delay(clean_short, tmp_path):
    import tomllib

    result = fit_logs(clean_short)
    report = format_report(result, TABLE_I, 0.0)
    assert next(line for line in report.splitlines() if line.startswith("helm_delay")).split()[-1] == "ms"
    assert "helm delay" in report and "straight runs" in report and "1-sigma" in report
    path = tmp_path / "boat.toml"
    write_boat_toml(path, result)
    with open(path, "rb") as fh:
        sysid = tomllib.load(fh)["sysid"]
    assert sysid == {"helm_delay": result.helm_delay.value, "helm_delay_std_error": result.helm_delay.std_error}
    assert BoatParams.from_toml(path) == result.params   # the table does not disturb the boat
