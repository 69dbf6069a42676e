"""``atls sysid maneuvers`` and ``atls sysid fit`` end to end, and their clean errors."""

from __future__ import annotations

import numpy as np

from atls_gym.cli import main
from atls_gym.params import PREMIER_INTRIGUE, BoatParams


def test_maneuvers_then_fit_writes_a_loadable_boat(tmp_path, capsys):
    logs = tmp_path / "logs"
    assert main(["sysid", "maneuvers", "--out", str(logs), "--set", "short", "--seed", "3"]) == 0
    assert "wrote 5 logs" in capsys.readouterr().out
    out = tmp_path / "boat.toml"
    assert main(["sysid", "fit", str(logs), "--out", str(out), "--name", "my hull"]) == 0
    printed = capsys.readouterr().out
    assert "std err" in printed and "condition numbers" in printed and "residual rms" in printed
    boat = BoatParams.from_toml(out)
    assert boat.name == "my hull"
    # the short programme with default noise: the large coefficients come back within a few percent
    for c in ("m11", "m22", "m33", "Xuu", "Yv", "Yvv", "Nr", "Nrr"):
        assert abs(getattr(boat, c) / getattr(PREMIER_INTRIGUE, c) - 1) < 0.05, c
    assert boat.KT == PREMIER_INTRIGUE.KT  # known quantities come from the base boat, untouched


def test_fit_of_a_perturbed_boat_with_params_and_truth(tmp_path, capsys):
    truth = PREMIER_INTRIGUE.replace(name="heavier", m11=6000.0, Xuu=-350.0)
    truth_file = tmp_path / "truth.toml"
    truth.to_toml(truth_file)
    logs = tmp_path / "logs"
    assert main(["sysid", "maneuvers", "--out", str(logs), "--set", "short", "--params", str(truth_file),
                 "--noise-scale", "0", "--calm"]) == 0
    out = tmp_path / "boat.toml"
    assert main(["sysid", "fit", str(logs), "--out", str(out), "--truth", str(truth_file), "--fix", "m23"]) == 0
    assert "truth" in capsys.readouterr().out
    boat = BoatParams.from_toml(out)
    assert np.isclose(boat.m11, 6000.0, rtol=0.005) and np.isclose(boat.Xuu, -350.0, rtol=0.005)
    assert boat.m23 == PREMIER_INTRIGUE.m23  # --fix NAME holds the base boat's value
    assert main(["sysid", "fit", str(logs), "--out", str(out), "--fix", "m23=abc"]) == 2
    assert "not a number" in capsys.readouterr().err
    assert main(["sysid", "fit", str(logs), "--out", str(out), "--fix", "m23=nan"]) == 2
    assert "must be finite" in capsys.readouterr().err
    assert main(["sysid", "fit", str(logs), "--out", str(tmp_path / "no" / "dir" / "b.toml")]) == 2
    assert "atls sysid fit: error:" in capsys.readouterr().err   # an unwritable path: a message, no traceback


def test_bad_log_is_a_clean_error_with_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,x_m,y_m,psi_rad,u_mps,v_mps,r_radps,n_rpm,alpha_rad\n"
                   "0.0,0,0,0,1,0,0,800,0\n"
                   "0.1,0,0,0,nan,0,0,800,0\n")
    out = tmp_path / "boat.toml"
    assert main(["sysid", "fit", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "atls sysid fit: error:" in err and "line 3" in err and "u_mps" in err
    assert not out.exists()
    assert main(["sysid", "fit", str(tmp_path / "missing.csv"), "--out", str(out)]) == 2
    assert "cannot read log" in capsys.readouterr().err


def test_negative_noise_scale_is_rejected(tmp_path, capsys):
    assert main(["sysid", "maneuvers", "--out", str(tmp_path), "--noise-scale", "-1"]) == 2
    assert "--noise-scale" in capsys.readouterr().err


def test_helm_delay_and_no_checks_options(tmp_path, capsys):
    import dataclasses
    import tomllib

    from atls_gym.sysid.log_format import read_logs, write_log

    logs = tmp_path / "logs"
    assert main(["sysid", "maneuvers", "--out", str(logs), "--set", "short", "--seed", "4", "--noise-scale", "0.25",
                 "--helm-delay", "0.05"]) == 0
    capsys.readouterr()
    out = tmp_path / "boat.toml"
    assert main(["sysid", "fit", str(logs), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    row = next(line for line in printed.splitlines() if line.startswith("helm_delay"))
    assert row.split()[-1] == "fitted" and abs(float(row.split()[1]) - 0.05) < 0.005
    with open(out, "rb") as fh:
        assert abs(tomllib.load(fh)["sysid"]["helm_delay"] - 0.05) < 0.005
    assert main(["sysid", "fit", str(logs), "--out", str(out), "--helm-delay", "0.05"]) == 0
    assert "helm delay held at +50.0 ms" in capsys.readouterr().out
    assert main(["sysid", "fit", str(logs), "--out", str(out), "--helm-delay", "2"]) == 2
    assert "helm_delay must be" in capsys.readouterr().err
    # speeds in knots: refused, naming the column and the unit; --no-checks fits them anyway
    knots = tmp_path / "knots"
    knots.mkdir()
    for log in read_logs([logs]):
        write_log(knots / f"{log.name}.csv", dataclasses.replace(log, u=log.u / 0.514444))
    before = out.read_bytes()
    assert main(["sysid", "fit", str(knots), "--out", str(out)]) == 2
    assert "u_mps looks like knots: 1.94x the track speed" in capsys.readouterr().err
    assert out.read_bytes() == before   # nothing written
    # a gear column with n_rpm negative in forward gear: refused by the checks; the fit reads the direction
    # from the gear, so --no-checks fits these logs
    geared = tmp_path / "geared"
    geared.mkdir()
    for log in read_logs([logs]):
        gear = np.where(np.abs(log.n_rpm) >= PREMIER_INTRIGUE.neutral_rpm, np.sign(log.n_rpm), 0.0)
        write_log(geared / f"{log.name}.csv", dataclasses.replace(log, n_rpm=-np.abs(log.n_rpm), gear=gear))
    assert main(["sysid", "fit", str(geared), "--out", str(out), "--helm-delay", "0.05"]) == 2
    assert "other sign than gear = 1" in capsys.readouterr().err
    assert main(["sysid", "fit", str(geared), "--out", str(out), "--helm-delay", "0.05", "--no-checks"]) == 0
    assert abs(BoatParams.from_toml(out).m11 / PREMIER_INTRIGUE.m11 - 1) < 0.01
