"""The sysid log format: CSV round trip, validation errors that name the line, wind conversion."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from atls_gym.sysid.log_format import (COLUMNS, ManeuverLog, read_log, read_logs, true_wind_from_apparent,
                                       write_log)
from atls_gym.wind import apparent_wind


def _log(n: int = 20, wind: bool = True) -> ManeuverLog:
    rng = np.random.default_rng(0)
    t = 0.1 * np.arange(n)
    cols = {name: rng.normal(size=n) for name in ("x", "y", "psi", "u", "v", "r", "alpha")}
    extra = dict(wind_speed=np.abs(rng.normal(size=n)) + 1.0, wind_from=rng.uniform(-3, 3, n)) if wind else {}
    return ManeuverLog(name="test_run", t=t, n_rpm=1000 + rng.normal(size=n), meta={"boat": "x"}, **cols, **extra)


def _write_lines(path: str, lines: list[str]) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")


def test_round_trip_keeps_every_value_and_the_metadata(tmp_path):
    log = _log()
    path = tmp_path / "run.csv"
    write_log(path, log)
    back = read_log(path)
    assert back.name == "test_run" and back.meta["boat"] == "x" and back.has_wind
    for f in ("t", "x", "y", "psi", "u", "v", "r", "n_rpm", "alpha", "wind_speed", "wind_from"):
        np.testing.assert_array_equal(getattr(back, f), getattr(log, f))  # repr floats: exact


def test_wind_columns_are_optional(tmp_path):
    path = tmp_path / "nowind.csv"
    write_log(path, _log(wind=False))
    back = read_log(path)
    assert not back.has_wind and back.wind_speed is None


def test_header_only_extra_columns_are_ignored_and_order_is_free(tmp_path):
    path = str(tmp_path / "real.csv")
    header = ["sats"] + list(reversed(COLUMNS))
    rows = [",".join(["12"] + [str(float(i + k)) for k in range(len(COLUMNS))][::-1]) for i in range(3)]
    _write_lines(path, [",".join(header)] + rows)
    log = read_log(path)
    np.testing.assert_array_equal(log.t, [0.0, 1.0, 2.0])  # t_s is the first of COLUMNS
    assert log.name == "real"


def test_nan_names_the_line_and_column(tmp_path):
    path = str(tmp_path / "bad.csv")
    log = _log()
    write_log(path, log)
    lines = open(path, encoding="utf-8").read().splitlines()
    header_line = next(i for i, line in enumerate(lines) if line.startswith("t_s"))
    cells = lines[header_line + 5].split(",")
    cells[COLUMNS.index("v_mps")] = "nan"
    lines[header_line + 5] = ",".join(cells)
    _write_lines(path, lines)
    with pytest.raises(ValueError, match=rf"line {header_line + 6}: v_mps is nan"):
        read_log(path)


def test_non_monotonic_time_names_the_line(tmp_path):
    path = str(tmp_path / "time.csv")
    header = ",".join(COLUMNS)
    rows = [",".join([str(t)] + ["0"] * (len(COLUMNS) - 1)) for t in (0.0, 0.1, 0.2, 0.2, 0.4)]
    _write_lines(path, ["# maneuver: m", header] + rows)
    with pytest.raises(ValueError, match=r"line 6: time stamp t_s = 0.2 is not after the previous one"):
        read_log(path)


def test_the_earliest_problem_is_named_whatever_its_kind(tmp_path):
    path = str(tmp_path / "two.csv")
    header = ",".join(COLUMNS)
    rows = [",".join([str(t)] + ["0"] * (len(COLUMNS) - 1)) for t in (0.0, 0.1, 0.05, 0.3, 0.4)]
    rows[4] = rows[4].replace(",0,", ",nan,", 1)
    _write_lines(path, ["# maneuver: m", header] + rows)
    with pytest.raises(ValueError, match=r"line 5: time stamp t_s = 0.05"):
        read_log(path)


def test_a_byte_order_mark_is_read_past(tmp_path):
    plain, bom = str(tmp_path / "plain.csv"), str(tmp_path / "bom.csv")
    write_log(plain, _log())
    with open(plain, encoding="utf-8") as fh:
        text = fh.read()
    with open(bom, "w", encoding="utf-8-sig") as fh:   # Excel's "CSV UTF-8"
        fh.write(text)
    a, b = read_log(plain), read_log(bom)
    assert a.name == b.name and np.array_equal(a.u, b.u)


@pytest.mark.parametrize("cell, message", [("", "is not a number"), ("abc", "is not a number"),
                                           ("inf", "finite")])
def test_bad_cells(tmp_path, cell, message):
    path = str(tmp_path / "cells.csv")
    rows = [",".join([str(0.1 * i)] + ["1"] * (len(COLUMNS) - 1)) for i in range(4)]
    rows[2] = ",".join(["0.2", cell] + ["1"] * (len(COLUMNS) - 2))
    _write_lines(path, [",".join(COLUMNS)] + rows)
    with pytest.raises(ValueError, match=rf"line 4: .*{message}"):
        read_log(path)


def test_missing_column_and_unpaired_wind(tmp_path):
    path = str(tmp_path / "cols.csv")
    _write_lines(path, [",".join(c for c in COLUMNS if c != "r_radps"), ",".join(["0"] * (len(COLUMNS) - 1))])
    with pytest.raises(ValueError, match="missing column.*r_radps"):
        read_log(path)
    _write_lines(path, [",".join(COLUMNS + ("wind_speed_mps",)), ",".join(["0"] * (len(COLUMNS) + 1))])
    with pytest.raises(ValueError, match="wind columns come in a pair"):
        read_log(path)


def test_constructor_validates_with_row_numbers():
    log = _log()
    t = log.t.copy()
    t[7] = t[6]
    with pytest.raises(ValueError, match="row 8: time stamp"):
        ManeuverLog(name="x", t=t, x=log.x, y=log.y, psi=log.psi, u=log.u, v=log.v, r=log.r, n_rpm=log.n_rpm,
                    alpha=log.alpha)
    with pytest.raises(ValueError, match="together"):
        ManeuverLog(name="x", t=log.t, x=log.x, y=log.y, psi=log.psi, u=log.u, v=log.v, r=log.r,
                    n_rpm=log.n_rpm, alpha=log.alpha, wind_speed=log.wind_speed)
    with pytest.raises(ValueError, match="at least 2 rows"):
        ManeuverLog(name="x", t=[0.0], x=[0], y=[0], psi=[0], u=[0], v=[0], r=[0], n_rpm=[0], alpha=[0])


def test_read_logs_expands_directories_and_rejects_empty_ones(tmp_path):
    write_log(tmp_path / "b.csv", _log())
    write_log(tmp_path / "a.csv", _log())
    assert len(read_logs([tmp_path])) == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="no .csv logs"):
        read_logs([empty])


def test_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "run.csv"
    write_log(path, _log())
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        write_log(path, _log(n=5))
    assert path.read_bytes() == before  # the old file untouched
    assert [p.name for p in tmp_path.iterdir()] == ["run.csv"]  # no temporary left behind


def test_true_wind_from_apparent_inverts_apparent_wind():
    rng = np.random.default_rng(3)
    u, v = rng.uniform(-4, 4, 200), rng.uniform(-1, 1, 200)
    psi, speed, origin = rng.uniform(-math.pi, math.pi, (3, 200))
    speed = 5 * np.abs(speed)
    app_speed, app_angle = apparent_wind(u, v, psi, speed, origin)
    back_speed, back_from = true_wind_from_apparent(app_speed, app_angle, u, v, psi)
    np.testing.assert_allclose(back_speed, speed, atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (back_from - origin))), 0.0, atol=1e-7)


def test_gear_column_round_trip_and_model_rpm(tmp_path):
    log = _log(n=6)
    gear = np.array([0.0, 1.0, 1.0, 0.0, -1.0, -1.0])
    tach = np.array([700.0, 1500.0, 1400.0, 710.0, 1200.0, 1300.0])   # a tachometer: unsigned, idle in neutral
    geared = ManeuverLog(name="g", t=log.t, x=log.x, y=log.y, psi=log.psi, u=log.u, v=log.v, r=log.r,
                         n_rpm=tach, alpha=log.alpha, gear=gear)
    np.testing.assert_array_equal(geared.model_rpm, [0.0, 1500.0, 1400.0, 0.0, -1200.0, -1300.0])
    assert geared.has_gear and not _log().has_gear
    np.testing.assert_array_equal(_log().model_rpm, _log().n_rpm)   # without a gear: n_rpm itself
    path = tmp_path / "g.csv"
    write_log(path, geared)
    assert "gear" in open(path, encoding="utf-8").read().splitlines()[2].split(",")
    back = read_log(path)
    np.testing.assert_array_equal(back.gear, gear)
    np.testing.assert_array_equal(back.slice(1, 3).gear, gear[1:3])


def test_a_bad_gear_names_the_line(tmp_path):
    path = str(tmp_path / "gear.csv")
    rows = [",".join([str(0.1 * i)] + ["1"] * (len(COLUMNS) - 1) + [g]) for i, g in enumerate(("0", "1", "2", "1"))]
    _write_lines(path, [",".join(COLUMNS + ("gear",))] + rows)
    with pytest.raises(ValueError, match=r"line 4: gear = 2.0 is not -1, 0 or 1"):
        read_log(path)
