"""The maneuver log format of ``atls sysid``: one CSV file per maneuver, read, written and validated here.

A log is what a real boat records during a sea trial, at a steady rate (10 Hz here, any rate works):

=================  =========  =====================================================================
column             unit       meaning
=================  =========  =====================================================================
``t_s``            s          time stamp, strictly increasing (any origin)
``x_m``, ``y_m``   m          position of the INS reference point (taken as the CG) in a local level
                              frame: x any fixed horizontal axis, y 90 deg counter-clockwise from it
                              (x east, y north, i.e. ENU, is the natural choice)
``psi_rad``        rad        heading, counter-clockwise from x (ENU: psi = pi/2 - true heading)
``u_mps``          m/s        surge velocity (body frame, forward positive)
``v_mps``          m/s        sway velocity (body frame, to port positive)
``r_radps``        rad/s      yaw rate (counter-clockwise positive)
``n_rpm``          RPM        engine speed as the helm reports it, negative in reverse gear
``alpha_rad``      rad        azimuth of both engines, positive turning the thrust to port
``gear``           -1, 0, 1   *optional*: the gear lever, reverse / neutral / forward
``wind_speed_mps`` m/s        *optional*: measured **true** wind speed
``wind_from_rad``  rad        *optional*: direction the true wind blows **from**, same frame as psi:
                              counter-clockwise from x (ENU: pi/2 - the meteorological direction)
=================  =========  =====================================================================

With a ``gear`` column, neutral is read from it (no thrust, whatever ``n_rpm`` shows: a tachometer
reads idle RPM in neutral) and the direction too (the fit uses ``gear * |n_rpm|``, so ``n_rpm`` may be
the tachometer's unsigned reading). Without one, ``n_rpm`` carries both: log 0 (or anything below the
boat's ``neutral_rpm``) whenever the gear is in neutral, never the idle speed, and a negative value in
reverse.

Every channel must be on one clock: the fit reads the helm (``n_rpm``, ``alpha_rad``, ``gear``) and
the motion at the same time stamps. A constant delay between them is fitted (or given) by
:func:`~.fit.fit_logs`; drifting clocks are not modelled.

Lines starting with ``#`` before the header carry metadata as ``# key: value`` (``maneuver``, ``boat``,
``source``...; ``kind``, straight/turn/zigzag, is for people: the fit classifies rows from the helm
and the motion). The two wind columns come together or not at all; when present every row needs both.
An anemometer measures the apparent wind in the body frame; :func:`true_wind_from_apparent` converts it
with the logged velocities and heading. Velocities are over ground (no current is modelled by the fit).

Every reader error is a :class:`ValueError` naming the file and the line, so a real log can be fixed.
"""

from __future__ import annotations

import csv
import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

from ..files import atomic_write_text
from ..sensors import true_wind

__all__ = ["ManeuverLog", "COLUMNS", "WIND_COLUMNS", "GEAR_COLUMN", "read_log", "write_log", "read_logs",
           "true_wind_from_apparent", "FORMAT_VERSION"]

FORMAT_VERSION = "atls-sysid-log 1"

COLUMNS = ("t_s", "x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps", "n_rpm", "alpha_rad")
"""Required columns, in the order :func:`write_log` writes them."""
WIND_COLUMNS = ("wind_speed_mps", "wind_from_rad")
"""Optional columns: the measured true wind."""
GEAR_COLUMN = "gear"
"""Optional column: the gear, -1 reverse, 0 neutral, 1 forward."""

_FIELDS = {"t_s": "t", "x_m": "x", "y_m": "y", "psi_rad": "psi", "u_mps": "u", "v_mps": "v",
           "r_radps": "r", "n_rpm": "n_rpm", "alpha_rad": "alpha", "gear": "gear",
           "wind_speed_mps": "wind_speed", "wind_from_rad": "wind_from"}
_COLUMN_OF = {v: k for k, v in _FIELDS.items()}


@dataclass(frozen=True, eq=False)
class ManeuverLog:
    """One continuous maneuver record (see the module docstring for the columns and frames).

    Arrays are 1-D float64 of equal length; ``wind_speed``/``wind_from`` are both ``None`` when no
    anemometer was logged, ``gear`` (-1, 0, 1) is ``None`` when no gear was logged. ``name`` identifies the
    maneuver in messages; ``meta`` holds the ``# key: value`` header lines. Construction validates (finite values, strictly increasing time, enough rows)
    and names the first bad row (row 1 = first data row).
    """

    name: str
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    u: np.ndarray
    v: np.ndarray
    r: np.ndarray
    n_rpm: np.ndarray
    alpha: np.ndarray
    wind_speed: np.ndarray | None = None
    wind_from: np.ndarray | None = None
    meta: dict[str, str] = field(default_factory=dict)
    gear: np.ndarray | None = None

    def __post_init__(self) -> None:
        _validate(self, lambda i: f"row {i + 1}")

    @property
    def has_wind(self) -> bool:
        """True when the log carries the measured true wind."""
        return self.wind_speed is not None

    @property
    def has_gear(self) -> bool:
        """True when the log carries the gear."""
        return self.gear is not None

    @property
    def model_rpm(self) -> np.ndarray:
        """Engine speed [RPM] as the propulsion model reads it: negative in reverse, 0 in neutral.

        ``n_rpm`` itself without a gear column; with one, ``gear * |n_rpm|`` (neutral from the gear, not
        from the tachometer's idle speed).
        """
        return self.n_rpm if self.gear is None else self.gear * np.abs(self.n_rpm)

    @property
    def duration(self) -> float:
        """Time from the first to the last row [s]."""
        return float(self.t[-1] - self.t[0])

    def __len__(self) -> int:
        return int(self.t.size)

    def slice(self, start: int, stop: int) -> "ManeuverLog":
        """Rows ``start:stop`` as a new log (same name and metadata)."""
        arrays = {f: getattr(self, f)[start:stop] for f in _array_fields(self)}
        return dataclasses.replace(self, **arrays)


def _array_fields(log: ManeuverLog) -> list[str]:
    names = [_FIELDS[c] for c in COLUMNS]
    return names + (["gear"] if log.has_gear else []) + (["wind_speed", "wind_from"] if log.has_wind else [])


def _validate(log: ManeuverLog, where: Any) -> None:
    if (log.wind_speed is None) != (log.wind_from is None):
        raise ValueError(f"{log.name}: wind_speed and wind_from must be given together (or neither)")
    arrays = {name: getattr(log, name) for name in _array_fields(log)}
    for name, arr in _checked_arrays(log.name, arrays, where).items():
        object.__setattr__(log, name, arr)


def _checked_arrays(name: str, arrays: dict[str, Any], where: Any) -> dict[str, np.ndarray]:
    """Validate equal-length finite 1-D columns and strictly increasing time; ``where(i)`` names row i."""
    out: dict[str, np.ndarray] = {}
    n = None
    for key, value in arrays.items():
        arr = np.asarray(value, dtype=float)
        if arr.ndim != 1:
            raise ValueError(f"{name}: column {key} must be 1-D, got shape {arr.shape}")
        if n is None:
            n = arr.size
        elif arr.size != n:
            raise ValueError(f"{name}: column {key} has {arr.size} rows, expected {n}")
        out[key] = arr
    if n is None or n < 2:
        raise ValueError(f"{name}: a log needs at least 2 rows, got {n or 0}")
    # Every check, then the earliest bad row (and its first problem) is reported.
    problems: list[tuple[int, str]] = []
    finite = np.column_stack(list(out.values()))
    bad_rows = np.flatnonzero(~np.isfinite(finite).all(axis=1))
    if bad_rows.size:
        i = int(bad_rows[0])
        key = next(k for k, arr in out.items() if not np.isfinite(arr[i]))
        problems.append((i, f"{_COLUMN_OF.get(key, key)} is {float(out[key][i])!r} (every value must be a "
                            f"finite number)"))
    t = out["t"]
    with np.errstate(invalid="ignore"):   # (a NaN time stamp is reported above)
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            problems.append((i, f"time stamp t_s = {float(t[i])!r} is not after the previous one "
                                f"({float(t[i - 1])!r}); time stamps must be strictly increasing"))
        if "wind_speed" in out:
            bad = np.flatnonzero(out["wind_speed"] < 0)
            if bad.size:
                i = int(bad[0])
                problems.append((i, f"wind_speed_mps = {float(out['wind_speed'][i])!r} is negative"))
        if "gear" in out:
            bad = np.flatnonzero(np.isfinite(out["gear"]) & ~np.isin(out["gear"], (-1.0, 0.0, 1.0)))
            if bad.size:
                i = int(bad[0])
                problems.append((i, f"gear = {float(out['gear'][i])!r} is not -1, 0 or 1 (reverse, neutral, "
                                    f"forward)"))
    if problems:
        i, what = min(problems, key=lambda p: p[0])
        raise ValueError(f"{name}: {where(i)}: {what}")
    return out


# ------------------------------------------------------------------------------------------------ I/O
def write_log(path: str | os.PathLike[str], log: ManeuverLog) -> None:
    """Write ``log`` as CSV (format above), atomically. Floats keep full precision (``repr``)."""
    lines = [f"# format: {FORMAT_VERSION}", f"# maneuver: {log.name}"]
    for key, value in log.meta.items():
        if key in ("format", "maneuver"):
            continue
        lines.append(f"# {key}: {str(value).replace(chr(10), ' ')}")
    columns = COLUMNS + ((GEAR_COLUMN,) if log.has_gear else ()) + (WIND_COLUMNS if log.has_wind else ())
    lines.append(",".join(columns))
    data = np.column_stack([getattr(log, _FIELDS[c]) for c in columns])
    lines.extend(",".join(repr(float(v)) for v in row) for row in data)
    atomic_write_text(path, "\n".join(lines) + "\n")


def read_log(path: str | os.PathLike[str]) -> ManeuverLog:
    """Read one CSV log; a ``ValueError`` names the file and line of the first problem.

    Extra columns are ignored (a real log may carry more); missing required columns, empty cells,
    non-numbers, NaN/inf, non-increasing time stamps and gears other than -1, 0, 1 are errors.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8-sig", newline="") as fh:   # (a BOM, as Excel writes, is dropped)
            text = fh.read().splitlines()
    except OSError as exc:
        raise ValueError(f"cannot read log {path!r}: {exc}") from exc
    meta: dict[str, str] = {}
    lineno = 0
    while lineno < len(text) and (text[lineno].startswith("#") or not text[lineno].strip()):
        line = text[lineno].lstrip("#").strip()
        if ":" in line:
            key, value = line.split(":", 1)
            meta[key.strip()] = value.strip()
        lineno += 1
    if lineno >= len(text):
        raise ValueError(f"{path}: no header line (expected columns {', '.join(COLUMNS)})")
    header = [h.strip() for h in next(csv.reader([text[lineno]]))]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise ValueError(f"{path}: line {lineno + 1}: missing column(s) {', '.join(missing)} "
                         f"(required: {', '.join(COLUMNS)})")
    wind_present = [c for c in WIND_COLUMNS if c in header]
    if len(wind_present) == 1:
        raise ValueError(f"{path}: line {lineno + 1}: wind columns come in a pair "
                         f"({', '.join(WIND_COLUMNS)}); only {wind_present[0]} found")
    columns = COLUMNS + ((GEAR_COLUMN,) if GEAR_COLUMN in header else ()) + (WIND_COLUMNS if wind_present else ())
    index = [header.index(c) for c in columns]
    header_line = lineno + 1
    rows: list[list[float]] = []
    line_of_row: list[int] = []
    for k, row in enumerate(csv.reader(text[lineno + 1:])):
        line_no = header_line + 1 + k
        if not row or all(not cell.strip() for cell in row):
            continue  # blank line
        if len(row) < len(header):
            raise ValueError(f"{path}: line {line_no}: {len(row)} fields, the header has {len(header)}")
        values = []
        for c, j in zip(columns, index):
            cell = row[j].strip()
            try:
                value = float(cell)
            except ValueError:
                raise ValueError(f"{path}: line {line_no}: column {c} = {cell!r} is not a number") from None
            values.append(value)
        rows.append(values)
        line_of_row.append(line_no)
    if not rows:
        raise ValueError(f"{path}: no data rows")
    data = np.asarray(rows, dtype=float)
    arrays = {_FIELDS[c]: data[:, i] for i, c in enumerate(columns)}
    name = meta.get("maneuver") or os.path.splitext(os.path.basename(path))[0]
    try:  # validate here, so errors name the file's line rather than the data row
        arrays = _checked_arrays(name, arrays, lambda i: f"line {line_of_row[i]}")
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return ManeuverLog(name=name, meta=meta, **arrays)


def read_logs(paths: Iterable[str | os.PathLike[str]]) -> list[ManeuverLog]:
    """Read several logs; a directory stands for every ``*.csv`` in it (sorted)."""
    logs = []
    for p in paths:
        p = os.fspath(p)
        if os.path.isdir(p):
            files = sorted(os.path.join(p, f) for f in os.listdir(p) if f.endswith(".csv"))
            if not files:
                raise ValueError(f"directory {p!r} holds no .csv logs")
            logs.extend(read_log(f) for f in files)
        else:
            logs.append(read_log(p))
    if not logs:
        raise ValueError("no logs given")
    return logs


# ----------------------------------------------------------------------------------------- conversions
def true_wind_from_apparent(speed: Any, angle: Any, u: Any, v: Any, psi: Any) -> tuple[np.ndarray, np.ndarray]:
    """Convert an anemometer reading to the true wind: returns (speed [m/s], from-direction [rad]).

    ``speed, angle``: apparent wind speed [m/s] and the angle it comes from [rad] (bow = 0, port
    positive), as :func:`atls_gym.wind.apparent_wind` gives them; ``u, v`` [m/s] the boat's velocity over
    ground (body frame) and ``psi`` [rad] its heading. The inverse of :func:`atls_gym.wind.apparent_wind`:
    the env's :func:`atls_gym.sensors.true_wind` on arrays (a calm wind comes from 0).
    """
    wind_speed, wind_from = true_wind(*(np.asarray(a, dtype=float) for a in (speed, angle, u, v, psi)))
    return np.asarray(wind_speed), np.asarray(wind_from)

