"""Named layouts of the simulator's arrays: the observation, the report, the noise draws and the boat state.

Each array is written by the step kernel (:mod:`atls_gym.kernel`) and read by the envs, the planner, the
live drive, tests and benchmarks. They all go by these names, never by position, so a new sensor or
filter state is one line here. A :class:`Layout` is an ordered list of named fields, each one or more
columns wide:

* ``LAYOUT["name"]`` is the field's column: an ``int`` for a one-column field, a ``slice`` for a wider one
  (``REPORT["true_state"]`` is ``slice(0, 6)``), for numpy indexing;
* ``LAYOUT.at.name`` is the field's first column as a plain ``int`` in a :class:`~typing.NamedTuple`:
  numba reads a global named tuple as a compile-time constant, so the kernel writes
  ``report[i, R.true_state + 2]`` at the cost of a literal index;
* ``LAYOUT.size`` is the number of columns, ``LAYOUT.names`` the field names in order.

This module imports numpy only (not numba): :mod:`mpc_agent` and :mod:`hardware` read the observation
through it without loading the compiler. It also holds the one builder of the flat numeric records the
kernel reads its parameters from (:func:`flat_record`).
"""

from __future__ import annotations

from collections import namedtuple
from typing import Any, Iterable, NamedTuple, Sequence

import numpy as np

__all__ = ["Layout", "ObservationField", "OBS", "OBS_FIELDS", "OBS_NAMES", "OBS_LOW", "OBS_HIGH", "REPORT",
           "N_INFO", "NOISE", "N_NOISE", "NOISE_BLOCK", "BOAT_FIELDS", "BOAT_DTYPE", "FILTER_STATE_NAMES",
           "FILTER_DTYPE", "flat_record",
           "observation_table"]


class Layout:
    """Named fields of consecutive columns: ``fields`` is a sequence of ``(name, width)``.

    :raises ValueError: a repeated name or a width below 1.
    """

    def __init__(self, kind: str, fields: Sequence[tuple[str, int]]) -> None:
        names = [name for name, _ in fields]
        if len(set(names)) != len(names):
            raise ValueError(f"{kind} layout repeats a field name: {names}")
        self.kind = kind
        self.names: tuple[str, ...] = tuple(names)
        self.widths: dict[str, int] = {}
        starts: list[int] = []
        column = 0
        for name, width in fields:
            if not (isinstance(width, int) and width >= 1):
                raise ValueError(f"{kind} field {name!r} needs a width >= 1, got {width!r}")
            self.widths[name] = width
            starts.append(column)
            column += width
        self.size = column
        self.at: Any = namedtuple(f"{kind.title().replace('_', '')}Columns", names)(*starts)

    def __getitem__(self, name: str) -> int | slice:
        start = getattr(self.at, name) if name in self.widths else None
        if start is None:
            raise KeyError(f"no field {name!r} in the {self.kind} layout; fields: {', '.join(self.names)}")
        width = self.widths[name]
        return start if width == 1 else slice(start, start + width)

    def span(self, name: str) -> slice:
        """The field's columns as a slice, whatever its width."""
        column = self[name]
        return column if isinstance(column, slice) else slice(column, column + 1)

    def __contains__(self, name: object) -> bool:
        return name in self.widths

    def __iter__(self):
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        return f"Layout({self.kind!r}, {[(n, self.widths[n]) for n in self.names]})"


# ------------------------------------------------------------------------------------------ observation
class ObservationField(NamedTuple):
    """One observation entry: its name, bounds and what the README/env tables say of it."""

    name: str
    low: float
    high: float


OBS_FIELDS: tuple[ObservationField, ...] = (
    ObservationField("x", -300, 300), ObservationField("y", -300, 300),
    ObservationField("cos_psi", -1, 1), ObservationField("sin_psi", -1, 1),
    ObservationField("u", -10, 10), ObservationField("v", -10, 10), ObservationField("r", -3, 3),
    ObservationField("rpm", -1, 1), ObservationField("azimuth", -1, 1),
    ObservationField("wind_speed", 0, 60), ObservationField("cos_wind", -1, 1), ObservationField("sin_wind", -1, 1),
    ObservationField("rpm_limit", 0, 1),
)
"""The observation of ``TrailerLoading-v0``, in order, with its bounds (the env's ``Box``)."""

OBS = Layout("observation", [(f.name, 1) for f in OBS_FIELDS])
OBS_NAMES: tuple[str, ...] = OBS.names
OBS_LOW = np.array([f.low for f in OBS_FIELDS], dtype=np.float32)
OBS_HIGH = np.array([f.high for f in OBS_FIELDS], dtype=np.float32)

_OBS_ROWS: tuple[tuple[tuple[str, ...], str, str], ...] = (
    (("x", "y"), "x, y of the CG, estimated", "m"),
    (("cos_psi", "sin_psi"), "cos psi, sin psi, estimated", "-"),
    (("u", "v"), "surge u, sway v, estimated", "m/s"),
    (("r",), "yaw rate r, estimated", "rad/s"),
    (("rpm",), "engine speed / rpm_max (actual)", "-"),
    (("azimuth",), "azimuth / azimuth_max (actual)", "-"),
    (("wind_speed",), "apparent wind speed (anemometer; 0 when off)", "m/s"),
    (("cos_wind", "sin_wind"), "cos, sin of the apparent wind angle (from the bow, port +; 0 when off)", "-"),
    (("rpm_limit",), "RPM limit now in force / rpm_max", "-"),
)
"""The rows of the observation table: which fields, what they are, their unit."""


def _bounds(fields: Iterable[ObservationField]) -> str:
    lows, highs = zip(*((f.low, f.high) for f in fields))
    low, high = min(lows), max(highs)
    return f"+-{high:g}" if low == -high else f"{low:g}..{high:g}"


def observation_table() -> str:
    """The observation table of the README and of the env's docstring (markdown), from :data:`OBS_FIELDS`."""
    by_name = {f.name: f for f in OBS_FIELDS}
    rows = ["| index | observation | unit | bounds |", "|---|---|---|---|"]
    covered: list[str] = []
    for names, text, unit in _OBS_ROWS:
        indices = ", ".join(str(OBS[name]) for name in names)
        rows.append(f"| {indices} | {text} | {unit} | {_bounds(by_name[n] for n in names)} |")
        covered += names
    if tuple(covered) != OBS.names:
        raise ValueError(f"the observation table's rows {covered} do not cover the observation {OBS.names} in order")
    return "\n".join(rows)


# ------------------------------------------------------------------------------------------ report
REPORT = Layout("report", [
    # what ``info`` is built from (the first N_INFO columns)
    ("true_state", 6),          # x, y, psi, u, v, r (trailer frame, through the water)
    ("estimated_state", 6),     # what the observation was built from (filter, raw measurement or truth)
    ("longitudinal_error", 1), ("lateral_error", 1), ("heading_error", 1), ("distance", 1),   # true, of the bow
    ("wind_speed", 1), ("wind_from", 1),   # the true wind now, with gusts (m/s; rad, wrapped)
    ("rpm", 1), ("azimuth", 1), ("rpm_limit", 1),   # the engines' actual RPM and azimuth [rad], the limit in force
    ("reward", 1), ("status", 1), ("in_loading_zone", 1),   # status: an atls_gym.trailer code; zone 0/1
    ("measured_wind", 2),       # the anemometer's true-wind estimate (speed, from; 0, 0 without it)
    ("guide_on_impact", 1),     # the fastest normal speed [m/s] of a hull point into a guide-on this step
    ("estimate_std", 6),        # the filter's std of estimated_state (0 with "truth")
    ("bow_lateral_std", 1),     # the filter's std of the bow across the trailer axis [m]
    # the raw measurements (tests, benchmarks)
    ("gnss_ins", 6),            # x, y, psi, vx, vy, r (surveyed trailer frame)
    ("camera_frame", 1), ("camera_detected", 1),   # 1 when a frame was taken / the tag was detected
    ("camera", 3),              # the detection: longitudinal, lateral, relative heading (camera frame; 0 without)
])
"""Columns of the per-boat report the kernel writes each step (``BoatSimulator.report``)."""

N_INFO = REPORT.at.gnss_ins
"""Report columns ``info`` is built from (the rest are the raw measurements, for tests and benchmarks)."""


# ------------------------------------------------------------------------------------------ noise
NOISE = Layout("noise", [
    ("gust_speed", 1), ("gust_dir", 1), ("current_speed", 1), ("current_dir", 1),
    ("gnss_bias", 3),           # GNSS/INS bias drive: x, y, heading
    ("camera_error", 3),        # the camera's correlated error drive: longitudinal, lateral, heading
    ("gnss_ins", 6),            # GNSS/INS white noise: x, y, heading, vx, vy, yaw rate
    ("camera_miss", 1),         # the camera's missed-detection draw
    ("anemometer", 2),          # speed, angle
    ("camera_corners", 3),      # the camera's corner noise: longitudinal, lateral, heading
])
"""The standard normals one boat draws per step, all of them every step whatever happens (a camera frame
or not), so the draws stay aligned between boats and envs."""

N_NOISE = NOISE.size
"""Standard normals per boat and step."""
NOISE_BLOCK = 64
"""Steps of standard normals drawn at a time per boat."""


# ------------------------------------------------------------------------------------------ boat state
BOAT_FIELDS: tuple[tuple[str, str], ...] = (
    ("x", "f8"), ("y", "f8"), ("psi", "f8"), ("u", "f8"), ("v", "f8"), ("r", "f8"),
    ("rpm", "f8"), ("alpha", "f8"),
    ("gust_speed", "f8"), ("gust_dir", "f8"), ("cur_speed_dev", "f8"), ("cur_dir_dev", "f8"),
    # sensors: trailer survey error, GNSS/INS biases, camera error processes (unit std), frame phase and
    # the tag's mounting error
    ("survey_x", "f8"), ("survey_y", "f8"), ("survey_psi", "f8"),
    ("gnss_bx", "f8"), ("gnss_by", "f8"), ("gnss_bpsi", "f8"),
    ("cam_e_lon", "f8"), ("cam_e_lat", "f8"), ("cam_e_head", "f8"), ("cam_phase", "f8"), ("tag_yaw", "f8"),
    ("wind_mean_speed", "f8"), ("wind_mean_from", "f8"), ("wind_max_speed", "f8"),
    ("gust_speed_sigma", "f8"), ("gust_speed_tc", "f8"), ("gust_dir_sigma", "f8"), ("gust_dir_tc", "f8"),
    ("cur_mean_speed", "f8"), ("cur_mean_set", "f8"),
    ("cur_speed_sigma", "f8"), ("cur_dir_sigma", "f8"), ("cur_tc", "f8"),
    ("anemometer", "f8"), ("prev_dist", "f8"), ("active", "?"), ("cursor", "i8"),
)
"""One boat of the simulator (a record; the Kalman filter's fields follow, :data:`BOAT_DTYPE`): the true
state (trailer frame), the engines, the gust and current deviations, the sensors' error processes, the
episode's wind and current, and the bookkeeping (``active``, the noise block's ``cursor``)."""


FILTER_STATE_NAMES = ("x", "y", "psi", "vx", "vy", "r", "trailer_psi", "gnss_bx", "gnss_by", "ins_bpsi", "tag_yaw",
                      "camera_e_lon", "camera_e_lat", "camera_e_head")
"""The Kalman filter's states, in order, in the surveyed trailer frame (:mod:`atls_gym.localization`)."""

FILTER_DTYPE = np.dtype([("kf_x", "f8", (len(FILTER_STATE_NAMES),)),
                         ("kf_P", "f8", (len(FILTER_STATE_NAMES), len(FILTER_STATE_NAMES))),
                         ("kf_m", "f8", (len(FILTER_STATE_NAMES),))])
"""The filter's numbers: state ``kf_x``, covariance ``kf_P`` and a scratch vector ``kf_m`` (fields of the
kernel's boat record, or the numpy record of a :class:`~atls_gym.localization.LocalizationFilter`)."""

BOAT_DTYPE = np.dtype(list(BOAT_FIELDS) + [(name, FILTER_DTYPE.fields[name][0]) for name in FILTER_DTYPE.names])
"""The boat record of the simulator: :data:`BOAT_FIELDS`, then the filter's (:data:`FILTER_DTYPE`)."""


# ------------------------------------------------------------------------------------------ records
def flat_record(*parts: Any) -> np.ndarray:
    """One one-element float64 numpy record from ``(name, value)`` pairs, dicts and other records.

    The kernels and the numba versions of the model functions read parameters as its fields.

    :raises ValueError: a name that appears twice (naming it).
    """
    names: list[str] = []
    values: list[float] = []
    for part in parts:
        if isinstance(part, np.ndarray):
            items: Iterable[tuple[str, Any]] = ((n, part[0][n]) for n in part.dtype.names)
        elif isinstance(part, dict):
            items = part.items()
        else:
            items = part
        for name, value in items:
            if name in names:
                raise ValueError(f"parameter field {name!r} appears twice")
            names.append(name)
            values.append(float(value))
    rec = np.zeros(1, dtype=[(n, np.float64) for n in names])
    rec[0] = tuple(values)
    return rec
